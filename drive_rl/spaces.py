"""The observation space, with where its per-vehicle rows are (ground floor: env builds it,
agents read it; neither imports the other).

A flat ``Box`` is what every agent and vector env expects. The ego-attention body
(``agents/networks.py``) also needs to know which part of the vector is one row per other vehicle
(presence first) and which part describes the ego and its road: :class:`VehicleRows` says so, and
:class:`ObservationBox` carries it beside the bounds. An agent that has no use for it sees a Box.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from gymnasium import spaces


@dataclass(frozen=True)
class VehicleRows:
    """The slice ``[start, start + count * features)`` of the flat observation holds ``count``
    rows of ``features`` each, one per other vehicle, the first feature its presence (1 or 0);
    everything else (before and after) describes the ego and its road."""

    start: int
    count: int
    features: int

    @property
    def stop(self) -> int:
        return self.start + self.count * self.features


class ObservationBox(spaces.Box):
    """A flat float32 Box in [-1, 1] of ``size`` entries whose ``vehicle_rows`` say where the
    per-vehicle rows are (``None``: it has none, e.g. the tabular ``ttc_grid``)."""

    def __init__(self, size: int, vehicle_rows: VehicleRows | None) -> None:
        super().__init__(-1.0, 1.0, (size,), dtype=np.float32)
        if vehicle_rows is not None and vehicle_rows.stop > size:
            raise ValueError(f"vehicle rows {vehicle_rows} do not fit an observation of {size}")
        self.vehicle_rows = vehicle_rows


def vehicle_rows_of(space: spaces.Space) -> VehicleRows | None:
    """The rows an observation space declares, or ``None`` (a plain Box declares none)."""
    return space.vehicle_rows if isinstance(space, ObservationBox) else None
