"""The other vehicles of a snapshot in the ego's heading frame: what the observation
(``observation.py``), its lane slots and the time-to-collision grid (``ttc_grid.py``) all
measure from."""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from drive_rl.types import TrafficSnapshot


class EgoFrame(NamedTuple):
    """The other vehicles of a snapshot in the ego's heading frame, one entry each (M,), as
    Python floats: their readers go vehicle by vehicle over the few around, where numpy's call
    cost on arrays this small was most of their time."""

    dx: list[float]  # ahead of the ego [m], centre to centre
    dy: list[float]  # to its left [m]
    forward_mps: list[float]  # speed along the ego's heading
    heading: list[float]  # world heading [rad]
    speed: list[float]  # [m/s]
    length_m: list[float]


_last: list[tuple[TrafficSnapshot, EgoFrame]] = []
"""The last snapshot's frame: the observation, the shield and a continuous command's limit all
measure from the same one within a decision."""


def ego_frame(snapshot: TrafficSnapshot) -> EgoFrame:
    """The snapshot's other vehicles in the ego's frame (worked out once per snapshot: the
    lists are shared, read them only)."""
    if _last and _last[0][0] is snapshot:
        return _last[0][1]
    ego = snapshot.ego
    # The rotation in plain Python floats (the same operations, one by one, as numpy's on
    # arrays: IEEE doubles); cos and sin stay numpy's, on the ego's heading and on the array of
    # the others' (numpy's vector cos need not round as the scalar one does).
    heading_e = ego.heading_rad
    cos_e, sin_e = float(np.cos(heading_e)), float(np.sin(heading_e))
    ex, ey = ego.x_m, ego.y_m
    dx, dy, heading, speed, length = [], [], [], [], []
    for other in snapshot.others:
        rx, ry = other.x_m - ex, other.y_m - ey
        dx.append(rx * cos_e + ry * sin_e)
        dy.append(-rx * sin_e + ry * cos_e)
        heading.append(other.heading_rad)
        speed.append(other.speed_mps)
        length.append(other.length_m)
    forward = np.array(speed, dtype=np.float64) * np.cos(
        np.array(heading, dtype=np.float64) - heading_e
    )
    frame = EgoFrame(dx, dy, forward.tolist(), heading, speed, length)
    _last[:] = [(snapshot, frame)]
    return frame
