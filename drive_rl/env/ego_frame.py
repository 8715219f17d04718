"""The other vehicles of a snapshot in the ego's heading frame: what the observation
(``observation.py``) and the time-to-collision grid (``ttc_grid.py``) both measure from."""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from drive_rl.types import TrafficSnapshot


class EgoFrame(NamedTuple):
    """The other vehicles of a snapshot in the ego's heading frame, one entry each."""

    dx: np.ndarray  # (M,) ahead of the ego [m], centre to centre
    dy: np.ndarray  # (M,) to its left [m]
    forward_mps: np.ndarray  # (M,) speed along the ego's heading
    heading: np.ndarray  # (M,) world heading [rad]
    speed: np.ndarray  # (M,) [m/s]
    length_m: np.ndarray  # (M,)


_last: list[tuple[TrafficSnapshot, EgoFrame]] = []
"""The last snapshot's frame: the observation, the shield and a continuous command's limit all
measure from the same one within a decision."""


def ego_frame(snapshot: TrafficSnapshot) -> EgoFrame:
    """The snapshot's other vehicles in the ego's frame (worked out once per snapshot: the
    arrays are shared, read them only)."""
    if _last and _last[0][0] is snapshot:
        return _last[0][1]
    ego, others = snapshot.ego, snapshot.others
    # The rotation in plain Python floats over the few vehicles around (the same operations,
    # one by one, as numpy's on arrays: IEEE doubles; numpy's call cost on arrays this small
    # was most of the frame's time); cos stays numpy's.
    heading_e = ego.heading_rad
    cos_e, sin_e = float(np.cos(heading_e)), float(np.sin(heading_e))
    ex, ey = ego.x_m, ego.y_m
    dx, dy = [], []
    for other in others:
        rx, ry = other.x_m - ex, other.y_m - ey
        dx.append(rx * cos_e + ry * sin_e)
        dy.append(-rx * sin_e + ry * cos_e)
    heading = np.array([o.heading_rad for o in others], dtype=np.float64)
    speed = np.array([o.speed_mps for o in others], dtype=np.float64)
    frame = EgoFrame(
        dx=np.array(dx, dtype=np.float64),
        dy=np.array(dy, dtype=np.float64),
        forward_mps=speed * np.cos(heading - heading_e),
        heading=heading,
        speed=speed,
        length_m=np.array([o.length_m for o in others], dtype=np.float64),
    )
    _last[:] = [(snapshot, frame)]
    return frame
