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
    # one array of the others' columns, each row contiguous (as separate arrays were)
    columns = (
        np.array([(o.x_m, o.y_m, o.heading_rad, o.speed_mps, o.length_m) for o in others])
        .reshape(-1, 5)
        .T.copy()
    )
    x, y, heading, speed, length = columns
    cos_e, sin_e = np.cos(ego.heading_rad), np.sin(ego.heading_rad)
    rel_x, rel_y = x - ego.x_m, y - ego.y_m
    frame = EgoFrame(
        dx=rel_x * cos_e + rel_y * sin_e,
        dy=-rel_x * sin_e + rel_y * cos_e,
        forward_mps=speed * np.cos(heading - ego.heading_rad),
        heading=heading,
        speed=speed,
        length_m=length,
    )
    _last[:] = [(snapshot, frame)]
    return frame
