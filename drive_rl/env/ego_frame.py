"""The other vehicles of a snapshot in the ego's heading frame, or in its lane's frame: what the
observation (``observation.py``), its lane slots and the time-to-collision grid (``ttc_grid.py``)
all measure from."""

from __future__ import annotations

import math
from typing import NamedTuple

from drive_rl.types import TrafficSnapshot


class EgoFrame(NamedTuple):
    """The other vehicles of a snapshot in the ego's frame, one entry each (M,), as Python
    floats: their readers go vehicle by vehicle over the few around, where numpy's call cost on
    arrays this small was most of their time."""

    dx: list[float]  # ahead of the ego [m], centre to centre
    dy: list[float]  # to its left [m] (the lane's frame: to the left of the ego lane's centre)
    forward_mps: list[float]  # speed along the frame's heading
    heading: list[float]  # world heading [rad]
    speed: list[float]  # [m/s]
    length_m: list[float]
    cos_dh: list[float]  # cos of the heading relative to the frame's (numpy's: ``cos``)
    sin_dh: list[float]  # ... and its sin (the observation's rows, in the ego's frame)


def cos(x: float) -> float:
    """``float(np.cos(x))`` of a Python float without numpy: numpy's float64 cos is the C
    library's, as ``math.cos`` is (``tests/test_slot_frame.py`` checks they agree), and an
    infinity gives NaN as numpy's does (``math.cos`` raises). Called cold, after SUMO's steps,
    a numpy call costs 10-60 us where this costs 1-2 us (docs/benchmarks.md)."""
    return math.cos(x) if x - x == 0.0 else math.nan


def sin(x: float) -> float:
    """``float(np.sin(x))``, as :func:`cos`."""
    return math.sin(x) if x - x == 0.0 else math.nan


_last: dict[str, tuple[TrafficSnapshot, EgoFrame]] = {}
"""The last snapshot's frame, by kind: the observation, the shield and a continuous command's
limit all measure from the same one within a decision."""


def ego_frame(snapshot: TrafficSnapshot) -> EgoFrame:
    """The snapshot's other vehicles in the ego's heading frame (worked out once per snapshot:
    the lists are shared, read them only)."""
    return slot_frame(snapshot, "ego")


def slot_frame(snapshot: TrafficSnapshot, frame: str) -> EgoFrame:
    """The snapshot's other vehicles in the frame the lane slots measure in
    (``[observation] slot_frame``): ``"ego"``, rotated into the ego's heading with the ego at the
    origin; ``"lane"``, rotated into the heading of the ego's lane where the ego is
    (``snapshot.lane_heading_rad``), ``dy`` from the centre line of the ego's lane
    (``snapshot.ego_lane_offset_m``), so that a car ahead in the ego's lane stays in it while the
    ego changes lanes (a heading of 0.034 rad put one 70 m ahead 2.4 m to the side)."""
    held = _last.get(frame)
    if held is not None and held[0] is snapshot:
        return held[1]
    ego = snapshot.ego
    along = frame == "lane"
    heading_f = snapshot.lane_heading_rad if along else ego.heading_rad
    # The rotation in plain Python floats (the same operations, one by one, as numpy's on
    # arrays: IEEE doubles); cos and sin numpy's values (``cos``, ``sin``), of the frame's
    # heading and of the others' headings relative to it.
    others = snapshot.others
    heading = [other.heading_rad for other in others]
    relative = [h - heading_f for h in heading]
    cos_f, sin_f = cos(heading_f), sin(heading_f)
    ex, ey = ego.x_m, ego.y_m
    dx, dy, speed, length = [], [], [], []
    for other in others:
        rx, ry = other.x_m - ex, other.y_m - ey
        dx.append(rx * cos_f + ry * sin_f)
        dy.append(-rx * sin_f + ry * cos_f)
        speed.append(other.speed_mps)
        length.append(other.length_m)
    if along:  # from the lane's centre line: the ego sits ego_lane_offset_m to its left
        shift = snapshot.ego_lane_offset_m
        dy = [d + shift for d in dy]
    cos_dh, sin_dh = [cos(h) for h in relative], [sin(h) for h in relative]
    forward = [v * c for v, c in zip(speed, cos_dh, strict=True)]
    found = EgoFrame(dx, dy, forward, heading, speed, length, cos_dh, sin_dh)
    _last[frame] = (snapshot, found)
    return found
