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

Both sides live here: :func:`play_chunk` runs in the worker (no torch: workers import this
module), :class:`WorkerRollouts` in the parent.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any, ClassVar

import numpy as np

from drive_rl.agents.actor import NumpyActor, sample_inverse_cdf
from drive_rl.agents.base import ActOutput, Transition
from drive_rl.training.schedule import Finished, Schedule, StepResult

if TYPE_CHECKING:
    from drive_rl.agents.base import RolloutAgent
    from drive_rl.training.pool_env import PoolEnv
    from drive_rl.training.seeds import SeedPlan

CHUNK_STEPS = 128
"""Decisions per env in one chunk of a rollout played in the workers: a stop signal, the
progress bar and periodic checkpoints wait for at most this many (about a second on highway)."""

ChunkPlan = tuple[int, np.ndarray, bool]
"""One env's part of a chunk: (the running episode's number for that env (seed plan), the
chunk's uniforms (T,), whether step infos carry snapshots)."""


@dataclass
class Chunk:
    """One env's part of a rollout played in its worker (:func:`play_chunk`): per decision t
    the arrays of a ``Transition`` row, the acting probabilities and the step info;
    ``resets[t]``: (seed, counted, reset info) where the episode ended at t and the next began.
    ``episode_of_env``, ``end_obs``, ``end_mask``: the running episode and where it stands
    after the chunk."""

    obs: np.ndarray  # (T, D)
    mask: np.ndarray  # (T, A)
    unsafe: np.ndarray  # (T, A): what a shield judged unsafe at obs (none without one)
    actions: np.ndarray  # (T,)
    probs: np.ndarray  # (T, A)
    rewards: np.ndarray  # (T,)
    next_obs: np.ndarray  # (T, D)
    next_mask: np.ndarray  # (T, A)
    terminated: np.ndarray  # (T,)
    truncated: np.ndarray  # (T,)
    infos: list[dict[str, Any]] = field(default_factory=list)
    resets: dict[int, tuple[int, bool, dict[str, Any]]] = field(default_factory=dict)
    episode_of_env: int = 0
    end_obs: np.ndarray | None = None
    end_mask: np.ndarray | None = None


_ROW_ARRAYS: tuple[str, ...] = ("obs", "mask", "unsafe", "actions", "probs", "rewards")
_ROW_ARRAYS += ("next_obs", "next_mask", "terminated", "truncated")


def play_chunk(env: PoolEnv, actor: NumpyActor, seeds: SeedPlan, plan: ChunkPlan) -> Chunk:
    """Play ``len(uniforms)`` decisions of a rollout in ``env`` (the worker side), acting with
    ``actor``: step t samples with ``uniforms[t]``; an ended episode is reset at once with the
    seed plan's seed for this env's next episode."""
    episode_of_env, uniforms, snapshots = plan
    steps = len(uniforms)
    obs, mask, unsafe = env.last_obs, env.last_mask, env.last_unsafe
    obs_size, n_actions = int(np.size(obs)), len(mask)
    chunk = Chunk(
        obs=np.zeros((steps, obs_size), np.float32),
        mask=np.zeros((steps, n_actions), bool),
        unsafe=np.zeros((steps, n_actions), bool),
        actions=np.zeros(steps, np.int64),
        probs=np.zeros((steps, n_actions), np.float32),
        rewards=np.zeros(steps, np.float32),
        next_obs=np.zeros((steps, obs_size), np.float32),
        next_mask=np.zeros((steps, n_actions), bool),
        terminated=np.zeros(steps, bool),
        truncated=np.zeros(steps, bool),
    )
    for t in range(steps):
        chunk.obs[t], chunk.mask[t] = np.reshape(obs, -1), mask
        if unsafe is not None:
            chunk.unsafe[t] = unsafe
        chunk.probs[t] = actor.probs(chunk.obs[t], chunk.mask[t])
        chunk.actions[t] = sample_inverse_cdf(chunk.probs[t], float(uniforms[t]))
        obs, reward, terminated, truncated, info = env.step(int(chunk.actions[t]))
        chunk.rewards[t], chunk.terminated[t], chunk.truncated[t] = reward, terminated, truncated
        chunk.next_obs[t], chunk.next_mask[t] = np.reshape(obs, -1), info["action_mask"]
        chunk.infos.append(info)
        if terminated or truncated:
            episode_of_env += 1
            seed, counted = seeds(env.index, episode_of_env)
            _, reset_info = env.reset(seed=seed, options={"info_snapshot": snapshots})
            chunk.resets[t] = (seed, counted, reset_info)
        obs, mask, unsafe = env.last_obs, env.last_mask, env.last_unsafe
    chunk.episode_of_env = episode_of_env
    chunk.end_obs, chunk.end_mask = np.reshape(obs, -1), np.asarray(mask, bool)
    return chunk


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
        plans = {
            i: (self.chunk_episode_of_env[i], self.uniforms[first:end, i], snapshots)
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
            finished += loop.record_step(envs, played_in, out, transition, infos, started)
            stats = loop.agent.observe(transition) or stats
            self.steps_done += 1
        for i, chunk in enumerate(chunks):
            loop.obs[i], loop.mask[i] = chunk.end_obs, chunk.end_mask
        return StepResult(finished, stats, out)
