"""Driving metrics: pure functions of snapshots, and their per-episode summary.

``time_to_collision_s`` is measured to the nearest vehicle ahead in the ego's lane: the gap
between bumpers over the closing speed, ``inf`` when nothing closes in. Each episode's outcome
(``env/outcomes.py``) is a 0/1 metric ``outcome_<name>``, so its mean over episodes is the share
of episodes that ended that way; ``route_completion`` is the fraction of the route driven (only
where the ego has a route). ``score`` and its factors ``score_*`` are the driving score
(``env/score.py``).
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field

import numpy as np

from drive_rl.env.ego_frame import ego_frame
from drive_rl.env.outcomes import NOT_INFRACTIONS, OUTCOMES
from drive_rl.env.score import DEFAULT_SPEED_LIMIT_MPS, SCORE_KEYS, driving_score
from drive_rl.types import TrafficSnapshot, VehicleState

OUTCOME_KEYS = tuple(f"outcome_{o.value}" for o in OUTCOMES)
METRIC_KEYS = (
    "return",
    "length",
    "collision",
    "success",
    "mean_speed_mps",
    "distance_m",
    "lane_changes_per_km",
    "min_ttc_s",
    "rms_accel_mps2",
    "rms_jerk_mps3",
    "shield_interventions",
    "unsafe_picks",
    "shield_active",
    "route_completion",
    "infractions",
    "red_lights",
    "emergency_brakes",
    *OUTCOME_KEYS,
    *SCORE_KEYS,
)

# The eval table: (metric key, title, format); a "%" format is a rate, shown without its std.
TABLE_ROWS = (
    ("score", "driving score", "{:.2f}"),
    ("score_progress", "  progress", "{:.2f}"),
    ("score_ttc", "  TTC >= 0.95 s", "{:.2f}"),
    ("score_speed_limit", "  within speed limit", "{:.2f}"),
    ("score_comfort", "  comfort", "{:.2f}"),
    ("score_multiplier", "  infraction multiplier", "{:.2f}"),
    ("return", "return", "{:.2f}"),
    ("collision", "collision rate", "{:.0%}"),
    ("success", "success rate", "{:.0%}"),
    ("mean_speed_mps", "mean speed [m/s]", "{:.1f}"),
    ("distance_m", "distance [m]", "{:.0f}"),
    ("lane_changes_per_km", "lane changes / km", "{:.2f}"),
    ("min_ttc_s", "min TTC [s]", "{:.1f}"),
    ("rms_accel_mps2", "RMS accel [m/s2]", "{:.2f}"),
    ("rms_jerk_mps3", "RMS jerk [m/s3]", "{:.2f}"),
    ("length", "episode length", "{:.1f}"),
    ("shield_interventions", "shield overrides / ep", "{:.2f}"),
    ("unsafe_picks", "unsafe picks / ep", "{:.2f}"),
    ("route_completion", "route completion", "{:.0%}"),
    ("infractions", "infractions / ep", "{:.2f}"),
    ("red_lights", "red lights run / ep", "{:.2f}"),
    ("emergency_brakes", "emergency brakes / ep", "{:.2f}"),
    *((f"outcome_{o.value}", f"ended: {o.value.replace('_', ' ')}", "{:.0%}") for o in OUTCOMES),
)
OPTIONAL_ROWS = (
    "shield_interventions",
    "unsafe_picks",
    "route_completion",
    "infractions",
    "red_lights",
    "emergency_brakes",
    *(key for key in OUTCOME_KEYS if key != "outcome_time_limit"),
)
"""Rows the eval table shows only where some policy's mean is not 0."""


def ahead_in_lane(
    snapshot: TrafficSnapshot, half_lane_m: float = 2.0
) -> tuple[tuple[float, VehicleState], ...]:
    """(gap [m] bumper to bumper, at least 0; the vehicle) for each vehicle ahead of the ego
    within ``half_lane_m`` of its heading line: the geometry of the time to collision here and of
    the reward's short headway (worked out once per snapshot: both read the same)."""
    if _last_ahead and _last_ahead[0][0] is snapshot and _last_ahead[0][1] == half_lane_m:
        return _last_ahead[0][2]
    ego_length_m = snapshot.ego.length_m
    # the others in the ego's heading frame: the same rotation as the observation's, made once
    # per snapshot (``ego_frame``: ego-frame x ahead, y to the left)
    frame = ego_frame(snapshot)
    found = []
    for dx, dy, other in zip(frame.dx, frame.dy, snapshot.others, strict=True):
        if dx <= 0.0 or abs(dy) > half_lane_m:
            continue
        gap = dx - (ego_length_m + other.length_m) / 2.0
        found.append((0.0 if gap < 0.0 else gap, other))  # max(gap, 0.0), written out
    ahead = tuple(found)
    _last_ahead[:] = [(snapshot, half_lane_m, ahead)]
    return ahead


_last_ahead: list[tuple[TrafficSnapshot, float, tuple[tuple[float, VehicleState], ...]]] = []
"""The last snapshot's vehicles ahead in the ego's lane (the info's TTC and the reward's)."""


def time_to_collision_s(snapshot: TrafficSnapshot, half_lane_m: float = 2.0) -> float:
    ego = snapshot.ego
    best = math.inf
    for gap, other in ahead_in_lane(snapshot, half_lane_m):
        closing = ego.speed_mps - other.speed_mps * math.cos(other.heading_rad - ego.heading_rad)
        if closing > 1e-6:
            ttc_s = gap / closing
            if ttc_s < best:  # min(best, ttc_s), written out
                best = ttc_s
    return best


@dataclass
class EpisodeMetrics:
    """Accumulates one episode, step by step, from the env's ``info``."""

    decision_period_s: float
    rewards: list[float] = field(default_factory=list)
    speeds: list[float] = field(default_factory=list)
    accelerations: list[float] = field(default_factory=list)
    ttcs: list[float] = field(default_factory=list)
    lane_changes: int = 0
    shield_interventions: int = 0  # maneuvers the safety shield replaced
    unsafe_picks: int = 0  # picks that failed the shield's checks, replaced or (judging) not
    shield_active: int = 0  # decisions at which the shield could intervene (a teacher fades)
    distance_m: float = 0.0
    crashed: bool = False
    finished: bool = False
    outcome: str | None = None  # how the episode ended (env/outcomes.py), once it has
    infractions: int = 0  # steps with an infraction other than a collision
    red_lights: int = 0
    emergency_brakes: int = 0
    route_length_m: float = 0.0
    speed_limits: list[float] = field(default_factory=list)  # [m/s] where the ego was
    infraction_counts: dict[str, int] = field(default_factory=dict)  # decisions with each

    def add(self, reward: float, info: dict, *, terminated: bool, truncated: bool) -> None:
        self.rewards.append(float(reward))
        self.speeds.append(float(info["speed_mps"]))
        self.accelerations.append(float(info["acceleration_mps2"]))
        self.ttcs.append(float(info["time_to_collision_s"]))
        self.lane_changes += int(info["lane_changed"])
        self.shield_interventions += int(info.get("shield_intervened", False))
        self.unsafe_picks += int(info.get("unsafe_pick", False))
        self.shield_active += int(info.get("shield_active", False))
        self.distance_m = float(info["distance_m"])
        self.crashed = bool(info["crashed"])
        found = [o for o in info.get("infractions", ()) if o not in NOT_INFRACTIONS]
        self.infractions += int(bool(found))
        self.red_lights += int(bool(info.get("ran_red_light", False)))
        self.emergency_brakes += int(bool(info.get("emergency_brake", False)))
        self.route_length_m = float(info.get("route_length_m", 0.0))
        self.speed_limits.append(float(info.get("speed_limit_mps", DEFAULT_SPEED_LIMIT_MPS)))
        for name in info.get("infractions", ()):
            self.infraction_counts[str(name)] = self.infraction_counts.get(str(name), 0) + 1
        if info.get("outcome"):  # the last step: the env judged the episode
            self.outcome = str(info["outcome"])
            self.finished = bool(info["success"])
        else:
            ended_well = truncated or info.get("route_finished", False)
            self.finished = bool(ended_well) and not self.crashed

    def summary(self) -> dict[str, float]:
        accel = np.asarray(self.accelerations)
        jerk = np.diff(accel) / self.decision_period_s if accel.size > 1 else np.zeros(1)
        km = self.distance_m / 1000.0
        route_completion = (
            min(1.0, self.distance_m / self.route_length_m) if self.route_length_m > 0 else math.nan
        )
        counts = dict(self.infraction_counts)
        if self.crashed:  # a crash is a collision whether or not the env named it
            counts["collision"] = max(1, counts.get("collision", 0))
        score = driving_score(
            speeds_mps=self.speeds,
            # an episode resumed from an older checkpoint has no limits for its first decisions
            speed_limits_mps=[DEFAULT_SPEED_LIMIT_MPS] * (len(self.speeds) - len(self.speed_limits))
            + self.speed_limits,
            accelerations_mps2=self.accelerations,
            ttcs_s=self.ttcs,
            distance_m=self.distance_m,
            route_completion=route_completion,
            infraction_counts=counts,
            decision_period_s=self.decision_period_s,
        )
        return {
            "return": float(sum(self.rewards)),
            "length": float(len(self.rewards)),
            "collision": float(self.crashed),
            "success": float(self.finished),
            "mean_speed_mps": float(np.mean(self.speeds)) if self.speeds else 0.0,
            "distance_m": self.distance_m,
            "lane_changes_per_km": self.lane_changes / km if km > 0 else 0.0,
            "min_ttc_s": float(min(self.ttcs, default=math.inf)),
            "rms_accel_mps2": float(np.sqrt(np.mean(accel**2))) if accel.size else 0.0,
            "rms_jerk_mps3": float(np.sqrt(np.mean(jerk**2))),
            "shield_interventions": float(self.shield_interventions),
            "unsafe_picks": float(self.unsafe_picks),
            # the share of the decisions: with ``mask = true`` a teacher's masking replaces
            # nothing (no intervention), so this is where its fade shows
            "shield_active": self.shield_active / len(self.rewards) if self.rewards else 0.0,
            "route_completion": route_completion,
            "infractions": float(self.infractions),
            "red_lights": float(self.red_lights),
            "emergency_brakes": float(self.emergency_brakes),
            **{key: float(self.outcome == key[len("outcome_") :]) for key in OUTCOME_KEYS},
            **score,
        }


def aggregate(episodes: list[dict[str, float]]) -> dict[str, dict[str, float]]:
    """Mean and std of every metric over episodes (``min_ttc_s`` over finite values only)."""
    out: dict[str, dict[str, float]] = {}
    for key in METRIC_KEYS:
        values = np.array([e.get(key, math.nan) for e in episodes], dtype=float)
        if key in ("min_ttc_s", "route_completion") or key not in episodes[0]:
            values = values[np.isfinite(values)]
        out[key] = {
            "mean": float(values.mean()) if values.size else math.nan,
            "std": float(values.std()) if values.size else math.nan,
        }
    out["episodes"] = {"mean": float(len(episodes)), "std": 0.0}
    return out


def as_dict(metrics: EpisodeMetrics) -> dict:
    return asdict(metrics)
