"""The driving score of one episode: one number in [0, 1] to rank policies by.

Built like nuPlan's closed-loop score (Caesar et al. 2021, ``nuplan-devkit``'s
``closed_loop_reactive_agents`` weights) and CARLA's driving score (route completion times an
infraction penalty):

    score = multiplier * (w_p * progress + w_t * ttc + w_s * speed_limit + w_c * comfort)
                       / (w_p + w_t + w_s + w_c)

- ``multiplier``: the product over the episode's infractions of their multipliers, one factor
  per decision with that infraction (``ScoreConfig.multipliers``; CARLA compounds them the same
  way). A collision, leaving the road or being taken away by the simulator zero the episode, as
  nuPlan's at-fault collision and drivable-area multipliers do; a red light run costs 0.7 and a
  stall 0.7 (CARLA's red-light and blocked / minimum-speed penalties), a lane that ended on the
  route 0.5.
- ``progress``: the share of the route driven where the ego has a route (SUMO); elsewhere the
  distance driven against the distance at the speed limit over the same time (the reference:
  a driver that holds the limit all episode scores 1). On highway-env only a collision or
  leaving the road ends an episode early, and both zero the score, so the elapsed time is the
  scenario's duration in every episode that scores.
- ``ttc``: the share of decisions whose time to collision (``metrics.time_to_collision_s``) is at
  least ``ttc_threshold_s`` (nuPlan's 0.95 s; nuPlan scores 0/1 per scenario, this the share).
- ``speed_limit``: ``1 - mean overspeed / max_overspeed_mps`` (nuPlan's speed-limit compliance,
  its 2.23 m/s), at least 0.
- ``comfort``: the share of decisions whose longitudinal acceleration lies in
  [``min_accel_mps2``, ``max_accel_mps2``] and whose jerk (the change of acceleration over the
  decision period) is within ``max_jerk_mps3`` in magnitude: nuPlan's bounds.

Everything here is a pure function of per-decision arrays; ``EpisodeMetrics.summary`` calls it.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field

import numpy as np

# Where an env reports no speed limit: highway-env's highway roads are built with 30 m/s.
DEFAULT_SPEED_LIMIT_MPS = 30.0


def _default_multipliers() -> dict[str, float]:
    return {
        "collision": 0.0,
        "off_road": 0.0,
        "teleported": 0.0,
        "lane_ended": 0.5,
        "red_light": 0.7,
        "stalled": 0.7,
    }


@dataclass(frozen=True)
class ScoreConfig:
    """Every weight and threshold of the driving score, in one place."""

    multipliers: Mapping[str, float] = field(default_factory=_default_multipliers)
    """Per infraction (an ``env/outcomes.py`` name): the factor each decision with it costs."""
    progress_weight: float = 5.0
    """nuPlan's weight of ego progress."""
    ttc_weight: float = 5.0
    """nuPlan's weight of time to collision within bound."""
    speed_limit_weight: float = 4.0
    """nuPlan's weight of speed-limit compliance."""
    comfort_weight: float = 2.0
    """nuPlan's weight of comfort."""
    ttc_threshold_s: float = 0.95
    """A decision's time to collision counts as safe at or above this [s] (nuPlan's)."""
    max_overspeed_mps: float = 2.23
    """Mean overspeed that takes speed-limit compliance to 0 [m/s] (nuPlan's)."""
    min_accel_mps2: float = -4.05
    """Comfortable longitudinal acceleration, lower bound [m/s2] (nuPlan's)."""
    max_accel_mps2: float = 2.40
    """Comfortable longitudinal acceleration, upper bound [m/s2] (nuPlan's)."""
    max_jerk_mps3: float = 4.13
    """Comfortable longitudinal jerk, magnitude [m/s3] (nuPlan's)."""


DEFAULT_SCORE = ScoreConfig()

SCORE_FACTORS = ("progress", "ttc", "speed_limit", "comfort")
SCORE_KEYS = ("score", "score_multiplier", *(f"score_{name}" for name in SCORE_FACTORS))
"""The keys :func:`driving_score` returns (and ``EpisodeMetrics.summary`` carries)."""


def infraction_multiplier(counts: Mapping[str, int], config: ScoreConfig = DEFAULT_SCORE) -> float:
    """The product of each infraction's multiplier to the power of its count."""
    product = 1.0
    for name, count in counts.items():
        if count > 0:
            product *= config.multipliers.get(name, 1.0) ** count
    return product


def progress(
    distance_m: float,
    route_completion: float,
    speed_limits_mps: Sequence[float],
    decision_period_s: float,
) -> float:
    """Route completion where there is a route, else distance against the limit's distance."""
    if math.isfinite(route_completion):
        return float(min(1.0, max(0.0, route_completion)))
    reference_m = float(np.sum(speed_limits_mps)) * decision_period_s
    return float(min(1.0, max(0.0, distance_m / reference_m))) if reference_m > 0 else 0.0


def ttc_within_bound(ttcs_s: Sequence[float], config: ScoreConfig = DEFAULT_SCORE) -> float:
    ttc = np.asarray(ttcs_s, dtype=float)
    return float(np.mean(ttc >= config.ttc_threshold_s)) if ttc.size else 1.0


def speed_limit_compliance(
    speeds_mps: Sequence[float],
    speed_limits_mps: Sequence[float],
    config: ScoreConfig = DEFAULT_SCORE,
) -> float:
    speeds = np.asarray(speeds_mps, dtype=float)
    if not speeds.size:
        return 1.0
    overspeed = np.maximum(speeds - np.asarray(speed_limits_mps, dtype=float), 0.0)
    return float(max(0.0, 1.0 - overspeed.mean() / config.max_overspeed_mps))


def comfort(
    accelerations_mps2: Sequence[float],
    decision_period_s: float,
    config: ScoreConfig = DEFAULT_SCORE,
) -> float:
    accel = np.asarray(accelerations_mps2, dtype=float)  # (T,)
    if not accel.size:
        return 1.0
    jerk = np.concatenate([[0.0], np.diff(accel) / decision_period_s])  # (T,), none at the start
    ok = (
        (accel >= config.min_accel_mps2)
        & (accel <= config.max_accel_mps2)
        & (np.abs(jerk) <= config.max_jerk_mps3)
    )
    return float(ok.mean())


def driving_score(
    *,
    speeds_mps: Sequence[float],
    speed_limits_mps: Sequence[float],
    accelerations_mps2: Sequence[float],
    ttcs_s: Sequence[float],
    distance_m: float,
    route_completion: float,
    infraction_counts: Mapping[str, int],
    decision_period_s: float,
    config: ScoreConfig = DEFAULT_SCORE,
) -> dict[str, float]:
    """The score of one episode and each of its factors (keys :data:`SCORE_KEYS`)."""
    factors = {
        "progress": progress(distance_m, route_completion, speed_limits_mps, decision_period_s),
        "ttc": ttc_within_bound(ttcs_s, config),
        "speed_limit": speed_limit_compliance(speeds_mps, speed_limits_mps, config),
        "comfort": comfort(accelerations_mps2, decision_period_s, config),
    }
    weights = {
        "progress": config.progress_weight,
        "ttc": config.ttc_weight,
        "speed_limit": config.speed_limit_weight,
        "comfort": config.comfort_weight,
    }
    weighted = sum(weights[k] * factors[k] for k in SCORE_FACTORS) / sum(weights.values())
    multiplier = infraction_multiplier(infraction_counts, config)
    return {
        "score": multiplier * weighted,
        "score_multiplier": multiplier,
        **{f"score_{k}": v for k, v in factors.items()},
    }
