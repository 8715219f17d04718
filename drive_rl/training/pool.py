"""What every env pool does, whatever carries its envs: :class:`BasePool`.

A pool is N environments in groups of consecutive indices that step independently (the
``pool_interface.Pool`` the loop and its schedules use). This base class holds the groups, the
fault bookkeeping (``recovery.Recovery``: each env's trace, the failures in a row, the restart
records), resets, steps and calls by name, replays and roads. Its subclasses only send an
operation to a group's envs and collect the answers: ``local_pool.LocalPool`` to gymnasium
vector envs (worker processes on this machine, or in-process), ``ray_pool.RayPool`` to Ray
actors. A subclass's collect replaces a lost worker and replays its episode (``recovery.py``)
before it answers, so nothing of a broken step reaches the caller.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import gymnasium as gym
import numpy as np

from drive_rl.agents.base import Action, as_actions
from drive_rl.config import Scenario
from drive_rl.errors import quiet_user_errors
from drive_rl.training.pool_interface import StepData
from drive_rl.training.recovery import Recovery, step_limit_s
from drive_rl.types import RoadGeometry


@dataclass(frozen=True)
class Op:
    """An operation sent to the envs of one group, by ``kind``:

    - ``reset``: ``(seeds, wanted)``: the reset seed of each env of the group to reset
      ``{index: seed}``, and whether each env of the pool (by index) keeps snapshots;
    - ``step``: ``(actions,)``: the group's actions, in env order (``as_actions``); or
      ``(actions, resets, wishes)`` where the pool plans resets (:attr:`BasePool.plans_resets`):
      ``{index: seed}`` to reset an env with should the step end its episode, ``{index: True}``
      for an env reset so whose step infos carry their snapshot;
    - ``call``: ``(name, args)``: ``WorkerEnv.name(*args)`` on every env of the group.
    """

    kind: str
    args: tuple


class BasePool:
    """The groups, the bookkeeping and the calls of a pool; subclasses send and collect.

    A subclass sets ``workers``, ``observation_space`` and ``action_space`` and implements
    :meth:`_send` (start ``op`` on group g's envs), :meth:`_answer` (its answers, see there) and
    :meth:`close`."""

    workers: bool
    observation_space: gym.Space
    action_space: gym.Space
    plans_resets: bool = False
    """Whether a step may carry the seeds of the resets that follow it (``step_async``'s
    ``resets``): the envs reset at once where the step ends an episode, and the loop's
    :meth:`reset` with those seeds is then answered from what they sent with the step."""

    def __init__(
        self, scenario: Scenario, n_envs: int, groups: int, wait_limit_s: float | None
    ) -> None:
        bounds = np.linspace(0, n_envs, groups + 1).round().astype(int)
        self.group_envs: list[list[int]] = [
            list(range(bounds[g], bounds[g + 1])) for g in range(groups)
        ]
        self.scenario = scenario
        self.n_envs = n_envs
        self.wait_limit_s = step_limit_s() if wait_limit_s is None else wait_limit_s
        self.recovery = Recovery(scenario, n_envs, groups)
        self._ops: dict[int, Op] = {}  # groups with an operation sent and not yet collected
        self._roads: list[RoadGeometry] | None = None
        # resets the envs did after a step that ended their episode: index -> (seed, obs, info)
        self._prepared: dict[int, tuple[int, Any, dict[str, Any]]] = {}
        self._wishes: dict[int, bool] = {}  # sent with the next step (see ``Op``)

    # --- what a subclass does -----------------------------------------------------------------
    def _send(self, g: int, op: Op) -> None:
        """Start ``op`` on the envs of group g (its workers run while the caller goes on)."""
        raise NotImplementedError

    def _answer(self, g: int, op: Op) -> Any:
        """Group g's answers to ``op``, a lost worker replaced meanwhile: for a reset, one
        ``(obs, info)`` per env it names, in env order; for a step, the group's ``StepData``
        (infos one plain dict per env); for a call, one result per env, in env order."""
        raise NotImplementedError

    def close(self) -> None:
        raise NotImplementedError

    def _prepared_answer(
        self, g: int, envs: list[int], seeds: dict[int, int], wanted: list[bool]
    ) -> list[tuple[Any, dict[str, Any]]] | None:
        """The answer group g's reset of ``envs`` with ``seeds`` (snapshots ``wanted``, by env
        index) would give, from the resets those envs did after their last step
        (``_prepared``); None where not all of them did one with these seeds (or where it
        would not be the same answer). Only a pool that plans resets has any."""
        return None

    # --- the Pool interface -------------------------------------------------------------------
    @quiet_user_errors  # a worker's UserError: its one line, no traceback above
    def reset(
        self, seeds: dict[int, int], snapshots: dict[int, bool] | None = None
    ) -> tuple[np.ndarray, list[dict[str, Any] | None]]:
        """Reset the envs named in ``seeds``; their observations (others' rows are stale).
        ``snapshots[i]``: whether env i's step infos carry the full ``snapshot`` this episode
        (default yes); recorders need it, training and evaluation without them do not.
        Only groups without a step in flight may be named."""
        wanted = [True] * self.n_envs  # indexed by the global env index (``WorkerEnv.index``)
        for i in seeds:
            wanted[i] = True if snapshots is None else bool(snapshots.get(i, True))
        d = int(np.prod(self.observation_space.shape or (1,)))
        all_obs = np.zeros((self.n_envs, d), np.float32)
        all_infos: list[dict[str, Any] | None] = [None] * self.n_envs
        named: list[tuple[int, list[int]]] = []
        for g, members in enumerate(self.group_envs):
            envs = [i for i in members if i in seeds]
            if not envs:
                continue
            ready = self._prepared_answer(g, envs, seeds, wanted) if self._prepared else None
            for i in envs:
                self._prepared.pop(i, None)
                self._wishes.pop(i, None)
            if ready is None:
                self._send(g, Op("reset", ({i: seeds[i] for i in envs}, wanted)))
                named.append((g, envs))
                continue
            for i, (obs, info) in zip(envs, ready, strict=True):  # reset with the last step
                all_obs[i] = np.reshape(obs, -1)
                all_infos[i] = info
                if wanted[i]:  # it reset without the step infos' snapshots
                    self._wishes[i] = True
        for g, envs in named:
            for i, (obs, info) in zip(envs, self._collect(g), strict=True):
                all_obs[i] = np.reshape(obs, -1)
                all_infos[i] = info
        self.recovery.reset(seeds, wanted)
        return all_obs, all_infos

    def step(self, actions: np.ndarray) -> StepData:
        self.step_async(actions)
        return self.step_wait()

    def step_async(
        self, actions: np.ndarray, group: int | None = None, resets: dict[int, int] | None = None
    ) -> None:
        """Start a step of ``group`` (default all envs; ``actions`` for its envs, in order);
        with workers the simulators run while the caller does other work. ``resets``
        (``{index: seed}``, where :attr:`plans_resets`): the seed each env's next episode will
        be reset with should this step end the running one."""
        if resets and not self.plans_resets:
            raise ValueError("this pool does not plan resets")
        start = 0
        for g in self._groups(group):
            members = self.group_envs[g]
            size = len(members)
            group_actions = as_actions(actions[start : start + size])
            start += size
            for i in members:
                self._prepared.pop(i, None)  # a reset not used before the next step: stale
            plan = {i: resets[i] for i in members if i in resets} if resets else {}
            wishes = {i: self._wishes.pop(i) for i in members if i in self._wishes}
            if plan or wishes:
                self._send(g, Op("step", (group_actions, plan, wishes)))
            else:
                self._send(g, Op("step", (group_actions,)))

    @quiet_user_errors
    def step_wait(self, group: int | None = None) -> StepData:
        """The results of the step started by ``step_async`` with the same ``group``."""
        parts = []
        for g in self._groups(group):
            actions = self._ops[g].args[0]
            data = self._collect(g)
            done = np.asarray(data[2], bool) | np.asarray(data[3], bool)
            self.recovery.stepped(self.group_envs[g], actions, done)
            parts.append(data)
        obs = np.concatenate([np.asarray(p[0]) for p in parts])
        rewards = np.concatenate([np.asarray(p[1], np.float32) for p in parts])
        terminated = np.concatenate([np.asarray(p[2], bool) for p in parts])
        truncated = np.concatenate([np.asarray(p[3], bool) for p in parts])
        return obs, rewards, terminated, truncated, [info for p in parts for info in p[4]]

    def call_async(self, group: int, name: str, *args: Any) -> None:
        """Start ``name(*args)`` on every env of ``group``; with workers they run while the
        caller does other work. :meth:`call_wait` collects the results."""
        self._send(group, Op("call", (name, args)))

    @property
    def calling(self) -> bool:
        """Whether some group has a call started and not yet collected."""
        return any(op.kind == "call" for op in self._ops.values())

    @quiet_user_errors
    def call_wait(self, group: int) -> list[Any]:
        """The results of the call started by ``call_async`` on ``group``, in env order."""
        name, args = self._ops[group].args
        results = list(self._collect(group))
        self.recovery.called(self.group_envs[group], name, args, results)
        return results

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

    # --- shared plumbing ------------------------------------------------------------------------
    def _groups(self, group: int | None) -> list[int]:
        return list(range(len(self.group_envs))) if group is None else [group]

    def _call(self, name: str, *args: Any) -> list[Any]:
        """``name`` called on every env, results in env order."""
        out: list[Any] = []
        for g in range(len(self.group_envs)):
            self.call_async(g, name, *args)
            out.extend(self.call_wait(g))
        return out

    def _collect(self, g: int) -> Any:
        """Group g's answers to its operation (:meth:`_answer`); the operation is then done and
        the group's failures in a row start again from 0."""
        answer = self._answer(g, self._ops[g])
        del self._ops[g]
        self.recovery.succeeded(g)
        return answer
