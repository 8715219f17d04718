"""Reward as named terms of a snapshot, weighted from the scenario file.

The terms and their combination follow highway-env's ``HighwayEnv._reward`` so returns are
comparable with the literature (always-SLOWER scores about 21 of 30 on highway-fast-v0):
``reward = lmap(sum_i w_i * term_i, [worst, best], [0, 1]) * on_road`` when normalised.
"""

from __future__ import annotations

import functools
import math

from drive_rl.config import RewardConfig
from drive_rl.env.ego_frame import cos
from drive_rl.env.metrics import ahead_in_lane
from drive_rl.env.score import DEFAULT_SCORE
from drive_rl.types import TrafficSnapshot

TERMS = (
    "collision",
    "high_speed",
    "right_lane",
    "lane_change",
    "progress",
    "infraction",
    "overspeed",
    "short_headway",
    "discomfort",
    "standing",
)
_WORST_CASES = ("collision", "infraction")  # each alone is the worst step, not their sum


def reward_terms(
    snapshot: TrafficSnapshot,
    previous: TrafficSnapshot,
    decision_period_s: float,
    config: RewardConfig,
) -> dict[str, float]:
    """Each term in [0, 1] (before weighting); ``infraction`` is the env's to set (it knows the
    outcomes), 0 here."""
    ego = snapshot.ego
    lo, hi = config.speed_range_mps
    # (numpy's cos, without numpy's call: ``ego_frame.cos``; the arithmetic on Python floats,
    # the same IEEE operations as on its scalar)
    forward_speed = ego.speed_mps * cos(ego.heading_rad - snapshot.lane_heading_rad)
    # (max() written out: the first argument unless the second is larger, as the builtin picks)
    period_m = hi * decision_period_s
    progress = (snapshot.distance_m - previous.distance_m) / (1e-9 if period_m < 1e-9 else period_m)
    lanes = snapshot.lane_count - 1
    over_mps = ego.speed_mps - snapshot.speed_limit_mps
    return {
        "collision": float(snapshot.crashed),
        "high_speed": _unit((forward_speed - lo) / (hi - lo)),
        "right_lane": ego.lane_index / (1 if lanes < 1 else lanes),
        "lane_change": float(snapshot.lane_changed),
        "progress": _unit(progress),
        "infraction": 0.0,
        "overspeed": _unit((0.0 if over_mps < 0.0 else over_mps) / config.overspeed_mps),
        "short_headway": _short_headway(snapshot, config.short_headway_s),
        "discomfort": _discomfort(ego.acceleration_mps2, previous, decision_period_s),
        "standing": _standing(snapshot, config.standing_mps, config.standing_free_m),
    }


def _discomfort(accel: float, previous: TrafficSnapshot, decision_period_s: float) -> float:
    """1 where the step fails the score's comfort bounds (``score.comfort``), else 0."""
    bounds = DEFAULT_SCORE
    jerk = (accel - previous.ego.acceleration_mps2) / decision_period_s
    comfortable = (
        bounds.min_accel_mps2 <= accel <= bounds.max_accel_mps2
        and abs(jerk) <= bounds.max_jerk_mps3
    )
    return 0.0 if comfortable else 1.0


def _short_headway(snapshot: TrafficSnapshot, headway_s: float, half_lane_m: float = 2.0) -> float:
    """``1 - gap / (speed x headway_s)`` to the nearest vehicle ahead within half a lane of the
    ego's heading line (``metrics.ahead_in_lane``), clipped to [0, 1]; 0 when
    the ego stands or nothing is ahead."""
    ego = snapshot.ego
    if ego.speed_mps <= 0.1:
        return 0.0
    ahead = ahead_in_lane(snapshot, half_lane_m)
    if not ahead:
        return 0.0
    nearest = ahead[0][0]
    for gap, _ in ahead:
        if gap < nearest:  # (min() written out: the first of the smallest, NaN kept as it keeps it)
            nearest = gap
    if not math.isfinite(nearest):
        return 0.0
    return _unit(1.0 - nearest / (ego.speed_mps * headway_s))


def _standing(snapshot: TrafficSnapshot, standing_mps: float, free_m: float) -> float:
    """``1 - speed / standing_mps`` clipped to [0, 1] where the way ahead is free: no red or
    yellow signal ahead at any distance (a cost 33 m before a red taught creeping into it:
    docs/generalisation-log.md), and for ``free_m`` no vehicle ahead in the ego's lane
    (``metrics.ahead_in_lane``), no give-way stop line, no listed junction foe the ego gives way
    to, its own lane not ending (a lane change to wait for); else 0, since waiting there may be
    what the rules ask."""
    ego = snapshot.ego
    if ego.speed_mps >= standing_mps:
        return 0.0
    signal = snapshot.signal
    if signal is not None and (
        signal.state in ("red", "yellow")
        or (signal.state == "yield" and signal.distance_m < free_m)
    ):
        return 0.0
    if any(foe.ego_yields for foe in snapshot.junction_foes):
        return 0.0
    own = snapshot.lanes_ahead[1]
    if own.present and not own.continues and own.distance_m < free_m:
        return 0.0
    if any(gap < free_m for gap, _ in ahead_in_lane(snapshot)):
        return 0.0
    return _unit(1.0 - ego.speed_mps / standing_mps)


def _unit(value: float) -> float:
    """``value`` clipped to [0, 1] (NaN stays NaN, as with np.clip)."""
    value = 0.0 if value < 0.0 else value  # min(max(value, 0.0), 1.0), without the builtins' calls
    return 1.0 if value > 1.0 else value


def total_reward(terms: dict[str, float], config: RewardConfig, *, on_road: bool) -> float:
    return weighed_reward(terms, config, on_road=on_road)[0]


def weighted_terms(
    terms: dict[str, float], config: RewardConfig, *, on_road: bool
) -> dict[str, float]:
    """Each term as the scenario weighs it: its share of the total, w_i * term_i, divided by
    (best - worst) where the reward is normalised (the total adds the constant -worst / (best -
    worst) to their sum), times on_road. What a recording shows: a term weighted 0 reads 0."""
    return weighed_reward(terms, config, on_road=on_road)[1]


def weighed_reward(
    terms: dict[str, float], config: RewardConfig, *, on_road: bool
) -> tuple[float, dict[str, float]]:
    """(:func:`total_reward`, :func:`weighted_terms`) in one pass over the weights (the env
    needs both every decision)."""
    weights, worst, best = _weighting(config)
    normalized = config.normalize and best > worst
    scale = float(on_road)
    if normalized:
        scale /= best - worst
    reward: float = 0  # sum() of the weighted terms, written out (the same additions, in order)
    weighted = {}
    for name, weight in weights:
        term = weight * terms[name]
        reward += term
        weighted[name] = term * scale
    if normalized:
        reward = (reward - worst) / (best - worst)
    return float(reward) * float(on_road), weighted


_WEIGHTINGS: dict[int, tuple[RewardConfig, tuple[tuple[str, float], ...], float, float]] = {}
"""``_weighting``'s answers by the config's identity (the config kept, so its id stays its own):
a scenario's config is one object, and hashing its fields each decision would cost as much as
working the weights out again."""


def _weighting(config: RewardConfig) -> tuple[tuple[tuple[str, float], ...], float, float]:
    """(each term's weight, in ``TERMS``' order; the worst and the best step reward) of a config,
    worked out once per config object: the reward is computed every decision."""
    known = _WEIGHTINGS.get(id(config))
    if known is None or known[0] is not config:
        weights = tuple((name, getattr(config, name)) for name in TERMS)
        known = _WEIGHTINGS[id(config)] = (config, weights, *_range_of(weights))
    return known[1], known[2], known[3]


@functools.cache
def _range_of(items: tuple[tuple[str, float], ...]) -> tuple[float, float]:
    """(worst, best) step reward: every positive term at 1, or the worst case and every other
    negative term at 1."""
    weights = dict(items)
    best = sum(max(w, 0.0) for n, w in weights.items() if n not in _WORST_CASES)
    worst = min(0.0, *(weights[n] for n in _WORST_CASES)) + sum(
        min(w, 0.0) for n, w in weights.items() if n not in _WORST_CASES
    )
    return worst, best
