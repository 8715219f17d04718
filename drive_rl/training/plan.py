"""The schedule plan: which schedule an agent is trained with, and in how many groups its envs
step, from what the agent declares (``agents/base.py``) and the envs it gets.

The one home of that rule: the loop picks its schedule class by the plan's name
(``loop.choose_schedule``), the local and the Ray pool split their envs into its groups, a
checkpoint keeps the name and a resume under another plan is refused in one line
(``train.py``).
"""

from __future__ import annotations

from dataclasses import dataclass

from drive_rl.agents.base import OffPolicyAgent, RolloutAgent


@dataclass(frozen=True)
class SchedulePlan:
    name: str
    """A schedule class's ``name``: lockstep, overlapped (lockstep.py), staggered, rollouts."""
    groups: int
    """Groups of consecutive envs the pool steps independently."""


def plays_rollouts(agent: object) -> bool:
    """Whether training ``agent`` (an instance, or its class: the protocols' members are class
    attributes) plays its rollouts in the envs' workers (A2C, PPO)."""
    return isinstance(agent, RolloutAgent) and not isinstance(agent, OffPolicyAgent)


def schedule_plan(agent: object, n_envs: int, workers: bool, learn: bool = True) -> SchedulePlan:
    """The plan for ``agent`` (an instance or its class) on ``n_envs`` envs, in worker processes
    or Ray actors where ``workers``: an off-policy learner is staggered on two groups of several
    envs (one learns while the other simulates), overlapped on one worker env, else lockstep; a
    rollout agent plays its rollouts in the workers, a group per worker env so that none waits
    for another between chunks; everything else (REINFORCE, evaluation) goes in lockstep."""
    if learn and plays_rollouts(agent):
        return SchedulePlan("rollouts", n_envs if workers else 1)
    if learn and isinstance(agent, OffPolicyAgent):
        if n_envs > 1:
            return SchedulePlan("staggered", 2)
        return SchedulePlan("overlapped" if workers else "lockstep", 1)
    return SchedulePlan("lockstep", 1)


def schedules_of_checkpoint(state: dict[str, object]) -> tuple[str, ...]:
    """The schedules that may have written a checkpoint: its ``schedule`` entry, or, in one an
    earlier drive-rl wrote without it, those whose entries its loop state has."""
    name = state.get("schedule")
    if isinstance(name, str):
        return (name,)
    loop = state["loop"]
    assert isinstance(loop, dict)
    if "rollout" in loop:
        return ("rollouts",)
    if "in_flight" in loop:
        return ("staggered",)
    return ("lockstep", "overlapped")
