"""Env workers on Ray: each env in a Ray actor, behind the same ``Pool`` the loop uses.

``drive-rl train --ray [ADDRESS]`` puts every env of the run in its own actor (one simulator per
actor process, so libsumo's one-simulation-per-process rule holds on every node) and every
schedule plays them as it plays local workers: the same groups, the same seeds, the same
operations in the same order, so a run gives the same metrics with and without ``--ray``
(tested). Only plain data travels: an actor gets the scenario (frozen dataclasses, as a local
worker does; so an override made in this process, such as eval's ``--shield off``, and a path
relative to this process's folder reach it as they are) and its env index and builds the env
itself (no live object is pickled), then resets, steps and runs the pool's calls
by name (``WorkerEnv``: rollout chunks, replays, road geometry). :class:`RayPool` only sends
and collects; ``pool.BasePool`` does the rest.

Faults: an actor that dies (its process killed, its node lost) or does not answer within the
wait limit (``WAIT_LIMIT_S``, or ``$DRIVE_RL_STEP_LIMIT_S``) is killed and replaced by a new one,
on any node that has room, after a back-off that grows with the failures in a row
(``recovery.retry_delay_s``: 1 s, then 2 s; ``MAX_FAILURES`` in a row stop the run with one
line). Ray restarts nothing itself (no ``max_restarts``, no task retries): the pool rebuilds the
new actor's env by replaying its episode's seed and actions, then sends the operation again
(``recovery.Recovery``, the same bookkeeping as the local pool), so nothing of a broken step
reaches the learner. Each restart is a ``worker_restart`` line in metrics.jsonl, as on local
workers. Every wait is bounded, and SIGTERM or Ctrl-C ends it within seconds: the actors'
answers get ``STOP_GRACE_S`` more (a step in flight finishes and the run stops at its clean
point), then the wait ends with one line. A lost head (``ray_cluster``: its watch thread, and
``check_head`` at a failure and every ``HEAD_CHECK_S`` of a wait) stops the run in one line.
Ray is an optional dependency (``pip install drive-rl[ray]``), imported only here and in
``ray_cluster.py``, when used.
"""

from __future__ import annotations

import math
import os
import signal
import time
from typing import Any

import numpy as np

from drive_rl.agents.base import Action, plain_action
from drive_rl.config import Scenario
from drive_rl.errors import UserError
from drive_rl.training import ray_cluster
from drive_rl.training.plan import schedule_plan
from drive_rl.training.pool import BasePool, Op
from drive_rl.training.pool_interface import Pool
from drive_rl.training.ray_cluster import WaitEnded, connect, first_line, signals_end_the_wait
from drive_rl.training.recovery import MAX_FAILURES

START_LIMIT_S = 120.0
"""The longest the pool waits for its actors to be placed and their envs built [s]."""
HEAD_CHECK_S = 5.0  # how long a wait goes before it asks the head itself [s]

STOP_GRACE_S = 5.0
"""After SIGTERM or Ctrl-C, how much longer the pool waits for its actors' answers [s]."""


class EnvActor:
    """One env of a pool, in a Ray actor process: built from the scenario and its index."""

    def __init__(self, scenario: Scenario, index: int, ego_driver: str) -> None:
        from drive_rl.training.worker_env import make_env

        self.error: UserError | None = None
        try:
            self.env: Any = make_env(scenario, index, ego_driver)
        except UserError as error:  # raised on first use: one line in the trainer, no restarts
            self.error = error

    def place(self) -> tuple[str, int]:
        """Where this actor runs: its Ray node and process id."""
        import ray

        return ray.get_runtime_context().get_node_id(), os.getpid()

    def reset(self, seed: int, snapshots: bool) -> tuple[Any, dict]:
        self._check()
        return self.env.reset(seed=seed, options={"info_snapshot": snapshots})

    def step(self, action: Action) -> tuple[Any, float, bool, bool, dict]:
        self._check()
        return self.env.step(action)

    def call(self, name: str, *args: Any) -> Any:
        self._check()
        return getattr(self.env, name)(*args)

    def rebuild(self, plans: dict[int, tuple[int, list[Action]]], snapshots: bool) -> None:
        """Replay the running episode (a restarted actor); ``snapshots``: the episode's step
        infos carry the snapshot again (the replay itself leaves it off)."""
        self._check()
        self.env.replay_episode(plans)
        self.env.unwrapped._info_snapshot = snapshots

    def _check(self) -> None:
        if self.error is not None:
            raise self.error


class RayPool(BasePool):
    """``n_envs`` env actors in ``groups`` of consecutive indices (see ``pool_interface.Pool``)."""

    workers = True

    def __init__(
        self,
        scenario: Scenario,
        n_envs: int,
        *,
        ego_driver: str = "policy",
        groups: int = 1,
        wait_limit_s: float | None = None,
        cpus_per_env: float = 1.0,
    ) -> None:
        import ray

        from drive_rl.env.driving_env import env_spaces

        if n_envs < 1 or groups < 1 or groups > n_envs:
            raise ValueError(f"{groups} groups of {n_envs} envs")
        super().__init__(scenario, n_envs, groups, wait_limit_s)
        self.observation_space, self.action_space = env_spaces(scenario)
        # no restarts by Ray: the pool replaces a lost actor itself, after its back-off
        self._actor_cls = ray.remote(num_cpus=cpus_per_env, max_restarts=0, max_task_retries=0)(
            EnvActor
        )
        self._ego_driver = ego_driver
        self.actors: list[Any] = [self._new_actor(i) for i in range(n_envs)]
        self._refs: dict[int, dict[int, Any]] = {}  # each group's answers in flight, by env
        self._signalled: tuple[str, float] | None = None  # the first stop signal seen, and when
        refs = [actor.place.remote() for actor in self.actors]
        try:
            _, late = self._wait(refs, START_LIMIT_S)  # a signal seen within a second
            if late:
                raise ray.exceptions.GetTimeoutError
            places = ray.get(refs, timeout=self.wait_limit_s)
        except WaitEnded:
            self.close()
            raise UserError(f"--ray: stopped while {n_envs} env actors were being placed") from None
        except ray.exceptions.GetTimeoutError:
            self.close()
            raise UserError(
                f"--ray: {n_envs} env actors ({cpus_per_env:g} CPU each) not placed within "
                f"{START_LIMIT_S:.0f} s: the cluster has {ray.cluster_resources().get('CPU', 0):g} "
                "CPUs; use fewer --envs or add nodes"
            ) from None
        self.nodes: list[str] = [node for node, _ in places]  # each actor's Ray node
        self.pids: list[int] = [pid for _, pid in places]  # (when restarted, no longer)

    def close(self) -> None:
        for actor in getattr(self, "actors", []):
            _kill(actor)
        self._ops.clear()
        self._refs.clear()

    # --- sent, awaited (bounded), collected, recovered ----------------------------------------
    def _send(self, g: int, op: Op) -> None:
        self._ops[g] = op
        self._refs[g] = {i: self._submit(g, i, op) for i in self._addressed(g, op)}

    def _answer(self, g: int, op: Op) -> Any:
        """Each addressed env's answer; an actor lost meanwhile is replaced, its episode
        replayed and the operation sent to it again."""
        refs = self._refs.pop(g)
        results: dict[int, Any] = {}
        try:
            while True:
                got, lost = self._gather({i: r for i, r in refs.items() if i not in results})
                results.update(got)
                if not lost:
                    break
                self._recover(g, lost)
                refs = {i: self._submit(g, i, op) for i in lost}
        except WaitEnded as ended:
            waiting = ", ".join(map(str, sorted(set(refs) - set(results))))
            raise UserError(
                f"--ray: stopped by {ended} while waiting on env actor(s) {waiting} of scenario "
                f"{self.scenario.name} (no answer, or still being replaced, {STOP_GRACE_S:g} s "
                "after the signal); the last periodic checkpoint, if any, stays resumable"
            ) from None
        rows = [results[i] for i in self._addressed(g, op)]
        if op.kind == "reset":
            return [(obs, _plain(info)) for obs, info in rows]
        if op.kind == "step":
            dtype = self.observation_space.dtype
            return (
                np.stack([np.asarray(r[0], dtype) for r in rows]),
                np.array([r[1] for r in rows], np.float32),
                np.array([r[2] for r in rows], bool),
                np.array([r[3] for r in rows], bool),
                [_plain(r[4]) for r in rows],
            )
        return rows

    def _addressed(self, g: int, op: Op) -> list[int]:
        """The envs of group g that ``op`` goes to (a reset names some), in env order."""
        envs = self.group_envs[g]
        return [i for i in envs if i in op.args[0]] if op.kind == "reset" else envs

    def _submit(self, g: int, i: int, op: Op) -> Any:
        """``op`` sent to the actor of env i (of group g): the reference of its answer."""
        actor = self.actors[i]
        if op.kind == "reset":
            seeds, wanted = op.args
            return actor.reset.remote(int(seeds[i]), wanted[i])
        if op.kind == "step":
            (actions,) = op.args
            return actor.step.remote(plain_action(actions[i - self.group_envs[g][0]]))
        name, args = op.args
        return actor.call.remote(name, *args)

    def _gather(self, refs: dict[int, Any]) -> tuple[dict[int, Any], dict[int, str]]:
        """The answers that came within the wait limit, and the envs lost (with why)."""
        import ray

        by_ref = {ref: i for i, ref in refs.items()}
        ready, late = self._wait(list(by_ref), self.wait_limit_s, STOP_GRACE_S)
        got: dict[int, Any] = {}
        lost: dict[int, str] = {}
        for ref in ready:
            i = by_ref[ref]
            try:
                got[i] = ray.get(ref, timeout=self.wait_limit_s)
            except ray.exceptions.RayTaskError as error:
                cause = error.cause if hasattr(error, "cause") else None
                if isinstance(cause, UserError):
                    raise UserError(str(cause)) from None  # the env's one line
                raise
            except (ray.exceptions.RayActorError, ray.exceptions.ObjectLostError) as error:
                lost[i] = f"(actor {i}) died: {first_line(error)}"
        for ref in late:
            i = by_ref[ref]
            lost[i] = f"(actor {i}) did not answer within {self.wait_limit_s:.0f} s"
        return got, lost

    def _recover(self, g: int, lost: dict[int, str]) -> None:
        """Count the failure, back off, replace each lost actor, replay its episode."""
        while lost:
            ray_cluster.check_head()  # a lost head: one line now, not Ray's exit in 60 s
            envs = sorted(lost)
            delay_s = self.recovery.failed(g, envs, lost[envs[0]], backs_off=True)  # or stops
            for i in envs:
                _kill(self.actors[i])  # a hung one too: its CPU is free for the next
            self._wait([], delay_s)
            again: dict[int, str] = {}
            for i in envs:
                reason = self._replace(i)
                if reason is not None:
                    again[i] = reason
                    continue
                plans = self.recovery.plans([i])
                if plans:
                    snapshots = self.recovery.traces[i].snapshots
                    _, bad = self._gather({i: self.actors[i].rebuild.remote(plans, snapshots)})
                    again.update(bad)
            lost = again

    def _replace(self, i: int) -> str | None:
        """A new actor for env i, placed within ``START_LIMIT_S``; why not, or None."""
        import ray

        self.actors[i] = self._new_actor(i)
        ref = self.actors[i].place.remote()
        ready, _ = self._wait([ref], START_LIMIT_S)
        if not ready:
            return f"(actor {i}) not placed again within {START_LIMIT_S:.0f} s"
        try:
            self.nodes[i], self.pids[i] = ray.get(ref, timeout=self.wait_limit_s)
        except (ray.exceptions.RayActorError, ray.exceptions.GetTimeoutError) as error:
            return f"(actor {i}) died again: {first_line(error)}"
        return None

    def _new_actor(self, i: int) -> Any:
        """Env i's actor (its env built from the scenario)."""
        return self._actor_cls.remote(self.scenario, i, self._ego_driver)  # type: ignore[attr-defined]

    def _wait(self, refs: list[Any], limit_s: float, grace_s: float = 0.0) -> tuple[list, list]:
        """``ray.wait`` for every one of ``refs`` (none: a pause), at most ``limit_s``, in
        slices of a second; the answers and the refs still late. After SIGTERM or Ctrl-C (the
        handler that was there, train's, has marked the run as stopping), answers still come
        for ``grace_s`` from the signal, then the wait ends (:class:`WaitEnded`, with the
        signal's name); the signal counts for every later wait of this pool too."""
        import ray

        ready: list[Any] = []
        late = list(refs)
        deadline = time.monotonic() + limit_s
        head_checked = time.monotonic()
        with signals_end_the_wait() as signals:
            while True:
                if late:
                    ray_cluster.raise_if_head_lost()  # as the head's watch saw it (1-2 s)
                if late and time.monotonic() - head_checked > HEAD_CHECK_S:
                    ray_cluster.check_head()  # Ray sees its head lost 30-60 s late
                    head_checked = time.monotonic()
                if signals and self._signalled is None:
                    self._signalled = (signal.Signals(signals[0]).name, time.monotonic())
                stop_by = math.inf if self._signalled is None else self._signalled[1] + grace_s
                slice_s = max(
                    0.0, min(1.0, deadline - time.monotonic(), stop_by - time.monotonic())
                )
                if late:
                    done, late = ray.wait(late, num_returns=len(late), timeout=slice_s)
                    ready += done
                    if not late:
                        return ready, late
                else:
                    time.sleep(min(0.2, slice_s))
                now = time.monotonic()
                if now >= stop_by and self._signalled is not None:
                    raise WaitEnded(self._signalled[0])
                if now >= deadline:
                    return ready, late


def _kill(actor: Any) -> None:
    """Kill ``actor`` for good (Ray starts no other in its place)."""
    import ray

    ray.kill(actor, no_restart=True)


class RayPoolMaker:
    """A run's envs on Ray (``pool_interface.PoolMaker``): joins or starts the cluster when
    made."""

    def __init__(self, address: str | None = None) -> None:
        connect(address)

    def training_pool(self, scenario: Scenario, n_envs: int, agent: object) -> Pool:
        """The groups of the agent's schedule plan with every env remote (``plan.py``), so that
        the schedule, and the run, are those of local workers."""
        plan = schedule_plan(agent, n_envs, workers=True)
        return RayPool(scenario, n_envs, groups=plan.groups)

    def pool(self, scenario: Scenario, n_envs: int) -> Pool:
        # an evaluation runs while the training actors wait: its actors reserve no CPU
        return RayPool(scenario, n_envs, cpus_per_env=0.0)


def _plain(info: dict[str, Any]) -> dict[str, Any]:
    """An env's info as the local pool hands it over (numpy scalars as Python numbers), so
    metrics come out the same to the last digit."""
    out: dict[str, Any] = {}
    for key, value in info.items():
        if isinstance(value, dict):
            out[key] = _plain(value)
        else:
            out[key] = value.item() if isinstance(value, np.generic) else value
    return out


__all__ = ["MAX_FAILURES", "EnvActor", "RayPool", "RayPoolMaker", "connect"]
