"""The ONE episode loop: training, evaluation and replay all step environments through it.

``EnvPool`` holds N environments as a gymnasium vector env with autoreset disabled: the loop
resets an ended env itself, with a seed it chooses, so every episode is reproducible from
``(seed, actions)`` alone. That is what makes ``--resume`` exact even mid-episode: the checkpoint
keeps each env's reset seed and the actions since, and ``EnvPool.replay`` rebuilds the state by
stepping them again (both simulators are deterministic for a seed). Where N > 1, and always for SUMO
(libsumo runs one simulation per process), every env lives in its own worker process.

``EpisodeLoop.step`` is one vector step: act, step the envs, hand the agent the transition with
the TRUE next observation (the final one at an episode's end), feed the hooks, reset ended envs.
Truncation (time limit) and termination (crash, off-road, route end) are kept apart for the agent.

No torch here: the workers import this module, and they need only the env.
"""

from __future__ import annotations

import functools
import signal
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass, field
from typing import Any

import gymnasium as gym
import numpy as np

from drive_rl.agents.base import ActOutput, Agent, Transition
from drive_rl.env.metrics import EpisodeMetrics
from drive_rl.traffic.scenario import Scenario
from drive_rl.training.hooks import EpisodeHook
from drive_rl.types import RoadGeometry

TRAIN_SEED_BASE = 2**31
"""Training episodes reset with seeds in [2^31, 2^32); evaluation seeds lie below: disjoint."""


def train_seed(run_seed: int, env_index: int, episode_of_env: int) -> int:
    """The reset seed of one env's k-th training episode, a pure function of the run's seed."""
    entropy = np.random.SeedSequence([run_seed, env_index, episode_of_env]).generate_state(1)
    return TRAIN_SEED_BASE + int(entropy[0]) % TRAIN_SEED_BASE


SeedPlan = Callable[[int, int], tuple[int, bool]]
"""(env index, k-th episode of that env) -> (reset seed, whether the episode counts)."""


def training_seeds(run_seed: int) -> SeedPlan:
    return functools.partial(_training_seed_plan, run_seed)


def _training_seed_plan(run_seed: int, env_index: int, k: int) -> tuple[int, bool]:
    return train_seed(run_seed, env_index, k), True


def evaluation_seeds(first_seed: int, episodes: int, n_envs: int) -> SeedPlan:
    """Env i plays seeds first+i, first+i+N, ...; episodes beyond ``episodes`` do not count."""
    return functools.partial(_evaluation_seed_plan, first_seed, episodes, n_envs)


def _evaluation_seed_plan(
    first: int, episodes: int, n_envs: int, env_index: int, k: int
) -> tuple[int, bool]:
    slot = env_index + k * n_envs
    return first + slot, slot < episodes


# --- environments ---------------------------------------------------------------------------------
class _IndexedEnv(gym.Wrapper):
    """A DrivingEnv that knows its index in the pool, so ``call`` can address one env."""

    def __init__(self, env: gym.Env, index: int) -> None:
        super().__init__(env)
        self.index = index

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[Any, dict]:
        # The pool sends every env the same options; this env's entry of "info_snapshots".
        options = dict(options or {})
        wanted = options.pop("info_snapshots", None)
        if wanted is not None:
            options["info_snapshot"] = bool(wanted[self.index])
        return self.env.reset(seed=seed, options=options)

    def replay_episode(self, plans: dict[int, tuple[int, list[int]]]) -> tuple[Any, dict] | None:
        """Reset with the plan's seed and step its actions; the resulting observation and info."""
        if self.index not in plans:
            return None
        seed, actions = plans[self.index]
        # No hook sees a resumed episode (its start was before the checkpoint): no snapshots.
        obs, info = self.env.reset(seed=seed, options={"info_snapshot": False})
        for action in actions:
            obs, _, terminated, truncated, info = self.env.step(action)
            if terminated or truncated:
                raise RuntimeError("replayed actions ended the episode early: not deterministic")
        return obs, info

    def road_geometry(self) -> RoadGeometry:
        return self.env.unwrapped.road()  # type: ignore[attr-defined]


def make_env(scenario: Scenario, index: int, ego_driver: str = "policy") -> gym.Env:
    """One environment of a pool (module level, so worker processes can unpickle it)."""
    import multiprocessing

    from drive_rl.env.driving_env import DrivingEnv

    if multiprocessing.parent_process() is not None:
        # A worker: Ctrl-C in a terminal reaches the whole process group, but only the parent
        # may decide when to stop (it finishes the step, checkpoints, then closes us).
        signal.signal(signal.SIGINT, signal.SIG_IGN)
        signal.signal(signal.SIGTERM, signal.SIG_IGN)

    return _IndexedEnv(DrivingEnv(scenario, ego_driver=ego_driver), index)


def _env_info(infos: dict[str, Any], i: int) -> dict[str, Any]:
    """Env i's info out of gymnasium's batched infos (``_key`` masks, object arrays)."""
    out: dict[str, Any] = {}
    for key, value in infos.items():
        if key.startswith("_"):
            continue
        present = infos.get("_" + key)
        if present is not None and not present[i]:
            continue
        if isinstance(value, dict):
            out[key] = _env_info(value, i)
        else:
            item = value[i]
            out[key] = item.item() if isinstance(item, np.generic) else item
    return out


StepData = tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, list[dict[str, Any]]]


class EnvPool:
    """N environments stepped together; reset by the loop with seeds it chooses."""

    def __init__(
        self,
        scenario: Scenario,
        n_envs: int,
        *,
        ego_driver: str = "policy",
        workers: bool | None = None,
    ) -> None:
        if n_envs < 1:
            raise ValueError("n_envs must be at least 1")
        fns = [functools.partial(make_env, scenario, i, ego_driver) for i in range(n_envs)]
        if workers is None:
            workers = n_envs > 1 or scenario.backend == "sumo"
        mode = gym.vector.AutoresetMode.DISABLED
        self.vector: gym.vector.VectorEnv
        if workers:
            # forkserver: workers do not inherit the parent's torch threads or simulator state
            self.vector = gym.vector.AsyncVectorEnv(fns, context="forkserver", autoreset_mode=mode)
        else:
            self.vector = gym.vector.SyncVectorEnv(fns, autoreset_mode=mode)
        self.n_envs = n_envs
        self.workers = workers
        self._actions = np.zeros(n_envs, np.int64)  # the step an in-process pool has to take
        self.scenario = scenario
        self.observation_space = self.vector.single_observation_space
        self.action_space = self.vector.single_action_space
        self._roads: list[RoadGeometry] | None = None

    def reset(
        self, seeds: dict[int, int], snapshots: dict[int, bool] | None = None
    ) -> tuple[np.ndarray, list[dict[str, Any] | None]]:
        """Reset the envs named in ``seeds``; their observations (others' rows are stale).
        ``snapshots[i]``: whether env i's step infos carry the full ``snapshot`` this episode
        (default yes); recorders need it, training and evaluation without them do not."""
        mask = np.zeros(self.n_envs, bool)
        seed_list: list[int | None] = [None] * self.n_envs
        wanted = [True] * self.n_envs
        for i, seed in seeds.items():
            mask[i], seed_list[i] = True, seed
            wanted[i] = True if snapshots is None else bool(snapshots.get(i, True))
        options = {"reset_mask": mask, "info_snapshots": wanted}
        obs, infos = self.vector.reset(seed=seed_list, options=options)  # type: ignore[arg-type]
        return np.array(obs), [
            (_env_info(infos, i) if mask[i] else None) for i in range(self.n_envs)
        ]

    def step(self, actions: np.ndarray) -> StepData:
        self.step_async(actions)
        return self.step_wait()

    def step_async(self, actions: np.ndarray) -> None:
        """Start a step; with workers the simulators run while the caller does other work."""
        if isinstance(self.vector, gym.vector.AsyncVectorEnv):
            self.vector.step_async(actions)
        else:
            self._actions = actions  # in-process envs step in step_wait

    def step_wait(self) -> StepData:
        if isinstance(self.vector, gym.vector.AsyncVectorEnv):
            result = self.vector.step_wait()
        else:
            result = self.vector.step(self._actions)
        obs, rewards, terminated, truncated, infos = result
        return (
            np.array(obs),
            np.asarray(rewards, np.float32),
            np.asarray(terminated, bool),
            np.asarray(truncated, bool),
            [_env_info(infos, i) for i in range(self.n_envs)],
        )

    def replay(self, plans: dict[int, tuple[int, list[int]]]) -> list[tuple[Any, dict] | None]:
        return list(self.vector.call("replay_episode", plans))  # type: ignore[attr-defined]

    def roads(self) -> list[RoadGeometry]:
        """Each env's static lanes, fetched once (valid after the first reset)."""
        if self._roads is None:
            self._roads = list(self.vector.call("road_geometry"))  # type: ignore[attr-defined]
        return self._roads

    def close(self) -> None:
        self.vector.close()


# --- the loop ---------------------------------------------------------------------------------
@dataclass
class _Slot:
    """What the loop tracks about the episode running in one env."""

    seed: int
    k: int  # this env's episode number (for the seed plan)
    episode: int  # global episode number (for hooks and logs)
    counted: bool
    metrics: EpisodeMetrics
    actions: list[int] = field(default_factory=list)
    hooked: bool = True  # hooks saw its start (a resumed episode's start they did not see)


@dataclass
class Finished:
    env_index: int
    episode: int
    seed: int
    counted: bool
    summary: dict[str, float]


@dataclass
class StepResult:
    finished: list[Finished]
    stats: dict[str, float]
    act: ActOutput


class EpisodeLoop:
    """Steps a pool of envs with one agent; learns when ``learn`` is true."""

    def __init__(
        self,
        pool: EnvPool,
        agent: Agent,
        seeds: SeedPlan,
        *,
        explore: bool,
        learn: bool,
        hooks: Sequence[EpisodeHook] = (),
    ) -> None:
        self.pool = pool
        self.agent = agent
        self.seeds = seeds
        self.explore = explore
        self.learn = learn
        self.hooks = list(hooks)
        self.decision_period_s = pool.scenario.episode.decision_period_s
        self.decisions = 0  # decisions taken, summed over envs
        self.episodes = 0  # episodes started (the global episode numbering)
        self.slots: list[_Slot] = []
        self.obs = np.zeros((0,), np.float32)
        self.mask = np.zeros((0,), bool)
        # Off-policy learners (DQN) learn from step t while the workers simulate step t+1: the
        # gradient steps overlap the simulation instead of idling the workers. The policy acting
        # at t+1 is then one update behind, which off-policy learning does not mind; on-policy
        # agents (no ``overlaps_learning`` attribute) keep the strict order.
        self.overlap = learn and pool.workers and bool(getattr(agent, "overlaps_learning", False))
        self._pending: Transition | None = None

    # --- starting ---------------------------------------------------------------------------
    def start(self, state: dict[str, Any] | None = None) -> None:
        """Reset every env, or rebuild the exact state a checkpoint describes."""
        n = self.pool.n_envs
        d = int(np.prod(self.pool.observation_space.shape or (1,)))
        self.obs = np.zeros((n, d), np.float32)
        n_actions = int(self.pool.action_space.n)  # type: ignore[attr-defined]
        self.mask = np.ones((n, n_actions), bool)
        if state is None:
            self.slots = [None] * n  # type: ignore[list-item]
            self._begin_episodes({i: 0 for i in range(n)})
            return
        self.decisions = int(state["decisions"])
        self.episodes = int(state["episodes"])
        pending = state.get("pending")
        self._pending = None if pending is None else _transition_from_lists(pending)
        self.slots = []
        for s in state["slots"]:
            m: dict[str, Any] = {
                k: (list(v) if isinstance(v, list | tuple) else v) for k, v in s["metrics"].items()
            }
            metrics = EpisodeMetrics(**m)
            self.slots.append(
                _Slot(
                    seed=int(s["seed"]),
                    k=int(s["k"]),
                    episode=int(s["episode"]),
                    counted=bool(s["counted"]),
                    metrics=metrics,
                    actions=[int(a) for a in s["actions"]],
                    hooked=False,
                )
            )
        if len(self.slots) != n:
            raise ValueError(f"checkpoint has {len(self.slots)} envs, this pool {n}")
        results = self.pool.replay({i: (s.seed, s.actions) for i, s in enumerate(self.slots)})
        for i, result in enumerate(results):
            assert result is not None
            obs, info = result
            self.obs[i] = obs
            self.mask[i] = info["action_mask"]

    def state_dict(self) -> dict[str, Any]:
        """Plain data (ints, floats, lists) for a checkpoint: enough to rebuild every env."""
        return {
            "decisions": self.decisions,
            "episodes": self.episodes,
            "pending": None
            if self._pending is None
            else {k: v.tolist() for k, v in self._pending._asdict().items()},
            "slots": [
                {
                    "seed": s.seed,
                    "k": s.k,
                    "episode": s.episode,
                    "counted": s.counted,
                    "actions": list(s.actions),
                    "metrics": asdict(s.metrics),
                }
                for s in self.slots
            ],
        }

    def _begin_episodes(self, ks: dict[int, int]) -> None:
        """Reset the envs in ``ks`` for their k-th episode, with the seed plan's seeds."""
        plan = {i: self.seeds(i, k) for i, k in ks.items()}
        numbers = {i: self.episodes + n for n, i in enumerate(plan)}
        snapshots = {
            i: counted and any(hook.keeps(numbers[i]) for hook in self.hooks)
            for i, (_, counted) in plan.items()
        }
        obs, infos = self.pool.reset({i: seed for i, (seed, _) in plan.items()}, snapshots)
        roads = self.pool.roads() if self.hooks else []
        for i, (seed, counted) in plan.items():
            info = infos[i]
            assert info is not None
            self.obs[i] = obs[i]
            self.mask[i] = info["action_mask"]
            self.slots[i] = _Slot(
                seed=seed,
                k=ks[i],
                episode=self.episodes,
                counted=counted,
                metrics=EpisodeMetrics(self.decision_period_s),
            )
            self.episodes += 1
            if counted:
                for hook in self.hooks:
                    hook.episode_start(i, self.slots[i].episode, roads[i], info)

    # --- one vector step --------------------------------------------------------------------
    def step(self) -> StepResult:
        out = self.agent.act(self.obs, self.mask, explore=self.explore)
        actions = np.asarray(out.actions, np.int64)
        stats: dict[str, float] = {}
        self.pool.step_async(actions)
        if self.overlap and self._pending is not None:
            stats = self.agent.observe(self._pending)  # while the workers simulate
            self._pending = None
        next_obs, rewards, terminated, truncated, infos = self.pool.step_wait()
        next_mask = np.stack([np.asarray(info["action_mask"], bool) for info in infos])
        if self.learn:
            transition = Transition(
                obs=self.obs,
                mask=self.mask,
                actions=actions,
                rewards=rewards,
                next_obs=next_obs,
                next_mask=next_mask,
                terminated=terminated,
                truncated=truncated,
            )
            if self.overlap:
                self._pending = transition
            else:
                stats = self.agent.observe(transition)
        self.decisions += self.pool.n_envs
        finished: list[Finished] = []
        ended: dict[int, int] = {}
        for i, info in enumerate(infos):
            slot = self.slots[i]
            slot.actions.append(int(actions[i]))
            slot.metrics.add(
                float(rewards[i]),
                info,
                terminated=bool(terminated[i]),
                truncated=bool(truncated[i]),
            )
            hooked = slot.counted and slot.hooked
            if hooked:
                extras = {key: value[i] for key, value in out.extras.items()}
                for hook in self.hooks:
                    hook.step(i, int(actions[i]), float(rewards[i]), info, extras)
            if terminated[i] or truncated[i]:
                summary = slot.metrics.summary()
                if hooked:
                    for hook in self.hooks:
                        hook.episode_end(i, slot.episode, summary)
                finished.append(Finished(i, slot.episode, slot.seed, slot.counted, summary))
                ended[i] = slot.k + 1
        self.obs = next_obs.astype(np.float32, copy=True)
        self.mask = next_mask
        if ended:
            self._begin_episodes(ended)
        return StepResult(finished, stats, out)

    def close_hooks(self) -> None:
        for hook in self.hooks:
            hook.close()


def _transition_from_lists(data: dict[str, Any]) -> Transition:
    dtypes = {
        "obs": np.float32,
        "next_obs": np.float32,
        "rewards": np.float32,
        "actions": np.int64,
        "mask": bool,
        "next_mask": bool,
        "terminated": bool,
        "truncated": bool,
    }
    return Transition(**{k: np.asarray(data[k], dtypes[k]) for k in Transition._fields})


def run_episodes(
    loop: EpisodeLoop, episodes: int, on_finished: Callable[[Finished], None] | None = None
) -> list[Finished]:
    """Step until ``episodes`` counted episodes are done; them, in the order of their seeds."""
    done: list[Finished] = []
    while len(done) < episodes:
        for f in loop.step().finished:
            if f.counted:
                done.append(f)
                if on_finished is not None:
                    on_finished(f)
    return sorted(done, key=lambda f: f.seed)
