"""The other vehicles of a snapshot in the ego's heading frame, or in its lane's frame: what the
observation (``observation.py``), its lane slots and the time-to-collision grid (``ttc_grid.py``)
all measure from."""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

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
    cos_dh: list[float]  # cos of the heading relative to the frame's (numpy's cos)
    sin_dh: list[float]  # ... and its sin (the observation's rows, in the ego's frame)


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
    # arrays: IEEE doubles); cos and sin stay numpy's, one call each over the frame's heading
    # and the others' headings relative to it (numpy's cos need not round as math.cos does;
    # a ufunc's value of an element does not depend on the array it sits in).
    others = snapshot.others
    heading = [other.heading_rad for other in others]
    angles = np.array([heading_f, *[h - heading_f for h in heading]])  # converted once
    cos_all = np.cos(angles).tolist()
    sin_all = np.sin(angles).tolist()
    cos_f, sin_f = cos_all[0], sin_all[0]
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
    cos_dh, sin_dh = cos_all[1:], sin_all[1:]
    forward = [v * c for v, c in zip(speed, cos_dh, strict=True)]
    found = EgoFrame(dx, dy, forward, heading, speed, length, cos_dh, sin_dh)
    _last[frame] = (snapshot, found)
    return found
