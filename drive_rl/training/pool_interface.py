"""What the loop and its schedules need from a pool of environments, and where pools come from.

:class:`Pool` is the interface: ``local_pool.LocalPool`` fills it with local worker processes,
``ray_pool.RayPool`` with Ray actors (both on ``pool.BasePool``). A :class:`PoolMaker` builds
them for a run (``local_pool.LocalPoolMaker`` by default, ``ray_pool.RayPoolMaker`` with
``--ray``). Interfaces only.
"""

from __future__ import annotations

from typing import Any, Protocol

import gymnasium as gym
import numpy as np

from drive_rl.agents.base import Action
from drive_rl.config import Scenario
from drive_rl.types import RoadGeometry

StepData = tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, list[dict[str, Any]]]
"""(obs (B, D), rewards (B,), terminated (B,), truncated (B,), one info per env)."""

WAIT_LIMIT_S = 300.0
"""The longest a pool waits for one answer of a live worker before taking it for hung [s]: the
slowest honest answer is a chunk of a rollout or a reset on a large SUMO network (seconds)."""


class Pool(Protocol):
    """N environments in groups of consecutive indices that step independently.

    Methods taking ``group`` address one group; ``None`` means every env. Envs are reset only by
    the loop, with seeds it chooses (autoreset off), so every episode is reproducible from its
    seed and actions; ``replay`` rebuilds running episodes from them (exact resume), and a pool
    rebuilds an env whose worker died the same way."""

    scenario: Scenario
    n_envs: int
    workers: bool
    """Whether the envs live in other processes (their steps overlap the caller's work)."""
    group_envs: list[list[int]]
    """The env indices of each group."""
    observation_space: gym.Space
    action_space: gym.Space

    def reset(
        self, seeds: dict[int, int], snapshots: dict[int, bool] | None = None
    ) -> tuple[np.ndarray, list[dict[str, Any] | None]]: ...

    plans_resets: bool
    """Whether ``step_async`` takes ``resets``: the seed of each env's next episode, for the env
    to reset with at once should the step end the running one (``pool.BasePool``)."""

    def step_async(
        self, actions: np.ndarray, group: int | None = None, resets: dict[int, int] | None = None
    ) -> None: ...

    def step_wait(self, group: int | None = None) -> StepData: ...

    def call_async(self, group: int, name: str, *args: Any) -> None:
        """Start ``WorkerEnv.name(*args)`` on every env of ``group``."""
        ...

    def call_wait(self, group: int) -> list[Any]: ...

    @property
    def calling(self) -> bool:
        """Whether some group has a call started and not yet collected."""
        ...

    def replay(self, plans: dict[int, tuple[int, list[Action]]]) -> list[tuple[Any, dict] | None]:
        """Reset env i with ``plans[i]``'s seed and step its actions: its observation and info."""
        ...

    def roads(self) -> list[RoadGeometry]: ...

    def take_restarts(self) -> list[dict[str, Any]]:
        """The worker restarts since the last call (one record each, for metrics.jsonl)."""
        ...

    def close(self) -> None: ...


class PoolMaker(Protocol):
    """Where a run's envs live: ``local_pool.LocalPoolMaker`` (worker processes on this
    machine) or ``ray_pool.RayPoolMaker`` (Ray actors)."""

    def training_pool(self, scenario: Scenario, n_envs: int, agent: object) -> Pool:
        """The pool training ``agent`` (an instance or its class) uses."""
        ...

    def pool(self, scenario: Scenario, n_envs: int) -> Pool:
        """A pool for evaluation (lockstep, one group)."""
        ...
