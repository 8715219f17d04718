"""Evaluation: run a policy greedily on held-out seeds through the one loop, aggregate metrics.

Evaluation seeds start at 10,000 by default; training episodes reset with seeds of 2^31 and above
(``seeds.TRAIN_SEED_BASE``), so the two never meet.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

from drive_rl.agents.base import Agent
from drive_rl.config import Scenario
from drive_rl.env.metrics import aggregate
from drive_rl.errors import UserError
from drive_rl.training.hooks import EpisodeHook
from drive_rl.training.local_pool import LocalPool
from drive_rl.training.loop import EpisodeLoop, run_episodes
from drive_rl.training.pool_interface import Pool
from drive_rl.training.seeds import TRAIN_SEED_BASE, evaluation_seeds

DEFAULT_EVAL_SEED = 10_000


class EvaluationStopped(Exception):
    """A stop signal ended an evaluation before its last episode: it has no result."""


@dataclass
class EvalResult:
    name: str
    episodes: list[dict[str, Any]]  # per episode: seed + the METRIC_KEYS summary

    @property
    def metrics(self) -> dict[str, dict[str, float]]:
        return aggregate(self.episodes)

    def as_dict(self) -> dict[str, Any]:
        return {"metrics": self.metrics, "episodes": self.episodes}


def check_eval_seeds(first_seed: int, episodes: int) -> None:
    if episodes < 1:
        raise UserError(f"--episodes {episodes}: must be at least 1")
    if first_seed < 0 or first_seed + episodes > TRAIN_SEED_BASE:
        raise UserError(
            f"--seed {first_seed}: evaluation seeds must lie in [0, {TRAIN_SEED_BASE})"
            " so that they never meet training seeds"
        )


def evaluate(
    agent: Agent,
    pool: Pool,
    episodes: int,
    first_seed: int = DEFAULT_EVAL_SEED,
    hooks: Sequence[EpisodeHook] = (),
    name: str = "",
    stopped: Callable[[], bool] | None = None,
) -> EvalResult:
    """``episodes`` greedy episodes on seeds ``first_seed ..``; the agent learns nothing.
    :class:`EvaluationStopped` where ``stopped`` (asked before each step) said stop before the
    last was done: a partial evaluation is no evaluation."""
    check_eval_seeds(first_seed, episodes)
    seeds = evaluation_seeds(first_seed, episodes, pool.n_envs)
    loop = EpisodeLoop(pool, agent, seeds, explore=False, learn=False, hooks=hooks)
    loop.start()
    done = run_episodes(loop, episodes, stopped=stopped)
    if len(done) < episodes:
        raise EvaluationStopped(f"stopped after {len(done)} of {episodes} episodes")
    return EvalResult(
        name or getattr(agent, "name", "policy"), [{"seed": f.seed, **f.summary} for f in done]
    )


def evaluate_on(
    agent: Agent,
    scenario: Scenario,
    episodes: int,
    *,
    first_seed: int,
    n_envs: int = 1,
    ego_driver: str = "policy",
    hooks: Sequence[EpisodeHook] = (),
    name: str = "",
) -> EvalResult:
    """As :func:`evaluate`, with a pool of its own, closed afterwards."""
    check_eval_seeds(first_seed, episodes)
    pool = LocalPool(scenario, max(1, min(n_envs, episodes)), ego_driver=ego_driver)
    try:
        return evaluate(agent, pool, episodes, first_seed, hooks, name)
    finally:
        pool.close()


def summary_line(metrics: dict[str, dict[str, float]]) -> dict[str, float]:
    """The eval record of metrics.jsonl (the hooks contract)."""
    return {
        "return": metrics["return"]["mean"],
        "return_std": metrics["return"]["std"],
        "collision": metrics["collision"]["mean"],
        "success": metrics["success"]["mean"],
        "mean_speed_mps": metrics["mean_speed_mps"]["mean"],
    }
