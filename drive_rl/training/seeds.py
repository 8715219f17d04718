"""Seed plans: which seed each env's next episode resets with, a pure function of the run.

Every episode is reproducible from ``(seed, actions)`` alone, which is what makes ``--resume``
exact. Training episodes reset with seeds in [2^31, 2^32); evaluation seeds lie below, so the
two never meet.
"""

from __future__ import annotations

import functools
from collections.abc import Callable

import numpy as np

from drive_rl.config import TRAIN_SEED_BASE

__all__ = ["TRAIN_SEED_BASE", "SeedPlan", "evaluation_seeds", "train_seed", "training_seeds"]


def train_seed(run_seed: int, env_index: int, episode_of_env: int) -> int:
    """The reset seed of one env's n-th training episode, a pure function of the run's seed."""
    entropy = np.random.SeedSequence([run_seed, env_index, episode_of_env]).generate_state(1)
    return TRAIN_SEED_BASE + int(entropy[0]) % TRAIN_SEED_BASE


SeedPlan = Callable[[int, int], tuple[int, bool]]
"""(env index, n-th episode of that env) -> (reset seed, whether the episode counts).
Module-level functions bound with ``functools.partial``, so that worker processes unpickle it."""


def training_seeds(run_seed: int) -> SeedPlan:
    return functools.partial(_training_seed_plan, run_seed)


def _training_seed_plan(run_seed: int, env_index: int, episode_of_env: int) -> tuple[int, bool]:
    return train_seed(run_seed, env_index, episode_of_env), True


def evaluation_seeds(first_seed: int, episodes: int, n_envs: int) -> SeedPlan:
    """Env i plays seeds first+i, first+i+N, ...; episodes beyond ``episodes`` do not count."""
    return functools.partial(_evaluation_seed_plan, first_seed, episodes, n_envs)


def _evaluation_seed_plan(
    first: int, episodes: int, n_envs: int, env_index: int, episode_of_env: int
) -> tuple[int, bool]:
    slot = env_index + episode_of_env * n_envs
    return first + slot, slot < episodes


def staged_plan(plan: SeedPlan, stage: int) -> SeedPlan:
    """``plan`` with each seed carrying the stage of a fading shield (``env/teacher.py``)."""
    return functools.partial(_staged_seed_plan, plan, stage)


def _staged_seed_plan(
    plan: SeedPlan, stage: int, env_index: int, episode_of_env: int
) -> tuple[int, bool]:
    from drive_rl.env.teacher import staged_seed

    seed, counted = plan(env_index, episode_of_env)
    return staged_seed(seed, stage), counted
