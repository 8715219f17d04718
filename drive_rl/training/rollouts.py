"""Rollouts played in the workers: training a rollout agent (A2C, PPO) that hands out its
policy as numpy (``agents.base.RolloutAgent``).

The policy does not change during a rollout, so every env plays its part of it where it lives,
acting with a numpy copy of the policy (``agents/actor.py``) and the rollout's uniforms, which
the agent drew from its generator up front. One ``step`` collects a chunk of up to
``CHUNK_STEPS`` decisions of every env, sends each group its next chunk of the same rollout at
once, then does the bookkeeping and hands the agent the full-width steps in order while the
workers play on; after the rollout's last chunk the agent updates, and the next rollout starts
with the new policy. No simulator waits for the parent's acting, and the chunking (or where the
envs live) changes nothing: in-process envs give the same run. A checkpoint keeps the rollout's
uniforms and the decisions of it done; a resume plays the chunks then in flight again.

The worker side, ``worker_env.play_chunk``, lives below this module (the workers import no
schedule); :class:`WorkerRollouts`, the parent side, here.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import TYPE_CHECKING, Any, ClassVar

import numpy as np

from drive_rl.agents.actor import NumpyActor
from drive_rl.agents.base import ActOutput, Transition
from drive_rl.training.hooks import any_keeps
from drive_rl.training.schedule import Finished, Schedule, StepResult
from drive_rl.training.worker_env import Chunk, PackedSnapshot

if TYPE_CHECKING:
    from drive_rl.agents.base import RolloutAgent

CHUNK_STEPS = 128
"""Decisions per env in one chunk of a rollout played in the workers: a stop signal, the
progress bar and periodic checkpoints wait for at most this many (about a second on highway)."""

_ROW_ARRAYS: tuple[str, ...] = ("obs", "mask", "unsafe", "actions", "probs", "rewards")
_ROW_ARRAYS += ("next_obs", "next_mask", "terminated", "truncated")


class WorkerRollouts(Schedule):
    """The parent side: chunks sent, collected and turned into the agent's full-width steps."""

    name: ClassVar[str] = "rollouts"
    state_keys: ClassVar[tuple[str, ...]] = ("rollout",)

    def __init__(self, loop: Any) -> None:
        super().__init__(loop)
        self.agent: RolloutAgent = loop.agent
        self.rollout_length = int(self.agent.rollout_length)
        self.uniforms: np.ndarray | None = None  # the rollout's sampling uniforms (n_steps, N)
        self.steps_done = 0  # the rollout's steps taken by the bookkeeping
        self.steps_sent = 0  # and sent to the workers (the chunks in flight end there)
        self.chunk_episode_of_env: list[int] = []  # where each env's next chunk starts
        self.actor: NumpyActor | None = None  # the policy the workers act with
        self.decisions_sent = 0  # the loop's decisions once the chunks sent are played
        self.rollout_decisions = 0  # the loop's decisions when the rollout began

    def start(self) -> None:
        self.chunk_episode_of_env = [0] * self.loop.pool.n_envs
        self._new_rollout()

    def resume(self, state: dict[str, Any]) -> None:
        """The rollout goes on where the checkpoint's bookkeeping ended: its chunks then in
        flight are played again (the simulators are deterministic)."""
        rollout = state["rollout"]
        self.uniforms = np.asarray(rollout["noise"], np.float64)
        self.steps_done = self.steps_sent = int(rollout["t"])
        self.chunk_episode_of_env = [slot.episode_of_env for slot in self.loop.slots]
        self.actor = self.agent.actor()
        self.decisions_sent = self.loop.decisions
        self.rollout_decisions = self.loop.decisions - self.steps_done * self.loop.pool.n_envs
        self._send_chunks()

    def state_dict(self) -> dict[str, Any]:
        assert self.uniforms is not None
        return {"rollout": {"t": self.steps_done, "noise": self.uniforms.tolist()}}

    def _new_rollout(self) -> None:
        """The policy is new (or the run is): draw the rollout's uniforms, send its first chunks."""
        self.uniforms = self.agent.rollout_noise(self.loop.pool.n_envs)
        self.steps_done = self.steps_sent = 0
        self.actor = self.agent.actor()
        self.decisions_sent = self.rollout_decisions = self.loop.decisions
        self._send_chunks()

    def _next_span(self) -> tuple[int, int] | None:
        """The rollout's steps [a, b) that the next chunk plays: after those sent, up to
        ``CHUNK_STEPS``, within the rollout and the decision budget (whole steps of every env:
        a budget that is no multiple of the envs ends up to N - 1 decisions beyond it)."""
        first = self.steps_sent
        steps = min(CHUNK_STEPS, self.rollout_length - first)
        if self.loop.max_decisions is not None:
            left = self.loop.max_decisions - self.decisions_sent
            steps = min(steps, -(-left // self.loop.pool.n_envs))
        return (first, first + steps) if steps > 0 else None

    def _send_chunks(self, groups: Sequence[int] | None = None) -> tuple[int, int] | None:
        span = self._next_span()
        if span is not None:
            for group in range(len(self.loop.pool.group_envs)) if groups is None else groups:
                self._send_chunk(group, span)
            self._mark_sent(span)
        return span

    def _send_chunk(self, group: int, span: tuple[int, int]) -> None:
        assert self.uniforms is not None
        first, end = span
        snapshots = bool(self.loop.hooks)  # which episodes a hook keeps is known only here
        packed = self.loop.pool.workers  # a chunk in a pipe: its snapshots go as bytes
        plans = {
            i: (self.chunk_episode_of_env[i], self.uniforms[first:end, i], snapshots, packed)
            for i in self.loop.pool.group_envs[group]
        }
        # (episodes reset in a rollout carry the fade's stage at its start: env/teacher.py)
        seeds = self.loop.seed_plan(self.rollout_decisions)
        self.loop.pool.call_async(group, "rollout_chunk", self.actor, seeds, plans)

    def _mark_sent(self, span: tuple[int, int]) -> None:
        self.steps_sent = span[1]
        self.decisions_sent += (span[1] - span[0]) * self.loop.pool.n_envs

    def step(self) -> StepResult:
        """Collect every env's chunk; each group gets its next chunk of the rollout as soon as
        its own is in; then the bookkeeping and ``observe``, in the order lockstep would have
        them. After the rollout's last chunk (the agent has updated) the next rollout starts."""
        pool = self.loop.pool
        if not pool.calling:
            raise RuntimeError("no chunk in flight: the decision budget is spent")
        span = self._next_span()
        chunks: list[Chunk] = []
        for group, members in enumerate(pool.group_envs):
            got = pool.call_wait(group)
            for i, chunk in zip(members, got, strict=True):
                self.chunk_episode_of_env[i] = chunk.episode_of_env
            chunks.extend(got)
            if span is not None:
                self._send_chunk(group, span)
        if span is not None:
            self._mark_sent(span)
        result = self._take_chunks(chunks)
        if self.steps_done == self.rollout_length:
            self._new_rollout()
        return result

    def _take_chunks(self, chunks: list[Chunk]) -> StepResult:
        """The chunks of every env (env order) as the full-width steps they are: hooks,
        metrics, new episodes and the agent's ``observe``, step by step."""
        loop = self.loop
        n_envs = len(chunks)
        envs = list(range(n_envs))
        rows = {name: np.stack([getattr(c, name) for c in chunks], axis=1) for name in _ROW_ARRAYS}
        finished: list[Finished] = []
        stats: dict[str, float] = {}
        out = ActOutput(actions=np.zeros(n_envs, np.int64))
        for t in range(len(chunks[0].actions)):
            transition = Transition(
                obs=rows["obs"][t],
                mask=rows["mask"][t],
                actions=rows["actions"][t],
                rewards=rows["rewards"][t],
                next_obs=rows["next_obs"][t],
                next_mask=rows["next_mask"][t],
                terminated=rows["terminated"][t],
                truncated=rows["truncated"][t],
                unsafe=rows["unsafe"][t],
            )
            out = ActOutput(actions=rows["actions"][t], extras={"probs": rows["probs"][t]})
            played_in = list(loop.slots)
            loop.decisions += n_envs
            started = []
            for i, chunk in enumerate(chunks):
                if t in chunk.resets:
                    seed, counted, info = chunk.resets[t]
                    loop.open_slot(i, loop.slots[i].episode_of_env + 1, seed, counted)
                    started.append((i, info))
            infos = [chunk.infos[t] for chunk in chunks]
            for slot, info in zip(played_in, infos, strict=True):
                packed = info.get("snapshot")
                if isinstance(packed, PackedSnapshot):
                    if slot.counted and slot.hooked and any_keeps(self.loop.hooks, slot.episode):
                        info["snapshot"] = packed.unpack()
                    else:
                        del info["snapshot"]  # no hook reads it (``EpisodeHook.keeps``)
            finished += loop.record_step(envs, played_in, out, transition, infos, started)
            stats = loop.agent.observe(transition) or stats
            self.steps_done += 1
        for i, chunk in enumerate(chunks):
            loop.obs[i], loop.mask[i] = chunk.end_obs, chunk.end_mask
        return StepResult(finished, stats, out)
