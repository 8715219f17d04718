"""The observation: a pure function of a snapshot, shared by every backend.

Layout (flat, float32, every entry in [-1, 1]):
    ego (5):           speed, target speed, lane position (0 leftmost .. 1 rightmost),
                       lane to the left exists, lane to the right exists
    N others (7 each): presence, dx, dy, dvx, dvy, cos dh, sin dh, in the ego's heading frame
                       (x ahead, y to the left), nearest first, absent rows all zero
Distances are normalised by ``range_m`` / ``lateral_range_m``, speeds by ``max_speed_mps``.
"""

from __future__ import annotations

import numpy as np

from drive_rl.traffic.scenario import ObservationConfig
from drive_rl.types import Maneuver, TrafficSnapshot

EGO_FEATURES = 5
VEHICLE_FEATURES = 7


def observation_size(config: ObservationConfig) -> int:
    return EGO_FEATURES + VEHICLE_FEATURES * config.vehicles


def observe(snapshot: TrafficSnapshot, config: ObservationConfig) -> np.ndarray:
    ego = snapshot.ego
    obs = np.zeros(observation_size(config), dtype=np.float64)
    v_max = config.max_speed_mps
    lanes = max(snapshot.lane_count - 1, 1)
    obs[0] = ego.speed_mps / v_max
    obs[1] = snapshot.target_speed_mps / v_max
    obs[2] = ego.lane_index / lanes if snapshot.lane_count > 1 else 0.0
    obs[3] = float(Maneuver.LANE_LEFT in snapshot.available)
    obs[4] = float(Maneuver.LANE_RIGHT in snapshot.available)

    if snapshot.others:
        others = snapshot.others
        pos = np.array([(o.x_m, o.y_m) for o in others])  # (M, 2)
        heading = np.array([o.heading_rad for o in others])  # (M,)
        speed = np.array([o.speed_mps for o in others])  # (M,)
        cos_e, sin_e = np.cos(ego.heading_rad), np.sin(ego.heading_rad)
        rel = pos - (ego.x_m, ego.y_m)
        dx = rel[:, 0] * cos_e + rel[:, 1] * sin_e  # ahead of the ego
        dy = -rel[:, 0] * sin_e + rel[:, 1] * cos_e  # to its left
        distance = np.hypot(dx, dy)
        seen = np.flatnonzero(np.isfinite(distance) & (distance <= config.range_m))
        nearest = seen[np.argsort(distance[seen], kind="stable")][: config.vehicles]
        dh = heading[nearest] - ego.heading_rad
        vx = speed[nearest] * np.cos(dh) - ego.speed_mps  # relative, ego frame
        vy = speed[nearest] * np.sin(dh)
        rows = np.stack(
            [
                np.ones(len(nearest)),
                dx[nearest] / config.range_m,
                dy[nearest] / config.lateral_range_m,
                vx / v_max,
                vy / v_max,
                np.cos(dh),
                np.sin(dh),
            ],
            axis=1,
        )  # (K, 7)
        obs[EGO_FEATURES : EGO_FEATURES + rows.size] = rows.ravel()
    # Never let a simulator's sentinel or a NaN reach the policy.
    np.nan_to_num(obs, copy=False, nan=0.0, posinf=1.0, neginf=-1.0)
    return np.clip(obs, -1.0, 1.0).astype(np.float32)
