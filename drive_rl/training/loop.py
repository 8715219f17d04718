"""The ONE episode loop: training, evaluation and replay all step environments through it.

``EpisodeLoop.step`` is one step of a schedule (``schedule.Schedule``): act, step the envs,
hand the agent the transition with the TRUE next observation (the final one at an episode's
end), feed the hooks, reset ended envs. Truncation (time limit) and termination (crash,
off-road, route end) are kept apart for the agent. The loop keeps the per-episode bookkeeping
(slots, seeds, metrics, hooks); the schedule decides how the envs are played (lockstep,
overlapped, staggered, rollouts played in the workers; which one: ``plan.schedule_plan``).

The pool (``pool_interface.Pool``) is reset only by the loop, with seeds a seed plan chooses
(``seeds.py``), so every episode is reproducible from ``(seed, actions)`` alone. That is what
makes ``--resume`` exact even mid-episode: the checkpoint keeps each env's reset seed and the
actions since, and ``Pool.replay`` rebuilds the state by stepping them again (both simulators
are deterministic for a seed).

No torch here: the workers import the modules below this one, and they need only the env.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass, field
from typing import Any

import numpy as np

from drive_rl.agents.base import (
    Action,
    ActOutput,
    Agent,
    EpisodeSeededAgent,
    Transition,
    mask_width,
    plain_action,
)
from drive_rl.env.metrics import EpisodeMetrics
from drive_rl.training.forkserver import start_workers_early
from drive_rl.training.hooks import EpisodeHook, any_keeps
from drive_rl.training.lockstep import Lockstep, Overlapped
from drive_rl.training.plan import plays_rollouts, schedule_plan
from drive_rl.training.pool_interface import Pool
from drive_rl.training.rollouts import WorkerRollouts
from drive_rl.training.schedule import Finished, Schedule, StepResult
from drive_rl.training.seeds import (
    TRAIN_SEED_BASE,
    SeedPlan,
    evaluation_seeds,
    staged_plan,
    train_seed,
    training_seeds,
)
from drive_rl.training.staggered import Staggered
from drive_rl.types import RoadGeometry

__all__ = [  # the loop's names, and those its callers have always imported from here
    "TRAIN_SEED_BASE",
    "EpisodeLoop",
    "Finished",
    "Pool",
    "StepResult",
    "choose_schedule",
    "evaluation_seeds",
    "plays_rollouts",
    "run_episodes",
    "start_workers_early",
    "train_seed",
    "training_seeds",
]


_SCHEDULES: dict[str, type[Schedule]] = {
    cls.name: cls for cls in (Lockstep, Overlapped, Staggered, WorkerRollouts)
}


def choose_schedule(loop: EpisodeLoop) -> Schedule:
    """The schedule the plan (``plan.schedule_plan``) gives the loop's agent on its pool; the
    pool must be split into the plan's groups."""
    pool = loop.pool
    plan = schedule_plan(loop.agent, pool.n_envs, pool.workers, learn=loop.learn)
    if len(pool.group_envs) != plan.groups:
        if plan.groups == 1:
            raise ValueError(
                "a pool of several groups is for training an off-policy or a rollout agent"
            )
        raise ValueError(
            f"the {plan.name} schedule plays {plan.groups} groups, the pool has "
            f"{len(pool.group_envs)}"
        )
    return _SCHEDULES[plan.name](loop)


@dataclass
class EpisodeSlot:
    """What the loop tracks about the episode running in one env."""

    seed: int
    episode_of_env: int  # this env's episode number (for the seed plan)
    episode: int  # global episode number (for hooks and logs)
    counted: bool
    metrics: EpisodeMetrics
    actions: list[Action] = field(default_factory=list)
    hooked: bool = True  # hooks saw its start (a resumed episode's start they did not see)


Started = list[tuple[int, dict[str, Any]]]
"""(env index, reset info) of the episodes that began, for the hooks."""


class EpisodeLoop:
    """Steps a pool of envs with one agent; learns when ``learn`` is true."""

    def __init__(
        self,
        pool: Pool,
        agent: Agent,
        seeds: SeedPlan,
        *,
        explore: bool,
        learn: bool,
        hooks: Sequence[EpisodeHook] = (),
        max_decisions: int | None = None,
    ) -> None:
        self.pool = pool
        self.agent = agent
        self.seeds = seeds
        self.explore = explore
        self.learn = learn
        self.hooks = list(hooks)
        self._roads: list[RoadGeometry] | None = None  # each env's road, for the hooks
        self.decision_period_s = pool.scenario.episode.decision_period_s
        self.decisions = 0  # decisions taken, summed over envs
        self.episodes = 0  # episodes started (the global episode numbering)
        self.slots: list[EpisodeSlot] = []
        self.obs = np.zeros((0,), np.float32)
        self.mask = np.zeros((0,), bool)
        self.max_decisions = max_decisions
        self.schedule = choose_schedule(self)

    @property
    def rollouts(self) -> bool:
        """Whether this loop plays rollouts in the workers."""
        return isinstance(self.schedule, WorkerRollouts)

    # --- starting ---------------------------------------------------------------------------
    def start(self, state: dict[str, Any] | None = None) -> None:
        """Reset every env, or rebuild the exact state a checkpoint describes."""
        n_envs = self.pool.n_envs
        obs_size = int(np.prod(self.pool.observation_space.shape or (1,)))
        self.obs = np.zeros((n_envs, obs_size), np.float32)
        self.mask = np.ones((n_envs, mask_width(self.pool.action_space)), bool)
        if state is None:
            self.slots = [None] * n_envs  # type: ignore[list-item]
            self.announce_starts(self.reset_episodes({i: 0 for i in range(n_envs)}))
            self.schedule.start()
            return
        self.decisions = int(state["decisions"])
        self.episodes = int(state["episodes"])
        self.slots = [_slot_from_state(s) for s in state["slots"]]
        if len(self.slots) != n_envs:
            raise ValueError(f"checkpoint has {len(self.slots)} envs, this pool {n_envs}")
        self.schedule.check(state)
        results = self.pool.replay({i: (s.seed, s.actions) for i, s in enumerate(self.slots)})
        for i, result in enumerate(results):
            assert result is not None
            obs, info = result
            self.obs[i] = obs
            self.mask[i] = info["action_mask"]
        self.schedule.resume(state)

    def state_dict(self) -> dict[str, Any]:
        """Plain data (ints, floats, lists) for a checkpoint: enough to rebuild every env."""
        state: dict[str, Any] = {
            "decisions": self.decisions,
            "episodes": self.episodes,
            "pending": None,  # the overlapped schedule's step not yet learned from
            "slots": [_slot_state(s) for s in self.slots],
        }
        state.update(self.schedule.state_dict())
        return state

    # --- one step -----------------------------------------------------------------------------
    def step(self) -> StepResult:
        return self.schedule.step()

    # --- the bookkeeping the schedules call ---------------------------------------------------
    def reset_episodes(self, episode_of_env: dict[int, int]) -> Started:
        """The simulator side of starting episodes: reset env i for its
        ``episode_of_env[i]``-th episode with the seed plan's seed, in a new slot; the
        (env, reset info) pairs for :meth:`announce_starts`."""
        seeds = self.seed_plan(self.decisions)
        plan = {i: seeds(i, episode) for i, episode in episode_of_env.items()}
        episode_numbers = {i: self.episodes + order for order, i in enumerate(plan)}
        snapshots = {
            i: counted and any_keeps(self.hooks, episode_numbers[i])
            for i, (_, counted) in plan.items()
        }
        obs, infos = self.pool.reset({i: seed for i, (seed, _) in plan.items()}, snapshots)
        started = []
        for i, (seed, counted) in plan.items():
            info = infos[i]
            assert info is not None
            self.obs[i] = obs[i]
            self.mask[i] = info["action_mask"]
            self.open_slot(i, episode_of_env[i], seed, counted)
            started.append((i, info))
        return started

    def seed_plan(self, decisions: int) -> SeedPlan:
        """The seed plan of episodes reset after ``decisions``: where this loop trains with a
        shield that fades (``env/teacher.py``), its seeds carry the fade's stage then."""
        safety = self.pool.scenario.safety
        if not (self.learn and safety.fades and self.max_decisions):
            return self.seeds
        from drive_rl.env.teacher import stage_of

        return staged_plan(self.seeds, stage_of(decisions, self.max_decisions, safety))

    def open_slot(self, i: int, episode_of_env: int, seed: int, counted: bool) -> None:
        """Env i began its n-th episode (reset with ``seed``): the next global episode number."""
        self.slots[i] = EpisodeSlot(
            seed=seed,
            episode_of_env=episode_of_env,
            episode=self.episodes,
            counted=counted,
            metrics=EpisodeMetrics(self.decision_period_s),
        )
        self.episodes += 1
        if isinstance(self.agent, EpisodeSeededAgent):
            self.agent.episode_start(i, seed)

    def announce_starts(self, started: Started) -> None:
        """The hooks hear of the episodes ``started`` (counted ones) with their reset infos."""
        if not (self.hooks and started):
            return
        if self._roads is None:
            self._roads = list(self.pool.roads())
        for i, info in started:
            road = info.pop("road", None)  # a scenario with maps: this episode's map's road
            if road is not None:
                self._roads[i] = road
            if self.slots[i].counted:
                for hook in self.hooks:
                    hook.episode_start(i, self.slots[i].episode, self._roads[i], info)

    def after_step(
        self, envs: list[int], out: ActOutput, t: Transition, infos: list[dict[str, Any]]
    ) -> list[Finished]:
        """Everything that follows the step ``t`` of ``envs``: next observations, resets of
        ended episodes, metrics and hooks."""
        played_in = [self.slots[i] for i in envs]
        started = self.take_step(envs, t)
        return self.record_step(envs, played_in, out, t, infos, started)

    def take_step(self, envs: list[int], t: Transition) -> Started:
        """What the next ``act`` for ``envs`` needs after their step ``t``: the next
        observations, and ended episodes reset. The new episodes' reset infos, for
        :meth:`record_step`."""
        self.decisions += len(envs)
        if len(envs) == self.pool.n_envs:
            self.obs = t.next_obs.astype(np.float32, copy=True)
            self.mask = t.next_mask.copy()
        else:
            self.obs[envs] = t.next_obs
            self.mask[envs] = t.next_mask
        done = np.asarray(t.terminated) | np.asarray(t.truncated)
        ended = {i: self.slots[i].episode_of_env + 1 for row, i in enumerate(envs) if done[row]}
        return self.reset_episodes(ended) if ended else []

    def record_step(
        self,
        envs: list[int],
        played_in: list[EpisodeSlot],
        out: ActOutput,
        t: Transition,
        infos: list[dict[str, Any]],
        started: Started,
    ) -> list[Finished]:
        """Metrics and hooks of the step ``t`` of ``envs``, played in the episodes
        ``played_in`` (which :meth:`take_step` may have replaced since); then the hooks hear
        of the episodes ``started``. Ended episodes are summarised."""
        finished: list[Finished] = []
        for row, i in enumerate(envs):
            slot = played_in[row]
            action, reward = plain_action(t.actions[row]), float(t.rewards[row])
            terminated, truncated = bool(t.terminated[row]), bool(t.truncated[row])
            slot.actions.append(action)
            slot.metrics.add(reward, infos[row], terminated=terminated, truncated=truncated)
            hooked = slot.counted and slot.hooked
            if hooked:
                extras = {key: value[row] for key, value in out.extras.items()}
                for hook in self.hooks:
                    hook.step(i, action, reward, infos[row], extras)
            if terminated or truncated:
                summary = slot.metrics.summary()
                if hooked:
                    for hook in self.hooks:
                        hook.episode_end(i, slot.episode, summary)
                finished.append(
                    Finished(i, slot.episode, slot.seed, slot.counted, summary, self.decisions)
                )
        self.announce_starts(started)
        return finished

    def close_hooks(self) -> None:
        for hook in self.hooks:
            hook.close()


def _slot_state(slot: EpisodeSlot) -> dict[str, Any]:
    return {
        "seed": slot.seed,
        "k": slot.episode_of_env,  # the checkpoint's name for it
        "episode": slot.episode,
        "counted": slot.counted,
        "actions": list(slot.actions),
        "metrics": asdict(slot.metrics),
    }


def _slot_from_state(state: dict[str, Any]) -> EpisodeSlot:
    metrics: dict[str, Any] = {
        key: (list(value) if isinstance(value, list | tuple) else value)
        for key, value in state["metrics"].items()
    }
    return EpisodeSlot(
        seed=int(state["seed"]),
        episode_of_env=int(state["k"]),
        episode=int(state["episode"]),
        counted=bool(state["counted"]),
        metrics=EpisodeMetrics(**metrics),
        actions=[plain_action(a) for a in state["actions"]],
        hooked=False,
    )


def run_episodes(
    loop: EpisodeLoop,
    episodes: int,
    on_finished: Callable[[Finished], None] | None = None,
    stopped: Callable[[], bool] | None = None,
) -> list[Finished]:
    """Step until ``episodes`` counted episodes are done; them, in the order of their seeds.
    ``stopped`` is asked before each step: true, and the episodes done so far are returned."""
    done: list[Finished] = []
    while len(done) < episodes:
        if stopped is not None and stopped():
            break
        for f in loop.step().finished:
            if f.counted:
                done.append(f)
                if on_finished is not None:
                    on_finished(f)
    return sorted(done, key=lambda f: f.seed)
