"""Staggered: an off-policy learner on a pool of two or more groups of worker envs.

One ``step`` serves one group, in turn: collect its results, act for it and send it off, so that
no simulator waits for another env, and the parent's own work (acting, bookkeeping, resets,
learning) hides behind the simulation; the learner learns from the group's step while every
group simulates. Off-policy learning does not mind acting with a network one or two updates
behind. A checkpoint keeps the actions in flight and the group whose results come next; a
resume sends those actions again (the simulators are deterministic).
"""

from __future__ import annotations

from typing import Any, ClassVar

from drive_rl.agents.base import Action, ActOutput, as_actions, plain_action
from drive_rl.training.schedule import Schedule, StepResult, step_transition


class Staggered(Schedule):
    name: ClassVar[str] = "staggered"
    state_keys: ClassVar[tuple[str, ...]] = ("in_flight", "next_group")

    def __init__(self, loop: Any) -> None:
        super().__init__(loop)
        self.next_group = 0  # the group whose results come next
        self.in_flight: list[ActOutput | None] = [None] * len(loop.pool.group_envs)

    def start(self) -> None:
        for group in range(len(self.loop.pool.group_envs)):
            self._send(group, self._act(group))

    def resume(self, state: dict[str, Any]) -> None:
        in_flight = state["in_flight"]
        self.next_group = int(state["next_group"])
        for group, members in enumerate(self.loop.pool.group_envs):
            actions = as_actions([in_flight[i] for i in members])
            self._send(group, ActOutput(actions=actions))

    def step(self) -> StepResult:
        """Collect one group's step, act for it and send it, then learn from it.

        Only what the group's simulators wait for comes before the send: the next observations,
        resets of ended episodes and acting. The step's bookkeeping (metrics, hooks) and
        learning follow while they simulate. Nothing here draws on the agent's random numbers
        but ``act`` and ``observe``, whose order is unchanged, so results are the same."""
        loop = self.loop
        group = self.next_group
        self.next_group = (group + 1) % len(loop.pool.group_envs)
        envs = loop.pool.group_envs[group]
        out = self.in_flight[group]
        assert out is not None
        data = loop.pool.step_wait(group)
        transition = step_transition(loop.obs[envs], loop.mask[envs], out.actions, data, envs)
        played_in = [loop.slots[i] for i in envs]
        started = loop.take_step(envs, transition)
        self._send(group, self._act(group))
        finished = loop.record_step(envs, played_in, out, transition, data[4], started)
        stats = loop.agent.observe(transition)  # while every group simulates
        return StepResult(finished, stats, out)

    def state_dict(self) -> dict[str, Any]:
        in_flight: list[Action | None] = [None] * self.loop.pool.n_envs
        for members, out in zip(self.loop.pool.group_envs, self.in_flight, strict=True):
            for row, i in enumerate(members):
                in_flight[i] = None if out is None else plain_action(out.actions[row])
        return {"in_flight": in_flight, "next_group": self.next_group}

    def _act(self, group: int) -> ActOutput:
        loop = self.loop
        envs = loop.pool.group_envs[group]
        return loop.agent.act(loop.obs[envs], loop.mask[envs], explore=loop.explore)

    def _send(self, group: int, out: ActOutput) -> None:
        self.in_flight[group] = out
        pool = self.loop.pool
        resets = self._next_seeds(group) if pool.plans_resets else None
        pool.step_async(as_actions(out.actions), group, resets=resets)

    def _next_seeds(self, group: int) -> dict[int, int]:
        """The seed each env of ``group`` is reset with should this step end its episode: the
        seed plan's for its next episode once the loop has taken the decisions it will have
        when it next collects ``group`` (every group before it in turn, then ``group``, adds
        its envs' decisions first). The worker resets at once with it, while the loop serves
        the other groups; the loop's reset (``take_step``) is then answered from it. Where the
        loop's seed differs after all, the pool resets the env again (the seed decides)."""
        loop = self.loop
        groups = loop.pool.group_envs
        decisions, g = loop.decisions, self.next_group
        while True:
            decisions += len(groups[g])
            if g == group:
                break
            g = (g + 1) % len(groups)
        seeds = loop.seed_plan(decisions)
        return {i: seeds(i, loop.slots[i].episode_of_env + 1)[0] for i in groups[group]}
