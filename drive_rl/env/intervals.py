"""Means over seeds with 95 % bootstrap intervals: how far a metric would move on other episodes.

One setting (agent, scenario, hyperparameters, budget) trained with several seeds gives one
list of episode values per seed. Its figure is the mean over seeds of each seed's episode mean;
its interval is the percentile bootstrap of that figure with the episodes resampled within each
seed (a stratified bootstrap, as rliable's over runs within tasks): every resample keeps every
seed and draws as many episodes from it as it had. The bootstrap generator is seeded, so the
same episodes always give the same interval.

The interval (``low``..``high``) is for these seeds' evaluation: it says how far the figure
would move on other evaluation episodes, not with other training seeds. Beside it:
``seed_low``..``seed_high``, the same bootstrap with the seeds resampled too (each resample draws
as many seeds as there are, with replacement, then episodes within each), and ``per_seed``,
``seed_std``. With two or three seeds the seed interval is coarse (about the range of the
seeds' means), but it is the one to hold a rerun with other seeds against.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class BootstrapConfig:
    """How the intervals are drawn."""

    resamples: int = 2000
    """Bootstrap resamples per metric."""
    confidence: float = 0.95
    """Coverage of the percentile interval."""
    seed: int = 0
    """Seed of the bootstrap's own generator (the interval is repeatable)."""


DEFAULT_BOOTSTRAP = BootstrapConfig()


def seed_interval(
    values_by_seed: Sequence[Sequence[float]], config: BootstrapConfig = DEFAULT_BOOTSTRAP
) -> dict[str, float | list[float]]:
    """``mean`` over seeds of the per-seed means, its interval ``low``..``high`` (episodes
    resampled within seeds), ``seed_low``..``seed_high`` (seeds resampled too), ``per_seed``
    means and ``seed_std``; non-finite values (an episode with nothing ahead has an infinite
    time to collision) are left out, a seed with none left is skipped."""
    seeds = [np.asarray(v, dtype=float) for v in values_by_seed]
    seeds = [v[np.isfinite(v)] for v in seeds]
    per_seed = [float(v.mean()) if v.size else math.nan for v in seeds]
    kept = [v for v in seeds if v.size]
    if not kept:
        return {
            "mean": math.nan,
            "low": math.nan,
            "high": math.nan,
            "seed_low": math.nan,
            "seed_high": math.nan,
            "per_seed": per_seed,
            "seed_std": math.nan,
        }
    rng = np.random.default_rng(config.seed)
    resampled = np.zeros(config.resamples)  # (R,) the mean over seeds, per resample
    for values in kept:
        picks = rng.integers(0, values.size, size=(config.resamples, values.size))  # (R, n)
        resampled += values[picks].mean(axis=1)
    resampled /= len(kept)
    # seeds too: each resample draws the seeds with replacement, then episodes within each
    over_seeds = np.zeros(config.resamples)  # (R,)
    seed_picks = rng.integers(0, len(kept), size=(config.resamples, len(kept)))  # (R, S)
    for column in range(len(kept)):
        for k, values in enumerate(kept):
            rows = np.flatnonzero(seed_picks[:, column] == k)
            picks = rng.integers(0, values.size, size=(rows.size, values.size))
            over_seeds[rows] += values[picks].mean(axis=1)
    over_seeds /= len(kept)
    tail = (1.0 - config.confidence) / 2.0
    low, high = np.quantile(resampled, [tail, 1.0 - tail])
    seed_low, seed_high = np.quantile(over_seeds, [tail, 1.0 - tail])
    means = np.array([float(v.mean()) for v in kept])
    return {
        "mean": float(means.mean()),
        "low": float(low),
        "high": float(high),
        "seed_low": float(seed_low),
        "seed_high": float(seed_high),
        "per_seed": per_seed,
        "seed_std": float(means.std(ddof=1)) if means.size > 1 else 0.0,
    }


def metric_intervals(
    episodes_by_seed: Sequence[Sequence[Mapping[str, float]]],
    keys: Sequence[str],
    config: BootstrapConfig = DEFAULT_BOOTSTRAP,
) -> dict[str, dict[str, float | list[float]]]:
    """:func:`seed_interval` of every metric in ``keys``, from each seed's episode summaries."""
    return {
        key: seed_interval(
            [[e.get(key, math.nan) for e in episodes] for episodes in episodes_by_seed], config
        )
        for key in keys
    }
