"""What a schedule is to the loop: one class per way of playing the envs in one loop step.

A schedule owns its ``step`` and what a checkpoint keeps of it (``state_dict``, ``resume``);
the loop (``loop.EpisodeLoop``) keeps the per-episode bookkeeping the schedules call into.
The schedules: ``lockstep.Lockstep`` and ``lockstep.Overlapped``, ``staggered.Staggered``,
``rollouts.WorkerRollouts``; ``loop.choose_schedule`` picks one for an agent and a pool.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, ClassVar

import numpy as np

from drive_rl.agents.base import ActOutput, Transition, as_actions

if TYPE_CHECKING:
    from drive_rl.training.pool_interface import StepData


@dataclass
class Finished:
    env_index: int
    episode: int
    seed: int
    counted: bool
    summary: dict[str, float]
    decisions: int = 0
    """The loop's decisions (summed over envs) once the episode's last step was taken."""


@dataclass
class StepResult:
    finished: list[Finished]
    stats: dict[str, float]
    act: ActOutput


class Schedule:
    """How one ``EpisodeLoop.step`` plays the envs. Every schedule is deterministic for a seed.

    ``start`` runs once the loop began every env's first episode; ``resume(state)`` once it
    rebuilt every env from a checkpoint's loop state, whose ``state_keys`` entries this schedule
    wrote (``state_dict``)."""

    name: ClassVar[str] = ""
    """The schedule plan's name for it (``plan.schedule_plan``), kept in checkpoints."""
    state_keys: ClassVar[tuple[str, ...]] = ()
    """The checkpoint entries this schedule writes beside the loop's own."""
    other_keys: ClassVar[tuple[str, ...]] = ("in_flight", "rollout")
    """Entries only some schedule writes: a checkpoint with another schedule's is refused."""

    def __init__(self, loop: Any) -> None:
        # loop: the ``loop.EpisodeLoop`` (which imports the schedules: naming its type here
        # would make the two modules import each other)
        self.loop = loop

    def start(self) -> None:
        pass

    def check(self, state: dict[str, Any]) -> None:
        """Refuse a checkpoint that another schedule wrote (``train`` says so in one line
        before anything is written; this is the net under it)."""
        for key in self.other_keys:
            if (state.get(key) is not None) != (key in self.state_keys):
                raise ValueError(f"checkpoint and loop disagree on the schedule ({key!r})")

    def resume(self, state: dict[str, Any]) -> None:
        pass

    def step(self) -> StepResult:
        raise NotImplementedError

    def state_dict(self) -> dict[str, Any]:
        return {}


def step_transition(
    obs: np.ndarray,
    mask: np.ndarray,
    actions: np.ndarray,
    data: StepData,
    envs: list[int] | None = None,
) -> Transition:
    """The transition of a pool step (``data``) taken from ``obs`` and ``mask`` with ``actions``:
    ``envs`` the pool indices of its rows where it holds only some envs."""
    next_obs, rewards, terminated, truncated, infos = data
    return Transition(
        obs=obs,
        mask=mask,
        actions=as_actions(actions),
        rewards=rewards,
        next_obs=next_obs,
        next_mask=np.stack([np.asarray(info["action_mask"], bool) for info in infos]),
        terminated=terminated,
        truncated=truncated,
        envs=None if envs is None else np.asarray(envs, np.int64),
        next_unsafe=_unsafe_rows(infos),
    )


def _unsafe_rows(infos: list[dict[str, Any]]) -> np.ndarray | None:
    """The shield's ``unsafe_mask`` of each env's step info as (B, A); None without a shield."""
    if "unsafe_mask" not in infos[0]:
        return None
    return np.stack([np.asarray(info["unsafe_mask"], bool) for info in infos])
