"""The driving score (env/score.py) and the intervals over seeds (env/intervals.py)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from drive_rl.env.intervals import BootstrapConfig, seed_interval
from drive_rl.env.metrics import EpisodeMetrics
from drive_rl.env.score import SCORE_KEYS, driving_score


def _info(step: int, speed: float, accel: float, ttc: float, **extra: object) -> dict:
    return {
        "speed_mps": speed,
        "acceleration_mps2": accel,
        "time_to_collision_s": ttc,
        "lane_changed": False,
        "distance_m": speed * (step + 1),
        "crashed": False,
        "infractions": [],
        "outcome": None,
        **extra,
    }


def _episode(rng: np.random.Generator, crash_at: int | None) -> EpisodeMetrics:
    """A random 10-decision episode; ``crash_at``: the same episode, crashed at that step."""
    metrics = EpisodeMetrics(decision_period_s=1.0)
    speeds = rng.uniform(5.0, 33.0, 10)
    accels = rng.uniform(-5.0, 3.0, 10)
    ttcs = rng.choice([0.5, 2.0, math.inf], 10)
    for step in range(10):
        crashed = crash_at is not None and step >= crash_at
        extra = {"crashed": True, "infractions": ["collision"]} if crashed else {}
        last = step == 9
        if last:
            extra["outcome"] = "collision" if crashed else "time_limit"
            extra["success"] = not crashed
        metrics.add(
            1.0,
            _info(step, speeds[step], accels[step], ttcs[step], **extra),
            terminated=last and crashed,
            truncated=last and not crashed,
        )
    return metrics


def test_a_crash_always_scores_below_the_same_episode_without_it() -> None:
    rng = np.random.default_rng(0)
    for case in range(200):
        seed = int(rng.integers(1 << 30))
        clean = _episode(np.random.default_rng(seed), None).summary()
        crashed = _episode(np.random.default_rng(seed), int(rng.integers(10))).summary()
        assert set(SCORE_KEYS) <= set(clean), case
        assert 0.0 < clean["score"] <= 1.0, case
        assert crashed["score"] < clean["score"], case


def test_factors_follow_nuplan_bounds() -> None:
    limits = [30.0] * 4
    calm = dict(
        speeds_mps=[30.0] * 4,
        speed_limits_mps=limits,
        accelerations_mps2=[0.0] * 4,
        ttcs_s=[math.inf] * 4,
        distance_m=120.0,
        route_completion=math.nan,
        infraction_counts={},
        decision_period_s=1.0,
    )
    assert driving_score(**calm)["score"] == pytest.approx(1.0)
    half_speed = driving_score(**{**calm, "distance_m": 60.0})
    assert half_speed["score_progress"] == pytest.approx(0.5)
    # over the limit by nuPlan's 2.23 m/s on average: speed-limit compliance 0
    fast = driving_score(**{**calm, "speeds_mps": [32.23] * 4})
    assert fast["score_speed_limit"] == pytest.approx(0.0)
    # a braking of -4.05 m/s2 is still comfortable, -4.1 is not; a jerk of 4.2 m/s3 is not
    assert driving_score(**{**calm, "accelerations_mps2": [-4.05, -4.05, -2.0, -2.0]})[
        "score_comfort"
    ] == pytest.approx(1.0)
    assert driving_score(**{**calm, "accelerations_mps2": [0.0, -4.1, -4.1, -4.1]})[
        "score_comfort"
    ] == pytest.approx(0.25)
    assert driving_score(**{**calm, "accelerations_mps2": [0.0, 0.0, 2.3, -1.9]})[
        "score_comfort"
    ] == pytest.approx(0.75)
    # TTC: the share of decisions at or above 0.95 s
    assert driving_score(**{**calm, "ttcs_s": [0.95, 0.9, 3.0, 0.1]})["score_ttc"] == pytest.approx(
        0.5
    )
    # a route, where there is one, is the progress; red lights compound
    routed = driving_score(
        **{**calm, "route_completion": 0.25, "infraction_counts": {"red_light": 2}}
    )
    assert routed["score_progress"] == pytest.approx(0.25)
    assert routed["score_multiplier"] == pytest.approx(0.49)
    assert driving_score(**{**calm, "infraction_counts": {"off_road": 1}})["score"] == 0.0


def test_seed_interval_is_repeatable_and_covers_the_mean() -> None:
    rng = np.random.default_rng(3)
    seeds = [rng.normal(loc, 1.0, 30) for loc in (0.0, 0.5, 1.0)]
    first = seed_interval(seeds)
    assert first == seed_interval(seeds)  # seeded: the same interval every time
    assert first["low"] < first["mean"] < first["high"]
    assert first["mean"] == pytest.approx(np.mean([s.mean() for s in seeds]))
    assert first["per_seed"] == pytest.approx([float(s.mean()) for s in seeds])
    # episodes resampled within seeds: about sd / sqrt(episodes * seeds) * 1.96 each side
    half = (first["high"] - first["low"]) / 2.0
    assert half == pytest.approx(1.96 / math.sqrt(90), rel=0.25)
    # seeds resampled too: wider, about the range of the seeds' means
    assert first["seed_low"] < first["low"] and first["seed_high"] > first["high"]
    assert first["seed_low"] == pytest.approx(seeds[0].mean(), abs=0.3)
    assert first["seed_high"] == pytest.approx(seeds[2].mean(), abs=0.3)
    other = seed_interval(seeds, BootstrapConfig(seed=1))
    assert other["low"] != first["low"]
    # infinite values (nothing ahead) are left out; a seed with none left is skipped
    assert seed_interval([[math.inf], [1.0, 3.0]])["mean"] == pytest.approx(2.0)
    assert math.isnan(seed_interval([[math.nan]])["mean"])


@pytest.mark.slow
def test_score_ranks_rule_slower_idle_random_on_highway(tmp_path) -> None:
    """50 episodes each on ``highway`` (seeds 20000..): rule 0.90 > slower 0.87 > idle 0.04 >
    random 0.02 (measured; about 6 minutes on 2 loaded cores, hence ``slow``)."""
    import json

    from conftest import main_cli

    out = tmp_path / "eval.json"
    policies = ("rule", "slower", "idle", "random")
    args = [a for p in policies for a in ("--policy", p)]
    done = main_cli("eval", *args, "--episodes", "50", "--seed", "20000", "--envs", "2",
                    "--json", str(out))  # fmt: skip
    assert done.returncode == 0, done.stderr
    report = json.loads(out.read_text())["policies"]
    scores = [report[p]["metrics"]["score"]["mean"] for p in policies]
    assert scores == sorted(scores, reverse=True) and len(set(scores)) == 4, scores
