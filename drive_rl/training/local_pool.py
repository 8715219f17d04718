"""The local pool: envs in worker processes on this machine (gymnasium vector envs), or in
this process; and the default ``PoolMaker``, which splits them into the groups of the agent's
schedule plan.

:class:`LocalPool` only sends and collects (``pool.BasePool`` does the rest): an operation goes
to every worker of a group's vector env, and every wait on a worker is bounded. A group whose
worker dies or hangs is replaced as a whole and its envs' episodes replayed
(``recovery.py``).
"""

from __future__ import annotations

import contextlib
import functools
import multiprocessing.connection
import os
import time
from copy import deepcopy
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium.error import AlreadyPendingCallError
from gymnasium.vector.async_vector_env import AsyncState
from gymnasium.vector.utils import concatenate, iterate

from drive_rl.config import Scenario
from drive_rl.traffic.maps import has_maps
from drive_rl.training.forkserver import preload_in_forkserver, uses_workers
from drive_rl.training.plan import schedule_plan
from drive_rl.training.pool import BasePool, Op
from drive_rl.training.pool_interface import Pool
from drive_rl.training.recovery import WorkerLost, exit_reason
from drive_rl.training.worker_env import RESET_KEY, PlannedStep, make_env, quiet_worker

_LOST = (EOFError, ConnectionError)  # what a dead worker's pipe raises (BrokenPipe, reset)


class LocalPool(BasePool):
    """Gymnasium vector envs with autoreset disabled.

    Where N > 1, and always for SUMO (libsumo runs one simulation per process), every env lives
    in its own worker process. ``groups`` > 1 splits the envs (in worker processes) into that
    many vector envs of consecutive indices that step independently: the loop can then act for
    one group while the others simulate (see ``staggered.Staggered``)."""

    def __init__(
        self,
        scenario: Scenario,
        n_envs: int,
        *,
        ego_driver: str = "policy",
        workers: bool | None = None,
        groups: int = 1,
        wait_limit_s: float | None = None,
        worker_niceness: int = 0,
    ) -> None:
        if n_envs < 1:
            raise ValueError("n_envs must be at least 1")
        if workers is None:
            workers = uses_workers(scenario, n_envs)
        pid = os.getpid() if workers else None
        self._fns = [
            functools.partial(make_env, scenario, i, ego_driver, pid, worker_niceness)
            for i in range(n_envs)
        ]
        if groups < 1 or groups > n_envs or (groups > 1 and not workers):
            raise ValueError(f"{groups} groups need at least as many envs in worker processes")
        if workers:
            preload_in_forkserver(scenario.backend)
        super().__init__(scenario, n_envs, groups, wait_limit_s)
        self.workers = workers
        # a worker env resets after the step that ended its episode (``PlannedStep``)
        self.plans_resets = workers and PLAN_RESETS
        self._on_maps = has_maps(scenario)
        self.vectors: list[gym.vector.VectorEnv] = []
        for g in range(groups):
            if workers:
                self.vectors.append(self._new_workers(g))
            else:
                group_fns = [self._fns[i] for i in self.group_envs[g]]
                mode = gym.vector.AutoresetMode.DISABLED
                self.vectors.append(gym.vector.SyncVectorEnv(group_fns, autoreset_mode=mode))
        self.observation_space = self.vectors[0].single_observation_space
        self.action_space = self.vectors[0].single_action_space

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

    # --- sent, awaited (bounded), collected, recovered ----------------------------------------
    def _send(self, g: int, op: Op) -> None:
        self._ops[g] = op
        if not isinstance(self.vectors[g], gym.vector.AsyncVectorEnv):
            return  # in-process envs run the operation when it is collected
        try:
            self._start(g, op)
        except WorkerLost as lost:
            self._rebuild(g, str(lost))

    def _answer(self, g: int, op: Op) -> Any:
        """Group g's answer; a worker lost meanwhile is replaced, its env replayed and the
        operation sent again, until it answers (or ``MAX_FAILURES``)."""
        vector = self.vectors[g]
        if isinstance(vector, gym.vector.AsyncVectorEnv):
            while True:
                try:
                    result = self._finish(g, op, self.wait_limit_s)
                    break
                except WorkerLost as lost:
                    self._rebuild(g, str(lost))
        elif op.kind == "reset":
            result = vector.reset(**_reset_arguments(self.group_envs[g], op))
        elif op.kind == "step":
            result = vector.step(op.args[0])
        else:
            name, args = op.args
            result = vector.call(name, *args)  # type: ignore[attr-defined]  # runs in-process now
        members = self.group_envs[g]
        if op.kind == "reset":
            obs, infos = result
            rows = np.asarray(obs).reshape(len(members), -1)
            named = op.args[0]
            return [(rows[k], env_info(infos, k)) for k, i in enumerate(members) if i in named]
        if op.kind == "step":
            obs, rewards, terminated, truncated, infos = result
            if isinstance(infos, list):  # one env's, as it sent it (``_step_answers``)
                per_env = infos
            else:
                per_env = [env_info(infos, k) for k in range(len(members))]
            if len(op.args) > 1:  # planned: the resets the envs did after it
                for i, info in zip(members, per_env, strict=True):
                    reset = info.pop(RESET_KEY, None)
                    if reset is not None:
                        self._prepared[i] = reset
            return obs, rewards, terminated, truncated, per_env
        return result

    def _prepared_answer(
        self, g: int, envs: list[int], seeds: dict[int, int], wanted: list[bool]
    ) -> list[tuple[Any, dict[str, Any]]] | None:
        if any(self._prepared.get(i, (None,))[0] != seeds[i] for i in envs):
            return None
        if self._on_maps and any(wanted[i] for i in envs):
            # a kept episode on maps: its reset info carries the road where the map changed,
            # which a reset without the snapshot wish (the worker's) left out: asked for again
            return None
        vector = self.vectors[g]
        members = self.group_envs[g]
        # what gymnasium's reset_wait makes of the named envs' answers (the others answer
        # nothing): their infos batched, then split again as ``_answer`` does
        infos: dict[str, Any] = {}
        for k, i in enumerate(members):
            if i in envs:
                infos = vector._add_info(infos, self._prepared[i][2], k)
        dtype = vector.single_observation_space.dtype
        return [
            (np.asarray(self._prepared[i][1], dtype=dtype).reshape(-1), env_info(infos, k))
            for k, i in enumerate(members)
            if i in envs
        ]

    def _start(self, g: int, op: Op) -> None:
        vector = self.vectors[g]
        assert isinstance(vector, gym.vector.AsyncVectorEnv)
        try:
            if op.kind == "reset":
                vector.reset_async(**_reset_arguments(self.group_envs[g], op))
            elif op.kind == "step" and len(op.args) > 1:
                _planned_step_async(vector, self.group_envs[g], op)
            elif op.kind == "step":
                vector.step_async(op.args[0])
            else:
                name, args = op.args
                vector.call_async(name, *args)
        except _LOST as error:
            raise WorkerLost(_lost_reason(vector, error)) from None

    def _finish(self, g: int, op: Op, limit_s: float) -> Any:
        vector = self.vectors[g]
        assert isinstance(vector, gym.vector.AsyncVectorEnv)
        _await_answers(vector, limit_s)
        try:
            if op.kind == "reset":
                return vector.reset_wait()
            if op.kind == "step":
                return _step_answers(vector) if vector.num_envs == 1 else vector.step_wait()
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
                    replay = Op("call", ("replay_episode", (plans,)))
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
            vector = gym.vector.AsyncVectorEnv(
                fns, context="forkserver", autoreset_mode=mode, worker=quiet_worker
            )
        except _LOST as error:
            raise WorkerLost(f"died while starting ({type(error).__name__})") from None
        vector._raise_if_errors = functools.partial(_raise_worker_errors, vector)  # type: ignore[method-assign]
        return vector


def _raise_worker_errors(vector: gym.vector.AsyncVectorEnv, successes: Any) -> None:
    """gymnasium's ``AsyncVectorEnv._raise_if_errors``, but a worker's UserError (a user's
    mistake found in its start-up, such as an ego that finds no gap) is raised without the
    worker's traceback logged above it: its one line is the report. gymnasium logs that
    traceback as a warning, which ``errors.quiet_user_errors`` used to hold back; but warnings
    are caught per process, not per thread, and the outputs' warm-up thread (matplotlib's import
    enters ``warnings.catch_warnings`` 33 times) could restore the printing mid-call: the
    traceback then reached the user (seen once in CI, tests/test_bad_inputs.py). Any other
    error is logged as gymnasium logs it."""
    from drive_rl.errors import UserError

    if all(successes):
        return
    errors = vector.num_envs - sum(successes)
    for n in range(errors):
        index, exctype, value, trace = vector.error_queue.get()
        if not issubclass(exctype, UserError):
            gym.logger.error(f"Received the following error from Worker-{index} - Shutting it down")
            gym.logger.error(f"{trace}")
        vector.parent_pipes[index].close()
        vector.parent_pipes[index] = None  # type: ignore[call-overload]  # as gymnasium does
        if n == errors - 1:
            if not issubclass(exctype, UserError):
                gym.logger.error("Raising the last exception back to the main process.")
            vector._state = AsyncState.DEFAULT
            raise exctype(value)


def _planned_step_async(vector: gym.vector.AsyncVectorEnv, members: list[int], op: Op) -> None:
    """``vector.step_async(actions)``, each env's action sent as a ``PlannedStep`` where the
    step op plans its reset or sets its snapshot wish (gymnasium's worker hands the env's
    ``step`` whatever it is sent)."""
    actions, resets, wishes = op.args
    vector._assert_is_running()
    if vector._state != AsyncState.DEFAULT:
        raise AlreadyPendingCallError(
            f"a planned step while waiting for a pending call to {vector._state.value}",
            str(vector._state.value),
        )
    sent = iterate(vector.action_space, actions)
    for i, pipe, action in zip(members, vector.parent_pipes, sent, strict=True):
        if i in resets or i in wishes:
            action = PlannedStep(action, resets.get(i), wishes.get(i))
        pipe.send(("step", action))
    vector._state = AsyncState.WAITING_STEP


def _reset_arguments(members: list[int], op: Op) -> dict[str, Any]:
    """A reset ``Op`` as gymnasium's vector reset takes it: a seed per env of the group (None
    for one not reset), a mask of those reset, and every env's snapshot wish (``WorkerEnv``
    picks its own entry)."""
    seeds, wanted = op.args
    mask = np.array([i in seeds for i in members], bool)
    seed_list: list[int | None] = [seeds.get(i) for i in members]
    return {"seed": seed_list, "options": {"reset_mask": mask, "info_snapshots": wanted}}


def _step_answers(
    vector: gym.vector.AsyncVectorEnv,
) -> tuple[Any, np.ndarray, np.ndarray, np.ndarray, list[dict[str, Any]]]:
    """The step of a one-env ``vector`` as gymnasium's ``step_wait`` gives it, but its info as
    :func:`env_info` would take it back out of the batched infos, without batching it first:
    for a staggered learner's one-env groups, gymnasium's merge of every info key into arrays
    and the split back were about a third of a millisecond of the parent's per step. The same
    values: a numpy scalar as its Python number (``.item()``, as the split gives it), the
    rest as sent (one env: no array of another env's type to cast it to)."""
    (pipe,) = vector.parent_pipes
    if vector._state != AsyncState.WAITING_STEP:
        raise gym.error.NoAsyncCallError("no step in flight", AsyncState.WAITING_STEP.value)
    answer, success = pipe.recv()
    vector._raise_if_errors([success])
    vector._state = AsyncState.DEFAULT
    obs, reward, terminated, truncated, info = answer
    observations: Any = vector.observations  # the worker wrote it there (shared memory)
    if not vector.shared_memory:
        observations = concatenate(vector.single_observation_space, [obs], observations)
    return (
        deepcopy(observations) if vector.copy else observations,
        np.array([reward], dtype=np.float64),
        np.array([terminated], dtype=np.bool_),
        np.array([truncated], dtype=np.bool_),
        [_as_split(info)],
    )


def _as_split(info: dict[str, Any]) -> dict[str, Any]:
    """One env's info as :func:`env_info` gives it back from gymnasium's batched infos."""
    out: dict[str, Any] = {}
    for key, value in info.items():
        if isinstance(value, dict):
            out[key] = _as_split(value)
        else:
            out[key] = value.item() if isinstance(value, np.generic) else value
    return out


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


PLAN_RESETS = True
"""Whether a pool of worker envs plans resets (``pool.BasePool.plans_resets``): False asks for
every reset after the step and waits for it, as before (an A/B of the two)."""


LEARNER_FIRST_NICENESS = 0
"""Added to the nice value of the workers of an off-policy learner's staggered or overlapped
pool (the parent acts for them and learns in between, so every worker waits on it). 0: the
workers at the parent's priority. +5 was tried (docs/benchmarks.md): idle, the same (DQN 3000
decisions, three pairs alternating: 18.9 against 19.3 s, medians); with other jobs on the machine
1.18x slower (57.1 against 48.5 s), the workers then being what waits. Scheduling only: the same
numbers in the same order."""


def training_pool(scenario: Scenario, n_envs: int, agent: object) -> LocalPool:
    """The local pool training ``agent`` (an instance or its class) uses, in the groups of its
    schedule plan (``plan.schedule_plan``); an off-policy learner's workers yield to it
    (:data:`LEARNER_FIRST_NICENESS`)."""
    plan = schedule_plan(agent, n_envs, uses_workers(scenario, n_envs))
    niceness = LEARNER_FIRST_NICENESS if plan.name in ("staggered", "overlapped") else 0
    return LocalPool(scenario, n_envs, groups=plan.groups, worker_niceness=niceness)


class LocalPoolMaker:
    """The default ``pool_interface.PoolMaker``: local pools (:class:`LocalPool`)."""

    def training_pool(self, scenario: Scenario, n_envs: int, agent: object) -> Pool:
        return training_pool(scenario, n_envs, agent)

    def pool(self, scenario: Scenario, n_envs: int) -> Pool:
        return LocalPool(scenario, n_envs)
