"""The plain data that crosses layers: maneuvers, vehicle states, traffic snapshots.

Every backend turns its simulator into these frozen records (SI units, world frame), so nothing
above ``traffic/`` ever touches a simulator API (SMARTS' ``Provider -> ProviderState`` pattern).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from enum import IntEnum
from typing import Protocol

import numpy as np


class Maneuver(IntEnum):
    """A behavior-planning decision; highway-env's meta-action order, so its mapping is identity."""

    LANE_LEFT = 0
    IDLE = 1
    LANE_RIGHT = 2
    FASTER = 3
    SLOWER = 4


N_MANEUVERS = len(Maneuver)


@dataclass(frozen=True, slots=True)
class VehicleState:
    """One vehicle in the world frame."""

    vehicle_id: str
    x_m: float
    y_m: float
    heading_rad: float  # 0 along +x, counter-clockwise positive
    speed_mps: float
    lane_index: int  # 0 = leftmost lane of its road (highway-env's convention)
    length_m: float = 5.0
    width_m: float = 2.0
    acceleration_mps2: float = 0.0

    @property
    def velocity_mps(self) -> tuple[float, float]:
        return (
            self.speed_mps * float(np.cos(self.heading_rad)),
            self.speed_mps * float(np.sin(self.heading_rad)),
        )


@dataclass(frozen=True, slots=True)
class TrafficSnapshot:
    """What a backend reports after reset or after one decision period."""

    time_s: float
    ego: VehicleState
    others: tuple[VehicleState, ...]
    available: tuple[Maneuver, ...]  # maneuvers the ego may take now
    crashed: bool = False
    off_road: bool = False
    route_finished: bool = False
    lane_count: int = 1  # lanes on the ego's current road
    distance_m: float = 0.0  # distance travelled along the road since reset
    target_speed_mps: float = 0.0
    speed_limit_mps: float = 30.0
    lane_heading_rad: float = 0.0  # heading of the ego's lane where the ego is
    lane_changed: bool = False  # the ego completed or started a lane change this period
    events: tuple[str, ...] = field(default=())  # e.g. "teleported", "removed"

    def action_mask(self) -> np.ndarray:
        mask = np.zeros(N_MANEUVERS, dtype=bool)
        mask[[int(m) for m in self.available]] = True
        return mask


@dataclass(frozen=True, slots=True)
class Lane:
    """A lane centre line as a polyline in the world frame, for drawing."""

    lane_id: str
    points_m: tuple[tuple[float, float], ...]
    width_m: float = 4.0


@dataclass(frozen=True, slots=True)
class RoadGeometry:
    lanes: tuple[Lane, ...]


class TrafficBackend(Protocol):
    """A traffic simulator as seen by drive-rl: three methods and the road to draw."""

    def reset(self, seed: int) -> TrafficSnapshot: ...

    def step(self, maneuver: Maneuver) -> TrafficSnapshot: ...

    def close(self) -> None: ...

    def road(self) -> RoadGeometry: ...
