"""Env workers on Ray: each env in a Ray actor, behind the same ``Pool`` the loop uses.

``drive-rl train --ray [ADDRESS]`` puts every env of the run in its own actor (one simulator per
actor process, so libsumo's one-simulation-per-process rule holds on every node) and every
schedule plays them as it plays local workers: the same groups, the same seeds, the same
operations in the same order, so a run gives the same metrics with and without ``--ray``
(tested). Only plain data travels: an actor gets the scenario's file path and its env index and
builds the env itself (no live object is pickled), then resets, steps and runs the pool's calls
by name (``PoolEnv``: rollout chunks, replays, road geometry).

Faults: actors are created with ``max_restarts`` (Ray starts a dead one again, on any node
that has room) and no task retries: the pool itself rebuilds a restarted actor's env by
replaying its episode's seed and actions, then sends the operation again (``recovery.Recovery``,
the same bookkeeping as the local pool), so nothing of a broken step reaches the learner.
Every wait is bounded (``WAIT_LIMIT_S``, or ``$DRIVE_RL_STEP_LIMIT_S``); an actor that does not
answer in time is killed and restarted. ``MAX_FAILURES`` in a row stop the run with one line.

Ray is an optional dependency (``pip install drive-rl[ray]``), imported only here, when used.
"""

from __future__ import annotations

import contextlib
import logging
import os
import signal
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np

from drive_rl.agents.base import Action, as_actions, plain_action
from drive_rl.config import Scenario
from drive_rl.errors import UserError
from drive_rl.training.plan import schedule_plan
from drive_rl.training.pool_interface import Pool, StepData
from drive_rl.training.recovery import MAX_FAILURES, Recovery, step_limit_s
from drive_rl.types import RoadGeometry

START_LIMIT_S = 120.0
"""The longest the pool waits for its actors to be placed and their envs built [s]."""


def connect(address: str | None) -> None:
    """Join a Ray cluster (``auto``, ``HOST:PORT`` or ``ray://HOST:PORT``), or, with no address
    (``local``), start one on this machine bound to 127.0.0.1. Once per process."""
    try:
        import ray
    except ImportError:
        raise UserError("--ray: Ray is not installed; pip install 'drive-rl[ray]'") from None
    if ray.is_initialized():
        return
    quiet = {"log_to_driver": False, "logging_level": logging.WARNING}
    try:
        if address in (None, "", "local"):
            # its "token authentication is enabled" warning: the private cluster's own business
            logging.getLogger("ray._private.authentication").setLevel(logging.ERROR)
            ray.init(
                address="local",
                include_dashboard=False,
                _node_ip_address="127.0.0.1",
                _temp_dir=_private_ray_folder(),
                **quiet,  # type: ignore[arg-type]
            )
        else:
            ray.init(address=address, **quiet)  # type: ignore[arg-type]
    except (ConnectionError, RuntimeError, ValueError) as error:
        first = str(error).strip().splitlines()[0] if str(error).strip() else type(error).__name__
        hint = ""
        if "token" in str(error).lower():
            hint = " (copy the head's token file, see docs/cluster.md, and set RAY_AUTH_MODE=token)"
        raise UserError(f"--ray {address}: cannot join the Ray cluster: {first}{hint}") from None


def _private_ray_folder() -> str:
    """A private Ray's own temporary folder, with the token of its token authentication in it,
    removed when this process exits.

    Ray 2.60 starts a local cluster with token authentication and, when no token exists, writes
    one into ``~/.ray/auth_token`` without saying so; a private cluster needs no token that
    outlives it, and a user's home is not ours to write. Its sessions and logs go here too,
    not under the machine's shared ``/tmp/ray``. (A short path: Ray's sockets live under it.)
    """
    import atexit
    import secrets
    import tempfile

    folder = Path(tempfile.mkdtemp(prefix="drive-rl-ray-"))
    token = folder / "auth_token"
    token.touch(mode=0o600)
    token.write_text(secrets.token_hex(32), encoding="ascii")
    # (RAY_AUTH_MODE stays as it is: unset, ray.init turns token mode on itself, in this
    # process's cached config too, which an environment variable set now would not reach)
    os.environ["RAY_AUTH_TOKEN_PATH"] = str(token)
    os.environ.pop("RAY_AUTH_TOKEN", None)  # (it would win over the file)
    atexit.register(_remove_private_ray, folder)
    return str(folder)


def _remove_private_ray(folder: Path) -> None:
    """At exit: stop the private Ray, then remove its folder (its last processes may still
    write a moment after ``shutdown``: removed again until it stays gone, at most 5 s)."""
    import shutil

    import ray

    ray.shutdown()
    deadline = time.monotonic() + 5.0
    while folder.exists() and time.monotonic() < deadline:
        shutil.rmtree(folder, ignore_errors=True)
        time.sleep(0.2)


class EnvActor:
    """One env of a pool, in a Ray actor process: built from the scenario's path and its index."""

    def __init__(self, scenario_path: str, index: int, ego_driver: str) -> None:
        from drive_rl.traffic.scenario import load_scenario
        from drive_rl.training.pool_env import make_env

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


class RayPool:
    """``n_envs`` env actors in ``groups`` of consecutive indices (see ``pool.Pool``)."""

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
        self.scenario = scenario
        self.n_envs = n_envs
        self.wait_limit_s = step_limit_s() if wait_limit_s is None else wait_limit_s
        bounds = np.linspace(0, n_envs, groups + 1).round().astype(int)
        self.group_envs = [list(range(bounds[g], bounds[g + 1])) for g in range(groups)]
        self.group_of = {i: g for g, members in enumerate(self.group_envs) for i in members}
        spaces: tuple[gym.Space, gym.Space] = env_spaces(scenario)
        self.observation_space, self.action_space = spaces
        self.recovery = Recovery(scenario, n_envs, groups)
        actor_cls = ray.remote(num_cpus=cpus_per_env, max_restarts=-1, max_task_retries=0)(EnvActor)
        self.actors: list[Any] = [
            actor_cls.remote(str(scenario.path), i, ego_driver)  # type: ignore[attr-defined]
            for i in range(n_envs)
        ]
        refs = [actor.place.remote() for actor in self.actors]
        try:
            with _signals_end_the_wait() as signals:  # seen within a second, not after 120 s
                deadline = time.monotonic() + START_LIMIT_S
                while True:
                    ready, _ = ray.wait(refs, num_returns=len(refs), timeout=1.0)
                    if signals:
                        raise _WaitEnded
                    if len(ready) == len(refs) or time.monotonic() > deadline:
                        break
            places = ray.get(refs, timeout=max(0.1, deadline - time.monotonic()))
        except _WaitEnded:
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
        self._pending: dict[int, tuple[str, dict[int, tuple], dict[int, Any]]] = {}
        self._roads: list[RoadGeometry] | None = None

    # --- the Pool interface -----------------------------------------------------------------
    def reset(
        self, seeds: dict[int, int], snapshots: dict[int, bool] | None = None
    ) -> tuple[np.ndarray, list[dict[str, Any] | None]]:
        wanted = [True] * self.n_envs
        for i in seeds:
            wanted[i] = True if snapshots is None else bool(snapshots.get(i, True))
        d = int(np.prod(self.observation_space.shape or (1,)))
        all_obs = np.zeros((self.n_envs, d), np.float32)
        all_infos: list[dict[str, Any] | None] = [None] * self.n_envs
        groups = sorted({self.group_of[i] for i in seeds})
        for g in groups:
            envs = [i for i in self.group_envs[g] if i in seeds]
            self._send(g, "reset", {i: (int(seeds[i]), wanted[i]) for i in envs})
        for g in groups:
            for i, (obs, info) in self._collect(g).items():
                all_obs[i] = np.reshape(obs, -1)
                all_infos[i] = _plain(info)
        self.recovery.reset(seeds, wanted)
        return all_obs, all_infos

    def step(self, actions: np.ndarray) -> StepData:
        self.step_async(actions)
        return self.step_wait()

    def step_async(self, actions: np.ndarray, group: int | None = None) -> None:
        start = 0
        for g in self._groups(group):
            envs = self.group_envs[g]
            part = as_actions(actions[start : start + len(envs)])
            start += len(envs)
            self._send(g, "step", {i: (plain_action(a),) for i, a in zip(envs, part, strict=True)})

    def step_wait(self, group: int | None = None) -> StepData:
        rows: list[Any] = []
        for g in self._groups(group):
            envs = self.group_envs[g]
            actions = as_actions([self._pending[g][1][i][0] for i in envs])
            got = self._collect(g)
            results = [got[i] for i in envs]
            done = np.array([r[2] or r[3] for r in results], bool)
            self.recovery.stepped(envs, actions, done)
            rows.extend(results)
        dtype = self.observation_space.dtype
        obs = np.stack([np.asarray(r[0], dtype) for r in rows])
        rewards = np.array([r[1] for r in rows], np.float32)
        terminated = np.array([r[2] for r in rows], bool)
        truncated = np.array([r[3] for r in rows], bool)
        return obs, rewards, terminated, truncated, [_plain(r[4]) for r in rows]

    def call_async(self, group: int, name: str, *args: Any) -> None:
        self._send(group, "call", {i: (name, *args) for i in self.group_envs[group]})

    @property
    def calling(self) -> bool:
        return any(kind == "call" for kind, _, _ in self._pending.values())

    def call_wait(self, group: int) -> list[Any]:
        envs = self.group_envs[group]
        name, *args = self._pending[group][1][envs[0]]
        got = self._collect(group)
        results = [got[i] for i in envs]
        self.recovery.called(envs, name, tuple(args), results)
        return results

    def _call(self, name: str, *args: Any) -> list[Any]:
        out: list[Any] = []
        for g in range(len(self.group_envs)):
            self.call_async(g, name, *args)
            out.extend(self.call_wait(g))
        return out

    def replay(self, plans: dict[int, tuple[int, list[Action]]]) -> list[tuple[Any, dict] | None]:
        results = self._call("replay_episode", plans)
        if self._roads is None:
            self._roads = self._call("road_geometry")
        return results

    def roads(self) -> list[RoadGeometry]:
        if self._roads is None:
            if self._pending:
                raise RuntimeError("roads() first called with a step in flight: call it earlier")
            self._roads = self._call("road_geometry")
        return self._roads

    def take_restarts(self) -> list[dict[str, Any]]:
        return self.recovery.take()

    def close(self) -> None:
        import ray

        for actor in getattr(self, "actors", []):
            ray.kill(actor, no_restart=True)
        self._pending = {}

    # --- sending, bounded waits, recovery -----------------------------------------------------
    def _groups(self, group: int | None) -> list[int]:
        return list(range(len(self.group_envs))) if group is None else [group]

    def _submit(self, i: int, kind: str, args: tuple) -> Any:
        actor = self.actors[i]
        if kind == "reset":
            return actor.reset.remote(*args)
        if kind == "step":
            return actor.step.remote(*args)
        return actor.call.remote(*args)

    def _send(self, g: int, kind: str, args: dict[int, tuple]) -> None:
        refs = {i: self._submit(i, kind, a) for i, a in args.items()}
        self._pending[g] = (kind, args, refs)

    def _collect(self, g: int) -> dict[int, Any]:
        """Each env's answer to group g's operation; an actor lost meanwhile is restarted (by
        Ray), its episode replayed and the operation sent to it again."""
        kind, args, refs = self._pending[g]
        results: dict[int, Any] = {}
        while True:
            got, lost = self._gather({i: r for i, r in refs.items() if i not in results})
            results.update(got)
            if not lost:
                break
            self._recover(g, lost)
            refs = {i: self._submit(i, kind, args[i]) for i in lost}
        del self._pending[g]
        self.recovery.succeeded(g)
        return results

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
                lost[i] = f"(actor {i}) died: {_first_line(error)}"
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
                return f"(actor {i}) died again: {_first_line(error)}"


class _WaitEnded(Exception):
    """SIGTERM or Ctrl-C while the pool waits for its actors to be placed."""


@contextlib.contextmanager
def _signals_end_the_wait() -> Iterator[list[int]]:
    """For a wait of minutes (actors not placed yet): SIGTERM and SIGINT first run the handler
    that was there (train's, which marks the run as stopping), then are noted in the list this
    yields, for the waiting loop to end within its next second. (Raising in the handler would
    land inside Ray's wait, which turns it into a SystemError.) Outside the main thread there
    are no handlers: nothing is noted."""
    previous: dict[int, Any] = {}
    noted: list[int] = []

    def handler(signum: int, frame: Any) -> None:
        before = previous.get(signum)
        if callable(before):
            before(signum, frame)
        noted.append(signum)

    try:
        for sig in (signal.SIGTERM, signal.SIGINT):
            previous[sig] = signal.signal(sig, handler)
    except ValueError:
        pass
    try:
        yield noted
    finally:
        for number, old in previous.items():
            signal.signal(number, old)


class RayEnvs:
    """A run's envs on Ray (``pool.PoolMaker``): joins or starts the cluster when made."""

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


def _first_line(error: BaseException) -> str:
    text = str(error).strip()
    return text.splitlines()[0][:120] if text else type(error).__name__


__all__ = ["MAX_FAILURES", "EnvActor", "RayEnvs", "RayPool", "connect"]
