"""Worker faults, shared by every pool (``pool.BasePool``: the local pool and the Ray pool).

Worker faults. An env worker that dies (a SUMO segfault, ``kill -9``, the OOM killer) or does not
answer within ``WAIT_LIMIT_S`` is replaced, and its env is brought back to where it stood
before the operation in flight by replaying its episode's reset seed and actions (both
simulators are deterministic for a seed: the same mechanism makes ``--resume`` exact); then the
operation is sent again. The episode in flight is thus rebuilt, not lost, and the learner sees
exactly the transitions an unbroken run gives: nothing of the broken step reaches it. Each
restart is counted (:meth:`Pool.take_restarts`, a ``worker_restart`` line in metrics.jsonl);
``MAX_FAILURES`` failures of a group's workers in a row stop the run with one line
(:class:`WorkerFailed`). Every wait on a worker is bounded.
"""

from __future__ import annotations

import contextlib
import math
import os
import signal
import sys
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

import numpy as np

from drive_rl.agents.base import Action, plain_action
from drive_rl.config import Scenario
from drive_rl.errors import UserError

if TYPE_CHECKING:
    from drive_rl.training.worker_env import Chunk

STEP_LIMIT_ENV = "DRIVE_RL_STEP_LIMIT_S"
"""The environment variable that sets the wait limit for one answer of a worker [s]: shorter
than the default 300 s, a stopped (SIGSTOP) or hung worker is replaced sooner; longer, for a
city network whose resets take minutes."""


def step_limit_s() -> float:
    """``$DRIVE_RL_STEP_LIMIT_S``, else ``WAIT_LIMIT_S``; a value that is not a positive number
    of seconds is a one-line UserError."""
    from drive_rl.training.pool_interface import WAIT_LIMIT_S

    text = os.environ.get(STEP_LIMIT_ENV)
    if text is None or not text.strip():
        return WAIT_LIMIT_S
    try:
        value = float(text)
    except ValueError:
        value = math.nan
    if not (math.isfinite(value) and value > 0):
        raise UserError(
            f"{STEP_LIMIT_ENV}={text!r}: give the seconds a worker may take for one answer "
            f"(a number above 0; default {WAIT_LIMIT_S:.0f})"
        )
    return value


MAX_FAILURES = 3
"""Failures of one group's workers in a row (died, hung, or lost again while being rebuilt)
after which the run stops with one line."""

FIRST_RETRY_DELAY_S = 1.0
"""How long a pool that backs off (``ray_pool.RayPool``: a node may be overloaded or going
away) waits before it replaces a worker after its first failure in a row; each further failure
in a row doubles it (1 s, 2 s, then ``MAX_FAILURES`` stops the run)."""


def retry_delay_s(failures_in_a_row: int) -> float:
    """The back-off before the replacement that follows ``failures_in_a_row`` failures [s]."""
    return FIRST_RETRY_DELAY_S * 2.0 ** (failures_in_a_row - 1)


class WorkerLost(Exception):
    """An env worker died or did not answer in time; the pool replaces it (never reaches the
    loop)."""


class WorkerFailed(UserError):
    """A scenario's env workers failed ``MAX_FAILURES`` times in a row: the run stops with this
    one line (the last periodic checkpoint stays resumable)."""


@dataclass
class EnvTrace:
    """What rebuilds one env in a new worker: its running episode's reset seed and the actions
    since. ``seed`` None: never reset, or the episode ended and the loop resets it next."""

    seed: int | None = None
    actions: list[Action] = field(default_factory=list)
    snapshots: bool = False
    """Whether the episode's step infos carry the snapshot (a recorder keeps it)."""

    def start(self, seed: int, snapshots: bool) -> None:
        self.seed, self.actions, self.snapshots = seed, [], snapshots

    def played(self, chunk: Chunk, snapshots: bool) -> None:
        """A rollout chunk played in the worker (``worker_env.play_chunk``): its actions, and the
        episodes it began in place (``chunk.resets``)."""
        for t, action in enumerate(chunk.actions):
            self.actions.append(int(action))
            if t in chunk.resets:
                self.start(int(chunk.resets[t][0]), snapshots)


class Recovery:
    """The fault bookkeeping of a pool: each env's trace, the failures in a row of each group,
    the restart records not yet taken."""

    def __init__(self, scenario: Scenario, n_envs: int, n_groups: int) -> None:
        self.scenario_name = scenario.name
        self.traces = [EnvTrace() for _ in range(n_envs)]
        self.failures = [0] * n_groups
        self.records: list[dict[str, Any]] = []

    def reset(self, seeds: dict[int, int], wanted: list[bool]) -> None:
        for i, seed in seeds.items():
            self.traces[i].start(int(seed), wanted[i])

    def stepped(self, envs: list[int], actions: np.ndarray, done: np.ndarray) -> None:
        for row, i in enumerate(envs):
            trace = self.traces[i]
            trace.actions.append(plain_action(actions[row]))
            if done[row]:
                trace.seed = None  # ended: the loop resets it before its next step

    def called(self, envs: list[int], name: str, args: tuple, results: list[Any]) -> None:
        """What a call by name did to the envs (only two calls play them)."""
        if name == "rollout_chunk":
            plans = args[2]
            for i, chunk in zip(envs, results, strict=True):
                if chunk is not None:
                    self.traces[i].played(chunk, bool(plans[i][2]))
        elif name == "replay_episode":
            for i in envs:
                if i in args[0]:
                    seed, actions = args[0][i]
                    self.traces[i].start(int(seed), False)
                    self.traces[i].actions = [plain_action(a) for a in actions]

    def plans(self, envs: list[int]) -> dict[int, tuple[int, list[Action]]]:
        """The replays that rebuild ``envs`` in fresh workers (those with an episode running)."""
        return {
            i: (self.traces[i].seed, list(self.traces[i].actions))  # type: ignore[misc]
            for i in envs
            if self.traces[i].seed is not None
        }

    def failed(self, group: int, envs: list[int], reason: str, backs_off: bool = False) -> float:
        """Count a failure of ``group``'s workers: a record and a line on stderr; the run stops
        (:class:`WorkerFailed`) at ``MAX_FAILURES`` in a row. ``backs_off``: the pool waits
        :func:`retry_delay_s` before the replacement; that delay [s] (else 0), in the record."""
        self.failures[group] += 1
        replayed = sum(len(self.traces[i].actions) for i in envs if self.traces[i].seed is not None)
        delay_s = retry_delay_s(self.failures[group]) if backs_off else 0.0
        record = {
            "envs": list(envs),
            "reason": reason,
            "failures_in_a_row": self.failures[group],
            "replayed_decisions": replayed,
        }
        self.records.append({**record, "retry_delay_s": delay_s} if backs_off else record)
        which = f"env{'s' if len(envs) > 1 else ''} {', '.join(map(str, envs))}"
        if self.failures[group] >= MAX_FAILURES:
            raise WorkerFailed(
                f"scenario {self.scenario_name}: the worker of {which} failed "
                f"{self.failures[group]} times in a row (last: {reason}); stopping (resume from "
                "the last checkpoint once the cause is fixed)"
            )
        when = f" in {delay_s:g} s" if delay_s else ""
        print(
            f"drive-rl: scenario {self.scenario_name}: the worker of {which} {reason}; "
            f"restarting it{when} and replaying its episode ({replayed} decisions)",
            file=sys.stderr,
        )
        return delay_s

    def succeeded(self, group: int) -> None:
        self.failures[group] = 0

    def take(self) -> list[dict[str, Any]]:
        records, self.records = self.records, []
        return records


def exit_reason(exitcode: int | None) -> str:
    """How a worker process ended, in words."""
    if exitcode is None:
        return "is running"
    if exitcode < 0:
        with contextlib.suppress(ValueError):
            return f"was killed by {signal.Signals(-exitcode).name}"
        return f"was killed by signal {-exitcode}"
    return f"exited with code {exitcode}"
