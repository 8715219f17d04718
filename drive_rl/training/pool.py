"""The env pool: N environments stepped together, reset by the loop with seeds it chooses.

:class:`EnvPool` is the local one (gymnasium vector envs, in worker processes or in-process), the
``pool_interface.Pool`` that the loop and its schedules use; a pool on other machines (Ray,
``ray_pool.RayPool``) fills the same interface.

Worker faults (a worker that dies or hangs is replaced and its episode replayed) are
``training/recovery.py``'s.
"""

from __future__ import annotations

import contextlib
import functools
import multiprocessing.connection
import os
import time
from dataclasses import dataclass
from typing import Any

import gymnasium as gym
import numpy as np

from drive_rl.agents.base import Action, as_actions
from drive_rl.config import Scenario
from drive_rl.errors import quiet_user_errors
from drive_rl.training.forkserver import preload_in_forkserver, uses_workers
from drive_rl.training.pool_env import make_env, quiet_worker
from drive_rl.training.pool_interface import StepData
from drive_rl.training.recovery import Recovery, WorkerLost, exit_reason, step_limit_s
from drive_rl.types import RoadGeometry


# --- the local pool -------------------------------------------------------------------------------
@dataclass(frozen=True)
class _Op:
    """An operation sent to every worker of a group: ``reset`` (seeds, options), ``step``
    (actions) or ``call`` (name, args)."""

    kind: str
    args: tuple


_LOST = (EOFError, ConnectionError)  # what a dead worker's pipe raises (BrokenPipe, reset)


class EnvPool:
    """The local pool: gymnasium vector envs with autoreset disabled.

    Where N > 1, and always for SUMO (libsumo runs one simulation per process), every env lives
    in its own worker process. ``groups`` > 1 splits the envs (in worker processes) into that
    many vector envs of consecutive indices that step independently: the loop can then act for
    one group while the others simulate (see ``schedules.Staggered``). A group whose worker
    dies is replaced as a whole and its envs replayed (see the module's docstring)."""

    def __init__(
        self,
        scenario: Scenario,
        n_envs: int,
        *,
        ego_driver: str = "policy",
        workers: bool | None = None,
        groups: int = 1,
        wait_limit_s: float | None = None,
    ) -> None:
        if n_envs < 1:
            raise ValueError("n_envs must be at least 1")
        if workers is None:
            workers = uses_workers(scenario, n_envs)
        pid = os.getpid() if workers else None
        self._fns = [
            functools.partial(make_env, scenario, i, ego_driver, pid) for i in range(n_envs)
        ]
        if groups < 1 or groups > n_envs or (groups > 1 and not workers):
            raise ValueError(f"{groups} groups need at least as many envs in worker processes")
        if workers:
            preload_in_forkserver(scenario.backend)
        bounds = np.linspace(0, n_envs, groups + 1).round().astype(int)
        self.group_envs: list[list[int]] = [
            list(range(bounds[g], bounds[g + 1])) for g in range(groups)
        ]
        self.n_envs = n_envs
        self.workers = workers
        self.scenario = scenario
        self.wait_limit_s = step_limit_s() if wait_limit_s is None else wait_limit_s
        self.recovery = Recovery(scenario, n_envs, groups)
        self.vectors: list[gym.vector.VectorEnv] = []
        for g in range(groups):
            if workers:
                self.vectors.append(self._new_workers(g))
            else:
                group_fns = [self._fns[i] for i in self.group_envs[g]]
                mode = gym.vector.AutoresetMode.DISABLED
                self.vectors.append(gym.vector.SyncVectorEnv(group_fns, autoreset_mode=mode))
        self._actions: list[np.ndarray] = [np.zeros(len(m), np.int64) for m in self.group_envs]
        self._ops: dict[int, _Op] = {}  # groups with an operation sent and not yet collected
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
        named = []
        for g, members in enumerate(self.group_envs):
            mask = np.array([i in seeds for i in members], bool)
            if not mask.any():
                continue
            seed_list: list[int | None] = [seeds.get(i) for i in members]
            options = {"reset_mask": mask, "info_snapshots": wanted}
            self._send(g, _Op("reset", (seed_list, options)))
            named.append((g, mask))
        for g, mask in named:
            members = self.group_envs[g]
            obs, infos = self._collect(g)
            obs = np.asarray(obs).reshape(len(members), d)
            for local, i in enumerate(members):
                if mask[local]:
                    all_obs[i] = obs[local]
                    all_infos[i] = env_info(infos, local)
        self.recovery.reset(seeds, wanted)
        return all_obs, all_infos

    def step(self, actions: np.ndarray) -> StepData:
        self.step_async(actions)
        return self.step_wait()

    def step_async(self, actions: np.ndarray, group: int | None = None) -> None:
        """Start a step of ``group`` (default all envs; ``actions`` for its envs, in order);
        with workers the simulators run while the caller does other work."""
        start = 0
        for g in self._groups(group):
            size = len(self.group_envs[g])
            part = as_actions(actions[start : start + size])
            start += size
            self._send(g, _Op("step", (part,)))

    @quiet_user_errors  # a worker's UserError: its one line, no traceback above
    def step_wait(self, group: int | None = None) -> StepData:
        """The results of the step started by ``step_async`` with the same ``group``."""
        parts = []
        for g in self._groups(group):
            (part,) = self._ops[g].args
            data = self._collect(g)
            done = np.asarray(data[2], bool) | np.asarray(data[3], bool)
            self.recovery.stepped(self.group_envs[g], part, done)
            parts.append(data)
        obs = np.concatenate([np.asarray(p[0]) for p in parts])
        rewards = np.concatenate([np.asarray(p[1], np.float32) for p in parts])
        terminated = np.concatenate([np.asarray(p[2], bool) for p in parts])
        truncated = np.concatenate([np.asarray(p[3], bool) for p in parts])
        infos = [env_info(p[4], i) for p in parts for i in range(len(p[1]))]
        return obs, rewards, terminated, truncated, infos

    def call_async(self, group: int, name: str, *args: Any) -> None:
        """Start ``name(*args)`` on every env of ``group``; with workers they run while the
        caller does other work. :meth:`call_wait` collects the results."""
        self._send(group, _Op("call", (name, args)))

    @property
    def calling(self) -> bool:
        """Whether some group has a call started and not yet collected."""
        return any(op.kind == "call" for op in self._ops.values())

    @quiet_user_errors  # a worker's UserError: its one line, no traceback above
    def call_wait(self, group: int) -> list[Any]:
        """The results of the call started by ``call_async`` on ``group``, in env order."""
        name, args = self._ops[group].args
        results = list(self._collect(group))
        self.recovery.called(self.group_envs[group], name, args, results)
        return results

    def _call(self, name: str, *args: Any) -> list[Any]:
        """``name`` called on every env, results in env order."""
        out: list[Any] = []
        for g in range(len(self.vectors)):
            self.call_async(g, name, *args)
            out.extend(self.call_wait(g))
        return out

    def replay(self, plans: dict[int, tuple[int, list[Action]]]) -> list[tuple[Any, dict] | None]:
        results = self._call("replay_episode", plans)
        if self._roads is None:
            # a resume's first call, made with every group idle: the lanes now, while a call to
            # every env is possible (once a group has a step in flight it is not)
            self._roads = self._call("road_geometry")
        return results

    def roads(self) -> list[RoadGeometry]:
        """Each env's static lanes, fetched once (valid after the first reset or replay)."""
        if self._roads is None:
            if self._ops:
                raise RuntimeError("roads() first called with a step in flight: call it earlier")
            self._roads = self._call("road_geometry")
        return self._roads

    def take_restarts(self) -> list[dict[str, Any]]:
        """The worker restarts since the last call (one record each, for metrics.jsonl)."""
        return self.recovery.take()

    def close(self) -> None:
        for g, vector in enumerate(self.vectors):
            if isinstance(vector, gym.vector.AsyncVectorEnv):
                # a step or chunk the loop no longer wants (the end of training): let it finish,
                # for a bounded while; a worker that does not is killed
                with contextlib.suppress(Exception):
                    if g in self._ops:
                        self._finish(g, self._ops[g], min(self.wait_limit_s, 30.0))
                _shut(vector)
            else:
                vector.close()
        self._ops.clear()

    # --- the worker side of every operation: sent, awaited (bounded), collected, recovered --------
    def _send(self, g: int, op: _Op) -> None:
        self._ops[g] = op
        if not isinstance(self.vectors[g], gym.vector.AsyncVectorEnv):
            if op.kind == "step":
                self._actions[g] = op.args[0]  # in-process envs step in step_wait
            return
        try:
            self._start(g, op)
        except WorkerLost as lost:
            self._rebuild(g, str(lost))

    def _collect(self, g: int) -> Any:
        """The result of group g's operation; a worker lost meanwhile is replaced, its env
        replayed and the operation sent again, until it answers (or ``MAX_FAILURES``)."""
        op = self._ops[g]
        vector = self.vectors[g]
        if not isinstance(vector, gym.vector.AsyncVectorEnv):
            del self._ops[g]
            if op.kind == "reset":
                seed_list, options = op.args
                return vector.reset(seed=seed_list, options=options)
            if op.kind == "step":
                return vector.step(op.args[0])
            name, args = op.args
            return vector.call(name, *args)  # type: ignore[attr-defined]  # runs in-process now
        while True:
            try:
                result = self._finish(g, op, self.wait_limit_s)
            except WorkerLost as lost:
                self._rebuild(g, str(lost))
                continue
            del self._ops[g]
            self.recovery.succeeded(g)
            return result

    def _start(self, g: int, op: _Op) -> None:
        vector = self.vectors[g]
        assert isinstance(vector, gym.vector.AsyncVectorEnv)
        try:
            if op.kind == "reset":
                seed_list, options = op.args
                vector.reset_async(seed=seed_list, options=options)
            elif op.kind == "step":
                vector.step_async(op.args[0])
            else:
                name, args = op.args
                vector.call_async(name, *args)
        except _LOST as error:
            raise WorkerLost(_lost_reason(vector, error)) from None

    def _finish(self, g: int, op: _Op, limit_s: float) -> Any:
        vector = self.vectors[g]
        assert isinstance(vector, gym.vector.AsyncVectorEnv)
        _await_answers(vector, limit_s)
        try:
            if op.kind == "reset":
                return vector.reset_wait()
            if op.kind == "step":
                return vector.step_wait()
            return vector.call_wait()
        except _LOST as error:
            raise WorkerLost(_lost_reason(vector, error)) from None

    def _rebuild(self, g: int, reason: str) -> None:
        """Replace group g's workers, replay its envs' episodes, send its operation again."""
        members = self.group_envs[g]
        while True:
            self.recovery.failed(g, members, reason)  # raises WorkerFailed at the limit
            _shut(self.vectors[g], limit_s=0.0)  # type: ignore[arg-type]
            try:
                self.vectors[g] = vector = self._new_workers(g)
                plans = self.recovery.plans(members)
                if plans:
                    replay = _Op("call", ("replay_episode", (plans,)))
                    self._start(g, replay)
                    self._finish(g, replay, self.wait_limit_s)
                    wanted = [self.recovery.traces[i].snapshots for i in members]
                    if any(wanted):  # the replay leaves snapshots off; a recorder wants them
                        vector.set_attr("_info_snapshot", wanted)
                self._start(g, self._ops[g])
                return
            except WorkerLost as again:
                reason = str(again)
            except _LOST as error:
                reason = _lost_reason(self.vectors[g], error)  # type: ignore[arg-type]

    def _new_workers(self, g: int) -> gym.vector.AsyncVectorEnv:
        fns = [self._fns[i] for i in self.group_envs[g]]
        mode = gym.vector.AutoresetMode.DISABLED
        try:
            # forkserver: workers do not inherit the parent's torch threads or simulator state
            return gym.vector.AsyncVectorEnv(
                fns, context="forkserver", autoreset_mode=mode, worker=quiet_worker
            )
        except _LOST as error:
            raise WorkerLost(f"died while starting ({type(error).__name__})") from None


def _await_answers(vector: gym.vector.AsyncVectorEnv, limit_s: float) -> None:
    """Wait until every worker of ``vector`` has answered, at most ``limit_s``; a worker that
    exits without answering, or does not answer in time, is lost (:class:`WorkerLost`)."""
    deadline = time.monotonic() + limit_s
    pairs = zip(vector.parent_pipes, vector.processes, strict=True)
    waiting = {pipe: process for pipe, process in pairs if pipe is not None}
    while waiting:
        left = deadline - time.monotonic()
        if left <= 0:
            process = next(iter(waiting.values()))
            raise WorkerLost(f"(pid {process.pid}) did not answer within {limit_s:.0f} s")
        sentinels = {process.sentinel: process for process in waiting.values()}
        ready = multiprocessing.connection.wait([*waiting, *sentinels], timeout=left)
        for item in ready:
            waiting.pop(item, None)  # type: ignore[call-overload]  # an answer (or the EOF)
        for item in ready:
            process = sentinels.get(item)  # type: ignore[call-overload]
            if process is not None and process in waiting.values():
                process.join(timeout=1.0)
                raise WorkerLost(f"(pid {process.pid}) {exit_reason(process.exitcode)}")


def _lost_reason(vector: gym.vector.AsyncVectorEnv, error: BaseException) -> str:
    for process in vector.processes:
        process.join(timeout=0.5)  # a dead worker's exit status trails its pipe's EOF a little
        if not process.is_alive():
            return f"(pid {process.pid}) {exit_reason(process.exitcode)}"
    return f"stopped answering ({type(error).__name__})"


def _shut(vector: gym.vector.AsyncVectorEnv, limit_s: float = 10.0) -> None:
    """Close ``vector``'s workers within ``limit_s``, killing those that do not exit; never
    waits on a dead worker (gymnasium's ``close`` would: its pipe gives EOFError or blocks)."""
    if getattr(vector, "closed", False):
        return
    if limit_s > 0:
        for pipe in vector.parent_pipes:
            if pipe is not None and not pipe.closed:
                with contextlib.suppress(OSError, ValueError):
                    pipe.send(("close", None))
    deadline = time.monotonic() + limit_s
    for process in vector.processes:
        process.join(timeout=max(0.0, deadline - time.monotonic()))
    for process in vector.processes:
        if process.is_alive():
            process.kill()
            process.join(timeout=5.0)
    for pipe in vector.parent_pipes:
        if pipe is not None:
            pipe.close()
    with contextlib.suppress(Exception):
        vector.error_queue.close()
        vector.error_queue.join_thread()
    vector.closed = True  # gymnasium's __del__ would close it again, waiting on the dead pipes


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
