"""Lockstep: act for every env, step them all, learn from the step; and Overlapped, the same
with learning from step t while the workers simulate step t+1.

Lockstep is the default, and what REINFORCE and evaluation use. Overlapped is for an off-policy
learner on envs in worker processes in one group, so gradient steps do not idle the simulators
(off-policy learning does not mind acting with a network one update behind).
"""

from __future__ import annotations

from typing import Any, ClassVar

import numpy as np

from drive_rl.agents.base import Transition, as_actions
from drive_rl.training.schedule import Schedule, StepResult, step_transition


class Lockstep(Schedule):
    name: ClassVar[str] = "lockstep"

    def step(self) -> StepResult:
        loop = self.loop
        out = loop.agent.act(loop.obs, loop.mask, explore=loop.explore)
        actions = as_actions(out.actions)
        loop.pool.step_async(actions)
        stats = self.while_the_envs_step()
        data = loop.pool.step_wait()
        transition = step_transition(loop.obs, loop.mask, actions, data)
        finished = loop.after_step(list(range(loop.pool.n_envs)), out, transition, data[4])
        if loop.learn:
            stats = self.learn_from(transition, stats)
        return StepResult(finished, stats, out)

    def while_the_envs_step(self) -> dict[str, float]:
        """The parent's work while the envs step (its learning stats): none here."""
        return {}

    def learn_from(self, transition: Transition, stats: dict[str, float]) -> dict[str, float]:
        """Learn from the step just taken; the stats of the step."""
        return self.loop.agent.observe(transition)


class Overlapped(Lockstep):
    """Lockstep whose learner sees step t while the envs simulate step t+1; a checkpoint keeps
    the step not yet learned from (``pending``)."""

    name: ClassVar[str] = "overlapped"
    state_keys: ClassVar[tuple[str, ...]] = ("pending",)

    def __init__(self, loop: Any) -> None:
        super().__init__(loop)
        self.pending: Transition | None = None

    def while_the_envs_step(self) -> dict[str, float]:
        if self.pending is None:
            return {}
        stats = self.loop.agent.observe(self.pending)
        self.pending = None
        return stats

    def learn_from(self, transition: Transition, stats: dict[str, float]) -> dict[str, float]:
        self.pending = transition  # learned from while the next step simulates
        return stats

    def resume(self, state: dict[str, Any]) -> None:
        pending = state.get("pending")
        self.pending = None if pending is None else transition_from_lists(pending)

    def state_dict(self) -> dict[str, Any]:
        return {"pending": None if self.pending is None else transition_lists(self.pending)}


def transition_lists(t: Transition) -> dict[str, Any]:
    return {name: rows.tolist() for name, rows in t._asdict().items() if rows is not None}


def transition_from_lists(data: dict[str, Any]) -> Transition:
    dtypes = {
        "obs": np.float32,
        "next_obs": np.float32,
        "rewards": np.float32,
        "mask": bool,
        "next_mask": bool,
        "terminated": bool,
        "truncated": bool,
        "envs": np.int64,
        "next_unsafe": bool,
        "unsafe": bool,
    }
    return Transition(
        **{
            name: as_actions(rows) if name == "actions" else np.asarray(rows, dtypes[name])
            for name, rows in data.items()
        }
    )
