"""The env pool: N environments stepped together, reset by the loop with seeds it chooses.

:class:`Pool` is what the loop and its schedules need from one; :class:`EnvPool` is the local
one (gymnasium vector envs, in worker processes or in-process). A pool on other machines (Ray)
fills the same interface.
"""

from __future__ import annotations

import contextlib
import functools
import os
from typing import Any, Protocol

import gymnasium as gym
import numpy as np

from drive_rl.config import Scenario
from drive_rl.errors import quiet_user_errors
from drive_rl.training.forkserver import preload_in_forkserver, uses_workers
from drive_rl.training.pool_env import make_env
from drive_rl.types import RoadGeometry

StepData = tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, list[dict[str, Any]]]
"""(obs (B, D), rewards (B,), terminated (B,), truncated (B,), one info per env)."""


class Pool(Protocol):
    """N environments in groups of consecutive indices that step independently.

    Methods taking ``group`` address one group; ``None`` means every env. Envs are reset only by
    the loop, with seeds it chooses (autoreset off), so every episode is reproducible from its
    seed and actions; ``replay`` rebuilds running episodes from them (exact resume)."""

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

    def step_async(self, actions: np.ndarray, group: int | None = None) -> None: ...

    def step_wait(self, group: int | None = None) -> StepData: ...

    def call_async(self, group: int, name: str, *args: Any) -> None:
        """Start ``PoolEnv.name(*args)`` on every env of ``group``."""
        ...

    def call_wait(self, group: int) -> list[Any]: ...

    @property
    def calling(self) -> bool:
        """Whether some group has a call started and not yet collected."""
        ...

    def replay(self, plans: dict[int, tuple[int, list[int]]]) -> list[tuple[Any, dict] | None]:
        """Reset env i with ``plans[i]``'s seed and step its actions: its observation and info."""
        ...

    def roads(self) -> list[RoadGeometry]: ...

    def close(self) -> None: ...


class EnvPool:
    """The local pool: gymnasium vector envs with autoreset disabled.

    Where N > 1, and always for SUMO (libsumo runs one simulation per process), every env lives
    in its own worker process. ``groups`` > 1 splits the envs (in worker processes) into that
    many vector envs of consecutive indices that step independently: the loop can then act for
    one group while the others simulate (see ``schedules.Staggered``)."""

    def __init__(
        self,
        scenario: Scenario,
        n_envs: int,
        *,
        ego_driver: str = "policy",
        workers: bool | None = None,
        groups: int = 1,
    ) -> None:
        if n_envs < 1:
            raise ValueError("n_envs must be at least 1")
        if workers is None:
            workers = uses_workers(scenario, n_envs)
        pid = os.getpid() if workers else None
        fns = [functools.partial(make_env, scenario, i, ego_driver, pid) for i in range(n_envs)]
        if groups < 1 or groups > n_envs or (groups > 1 and not workers):
            raise ValueError(f"{groups} groups need at least as many envs in worker processes")
        mode = gym.vector.AutoresetMode.DISABLED
        if workers:
            preload_in_forkserver(scenario.backend)
        bounds = np.linspace(0, n_envs, groups + 1).round().astype(int)
        self.group_envs: list[list[int]] = [
            list(range(bounds[g], bounds[g + 1])) for g in range(groups)
        ]
        self.vectors: list[gym.vector.VectorEnv] = []
        for members in self.group_envs:
            group_fns = [fns[i] for i in members]
            if workers:
                # forkserver: workers do not inherit the parent's torch threads or simulator state
                self.vectors.append(
                    gym.vector.AsyncVectorEnv(group_fns, context="forkserver", autoreset_mode=mode)
                )
            else:
                self.vectors.append(gym.vector.SyncVectorEnv(group_fns, autoreset_mode=mode))
        self.n_envs = n_envs
        self.workers = workers
        self._actions: list[np.ndarray] = [np.zeros(len(m), np.int64) for m in self.group_envs]
        self._in_flight: set[int] = set()  # groups with a step started and not yet collected
        self._calling: dict[int, tuple[str, tuple]] = {}  # groups with a call not yet collected
        self.scenario = scenario
        self.observation_space = self.vectors[0].single_observation_space
        self.action_space = self.vectors[0].single_action_space
        self._roads: list[RoadGeometry] | None = None

    def _groups(self, group: int | None) -> list[int]:
        return list(range(len(self.vectors))) if group is None else [group]

    @quiet_user_errors  # a worker's UserError: its one line, no traceback above
    def reset(
        self, seeds: dict[int, int], snapshots: dict[int, bool] | None = None
    ) -> tuple[np.ndarray, list[dict[str, Any] | None]]:
        """Reset the envs named in ``seeds``; their observations (others' rows are stale).
        ``snapshots[i]``: whether env i's step infos carry the full ``snapshot`` this episode
        (default yes); recorders need it, training and evaluation without them do not.
        Only groups without a step in flight may be named."""
        wanted = [True] * self.n_envs  # indexed by the global env index (``PoolEnv.index``)
        for i in seeds:
            wanted[i] = True if snapshots is None else bool(snapshots.get(i, True))
        d = int(np.prod(self.observation_space.shape or (1,)))
        all_obs = np.zeros((self.n_envs, d), np.float32)
        all_infos: list[dict[str, Any] | None] = [None] * self.n_envs
        for vector, members in zip(self.vectors, self.group_envs, strict=True):
            mask = np.array([i in seeds for i in members], bool)
            if not mask.any():
                continue
            seed_list: list[int | None] = [seeds.get(i) for i in members]
            options = {"reset_mask": mask, "info_snapshots": wanted}
            obs, infos = vector.reset(seed=seed_list, options=options)  # type: ignore[arg-type]
            obs = np.asarray(obs).reshape(len(members), d)
            for local, i in enumerate(members):
                if mask[local]:
                    all_obs[i] = obs[local]
                    all_infos[i] = env_info(infos, local)
        return all_obs, all_infos

    def step(self, actions: np.ndarray) -> StepData:
        self.step_async(actions)
        return self.step_wait()

    def step_async(self, actions: np.ndarray, group: int | None = None) -> None:
        """Start a step of ``group`` (default all envs; ``actions`` for its envs, in order);
        with workers the simulators run while the caller does other work."""
        start = 0
        for g in self._groups(group):
            vector, size = self.vectors[g], len(self.group_envs[g])
            part = np.asarray(actions[start : start + size], np.int64)
            start += size
            self._in_flight.add(g)
            if isinstance(vector, gym.vector.AsyncVectorEnv):
                vector.step_async(part)
            else:
                self._actions[g] = part  # in-process envs step in step_wait

    @quiet_user_errors  # a worker's UserError: its one line, no traceback above
    def step_wait(self, group: int | None = None) -> StepData:
        """The results of the step started by ``step_async`` with the same ``group``."""
        parts = []
        for g in self._groups(group):
            vector = self.vectors[g]
            self._in_flight.discard(g)
            if isinstance(vector, gym.vector.AsyncVectorEnv):
                parts.append(vector.step_wait())
            else:
                parts.append(vector.step(self._actions[g]))
        obs = np.concatenate([np.asarray(p[0]) for p in parts])
        rewards = np.concatenate([np.asarray(p[1], np.float32) for p in parts])
        terminated = np.concatenate([np.asarray(p[2], bool) for p in parts])
        truncated = np.concatenate([np.asarray(p[3], bool) for p in parts])
        infos = [env_info(p[4], i) for p in parts for i in range(len(p[1]))]
        return obs, rewards, terminated, truncated, infos

    def call_async(self, group: int, name: str, *args: Any) -> None:
        """Start ``name(*args)`` on every env of ``group``; with workers they run while the
        caller does other work. :meth:`call_wait` collects the results."""
        vector = self.vectors[group]
        self._calling[group] = (name, args)
        if isinstance(vector, gym.vector.AsyncVectorEnv):
            vector.call_async(name, *args)

    @property
    def calling(self) -> bool:
        """Whether some group has a call started and not yet collected."""
        return bool(self._calling)

    @quiet_user_errors  # a worker's UserError: its one line, no traceback above
    def call_wait(self, group: int) -> list[Any]:
        """The results of the call started by ``call_async`` on ``group``, in env order."""
        vector = self.vectors[group]
        name, args = self._calling.pop(group)
        if isinstance(vector, gym.vector.AsyncVectorEnv):
            return list(vector.call_wait())
        return list(vector.call(name, *args))  # type: ignore[attr-defined]  # runs in-process now

    @quiet_user_errors  # a worker's UserError: its one line, no traceback above
    def _call(self, name: str, *args: Any) -> list[Any]:
        """``name`` called on every env, results in env order."""
        out: list[Any] = []
        for vector in self.vectors:
            out.extend(vector.call(name, *args))  # type: ignore[attr-defined]
        return out

    def replay(self, plans: dict[int, tuple[int, list[int]]]) -> list[tuple[Any, dict] | None]:
        results = self._call("replay_episode", plans)
        if self._roads is None:
            # a resume's first call, made with every group idle: the lanes now, while a call to
            # every env is possible (once a group has a step in flight it is not)
            self._roads = self._call("road_geometry")
        return results

    def roads(self) -> list[RoadGeometry]:
        """Each env's static lanes, fetched once (valid after the first reset or replay)."""
        if self._roads is None:
            if self._in_flight or self._calling:
                raise RuntimeError("roads() first called with a step in flight: call it earlier")
            self._roads = self._call("road_geometry")
        return self._roads

    def close(self) -> None:
        for g, vector in enumerate(self.vectors):
            if isinstance(vector, gym.vector.AsyncVectorEnv):
                # a step or chunk the loop no longer wants (the end of training): let it finish
                with contextlib.suppress(Exception):
                    if g in self._in_flight:
                        vector.step_wait()
                    elif g in self._calling:
                        vector.call_wait()
            vector.close()


def env_info(infos: dict[str, Any], i: int) -> dict[str, Any]:
    """Env i's info out of gymnasium's batched infos (``_key`` masks, object arrays)."""
    out: dict[str, Any] = {}
    for key, value in infos.items():
        if key.startswith("_"):
            continue
        present = infos.get("_" + key)
        if present is not None and not present[i]:
            continue
        if isinstance(value, dict):
            out[key] = env_info(value, i)
        else:
            item = value[i]
            out[key] = item.item() if isinstance(item, np.generic) else item
    return out
