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


def ego_frame(snapshot: TrafficSnapshot) -> EgoFrame:
    ego, others = snapshot.ego, snapshot.others
    pos = np.array([(o.x_m, o.y_m) for o in others]).reshape(-1, 2)  # (M, 2)
    heading = np.array([o.heading_rad for o in others])  # (M,)
    speed = np.array([o.speed_mps for o in others])  # (M,)
    cos_e, sin_e = np.cos(ego.heading_rad), np.sin(ego.heading_rad)
    rel = pos - (ego.x_m, ego.y_m)
    return EgoFrame(
        dx=rel[:, 0] * cos_e + rel[:, 1] * sin_e,
        dy=-rel[:, 0] * sin_e + rel[:, 1] * cos_e,
        forward_mps=speed * np.cos(heading - ego.heading_rad),
        heading=heading,
        speed=speed,
        length_m=np.array([o.length_m for o in others]),
    )
