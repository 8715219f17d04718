"""Env workers on Ray: each env in a Ray actor, behind the same ``Pool`` the loop uses.

``drive-rl train --ray [ADDRESS]`` puts every env of the run in its own actor (one simulator per
actor process, so libsumo's one-simulation-per-process rule holds on every node) and every
schedule plays them as it plays local workers: the same groups, the same seeds, the same
operations in the same order, so a run gives the same metrics with and without ``--ray``
(tested). Only plain data travels: an actor gets the scenario's file path and its env index and
builds the env itself (no live object is pickled), then resets, steps and runs the pool's calls
by name (``WorkerEnv``: rollout chunks, replays, road geometry). :class:`RayPool` only sends
and collects; ``pool.BasePool`` does the rest.

Faults: actors are created with ``max_restarts`` (Ray starts a dead one again, on any node
that has room) and no task retries: the pool itself rebuilds a restarted actor's env by
replaying its episode's seed and actions, then sends the operation again (``recovery.Recovery``,
the same bookkeeping as the local pool), so nothing of a broken step reaches the learner.
Every wait is bounded (``WAIT_LIMIT_S``, or ``$DRIVE_RL_STEP_LIMIT_S``); an actor that does not
answer in time is killed and restarted. ``MAX_FAILURES`` in a row stop the run with one line.

Ray is an optional dependency (``pip install drive-rl[ray]``), imported only here and in
``ray_cluster.py``, when used.
"""

from __future__ import annotations

import os
import time
from typing import Any

import numpy as np

from drive_rl.agents.base import Action, plain_action
from drive_rl.config import Scenario
from drive_rl.errors import UserError
from drive_rl.training.plan import schedule_plan
from drive_rl.training.pool import BasePool, Op
from drive_rl.training.pool_interface import Pool
from drive_rl.training.ray_cluster import WaitEnded, connect, first_line, signals_end_the_wait
from drive_rl.training.recovery import MAX_FAILURES

START_LIMIT_S = 120.0
"""The longest the pool waits for its actors to be placed and their envs built [s]."""


class EnvActor:
    """One env of a pool, in a Ray actor process: built from the scenario's path and its index."""

    def __init__(self, scenario_path: str, index: int, ego_driver: str) -> None:
        from drive_rl.traffic.scenario import load_scenario
        from drive_rl.training.worker_env import make_env

        self.error: UserError | None = None
        try:
            self.env: Any = make_env(load_scenario(scenario_path), index, ego_driver)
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
        actor_cls = ray.remote(num_cpus=cpus_per_env, max_restarts=-1, max_task_retries=0)(EnvActor)
        self.actors: list[Any] = [
            actor_cls.remote(str(scenario.path), i, ego_driver)  # type: ignore[attr-defined]
            for i in range(n_envs)
        ]
        self._refs: dict[int, dict[int, Any]] = {}  # each group's answers in flight, by env
        refs = [actor.place.remote() for actor in self.actors]
        try:
            with signals_end_the_wait() as signals:  # seen within a second, not after 120 s
                deadline = time.monotonic() + START_LIMIT_S
                while True:
                    ready, _ = ray.wait(refs, num_returns=len(refs), timeout=1.0)
                    if signals:
                        raise WaitEnded
                    if len(ready) == len(refs) or time.monotonic() > deadline:
                        break
            places = ray.get(refs, timeout=max(0.1, deadline - time.monotonic()))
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
        import ray

        for actor in getattr(self, "actors", []):
            ray.kill(actor, no_restart=True)
        self._ops.clear()
        self._refs.clear()

    # --- sent, awaited (bounded), collected, recovered ----------------------------------------
    def _send(self, g: int, op: Op) -> None:
        self._ops[g] = op
        self._refs[g] = {i: self._submit(g, i, op) for i in self._addressed(g, op)}

    def _answer(self, g: int, op: Op) -> Any:
        """Each addressed env's answer; an actor lost meanwhile is restarted (by Ray), its
        episode replayed and the operation sent to it again."""
        refs = self._refs.pop(g)
        results: dict[int, Any] = {}
        while True:
            got, lost = self._gather({i: r for i, r in refs.items() if i not in results})
            results.update(got)
            if not lost:
                break
            self._recover(g, lost)
            refs = {i: self._submit(g, i, op) for i in lost}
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
        ready, late = ray.wait(list(by_ref), num_returns=len(by_ref), timeout=self.wait_limit_s)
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
            ray.kill(self.actors[i], no_restart=False)  # Ray starts it again
        return got, lost

    def _recover(self, g: int, lost: dict[int, str]) -> None:
        """Count the failure, wait for Ray to restart each lost actor, replay its episode."""
        while lost:
            envs = sorted(lost)
            self.recovery.failed(g, envs, lost[envs[0]])  # WorkerFailed at the limit
            again: dict[int, str] = {}
            for i in envs:
                reason = self._await_restart(i)
                if reason is not None:
                    again[i] = reason
                    continue
                plans = self.recovery.plans([i])
                if plans:
                    snapshots = self.recovery.traces[i].snapshots
                    _, bad = self._gather({i: self.actors[i].rebuild.remote(plans, snapshots)})
                    again.update(bad)
            lost = again

    def _await_restart(self, i: int) -> str | None:
        """Wait (bounded) until Ray has actor i running again; why not, or None."""
        import ray

        deadline = time.monotonic() + START_LIMIT_S
        while True:
            left = deadline - time.monotonic()
            if left <= 0:
                return f"(actor {i}) not restarted within {START_LIMIT_S:.0f} s"
            try:
                self.nodes[i], self.pids[i] = ray.get(self.actors[i].place.remote(), timeout=left)
                return None
            except ray.exceptions.ActorUnavailableError:  # restarting: ask again shortly
                time.sleep(0.2)
            except ray.exceptions.GetTimeoutError:
                return f"(actor {i}) not restarted within {START_LIMIT_S:.0f} s"
            except ray.exceptions.RayActorError as error:
                return f"(actor {i}) died again: {first_line(error)}"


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
