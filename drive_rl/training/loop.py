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
Training DQN on several envs staggers two groups of them instead (one step serves one group while
the other simulates), and the checkpoint then also keeps the actions in flight. Training A2C or
PPO, every env plays its part of each rollout where it lives, acting with a numpy copy of the
policy, in chunks; the checkpoint then keeps the rollout's sampling uniforms (see ``EpisodeLoop``).

No torch here: the workers import this module, and they need only the env (and the numpy actor).
"""

from __future__ import annotations

import contextlib
import functools
import os
import signal
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass, field
from typing import Any

import gymnasium as gym
import numpy as np

from drive_rl.agents.actor import NumpyActor, sample_inverse_cdf
from drive_rl.agents.base import ActOutput, Agent, Transition
from drive_rl.config import Scenario
from drive_rl.env.metrics import EpisodeMetrics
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
        # after the last reset or step: the observation, the action mask, the shield's unsafe mask
        self._now: tuple[Any, np.ndarray, np.ndarray | None] = (None, np.zeros(0, bool), None)

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[Any, dict]:
        # The pool sends every env the same options; this env's entry of "info_snapshots".
        options = dict(options or {})
        wanted = options.pop("info_snapshots", None)
        if wanted is not None:
            options["info_snapshot"] = bool(wanted[self.index])
        obs, info = self.env.reset(seed=seed, options=options)
        self._now = (obs, info["action_mask"], info.get("unsafe_mask"))
        return obs, info

    def step(self, action: Any) -> tuple[Any, float, bool, bool, dict]:
        obs, reward, terminated, truncated, info = self.env.step(action)
        self._now = (obs, info["action_mask"], info.get("unsafe_mask"))
        return obs, float(reward), terminated, truncated, info

    def replay_episode(self, plans: dict[int, tuple[int, list[int]]]) -> tuple[Any, dict] | None:
        """Reset with the plan's seed and step its actions; the resulting observation and info."""
        if self.index not in plans:
            return None
        seed, actions = plans[self.index]
        # No hook sees a resumed episode (its start was before the checkpoint): no snapshots.
        obs, info = self.reset(seed=seed, options={"info_snapshot": False})
        for action in actions:
            obs, _, terminated, truncated, info = self.step(action)
            if terminated or truncated:
                raise RuntimeError("replayed actions ended the episode early: not deterministic")
        return obs, info

    def rollout_chunk(
        self, actor: NumpyActor, seeds: SeedPlan, plans: dict[int, tuple[int, np.ndarray, bool]]
    ) -> Chunk | None:
        """Play ``len(uniforms)`` decisions of a rollout here, acting with ``actor`` (the
        worker side of the loop's rollout schedule): step t samples with ``uniforms[t]``; an
        ended episode is reset at once with the seed plan's seed for this env's next episode.
        ``plans[index]``: (the running episode's k, uniforms, whether infos carry snapshots)."""
        if self.index not in plans:
            return None
        k, uniforms, snapshots = plans[self.index]
        steps = len(uniforms)
        obs, mask, unsafe = self._now
        d, a = int(np.size(obs)), len(mask)
        c = Chunk(
            obs=np.zeros((steps, d), np.float32),
            mask=np.zeros((steps, a), bool),
            unsafe=np.zeros((steps, a), bool),
            actions=np.zeros(steps, np.int64),
            probs=np.zeros((steps, a), np.float32),
            rewards=np.zeros(steps, np.float32),
            next_obs=np.zeros((steps, d), np.float32),
            next_mask=np.zeros((steps, a), bool),
            terminated=np.zeros(steps, bool),
            truncated=np.zeros(steps, bool),
        )
        for t in range(steps):
            c.obs[t], c.mask[t] = np.reshape(obs, -1), mask
            if unsafe is not None:
                c.unsafe[t] = unsafe
            c.probs[t] = actor.probs(c.obs[t], c.mask[t])
            c.actions[t] = sample_inverse_cdf(c.probs[t], float(uniforms[t]))
            obs, reward, terminated, truncated, info = self.step(int(c.actions[t]))
            c.rewards[t], c.terminated[t], c.truncated[t] = reward, terminated, truncated
            c.next_obs[t], c.next_mask[t] = np.reshape(obs, -1), info["action_mask"]
            c.infos.append(info)
            if terminated or truncated:
                k += 1
                seed, counted = seeds(self.index, k)
                _, reset_info = self.reset(seed=seed, options={"info_snapshot": snapshots})
                c.resets[t] = (seed, counted, reset_info)
            obs, mask, unsafe = self._now
        c.k, c.end_obs, c.end_mask = k, np.reshape(obs, -1), np.asarray(mask, bool)
        return c

    def road_geometry(self) -> RoadGeometry:
        return self.env.unwrapped.road()  # type: ignore[attr-defined]


class _SpacesOnly(gym.Env):
    """What gymnasium's AsyncVectorEnv builds in the parent only to read the spaces from; the
    workers then check that their envs' spaces equal these."""

    metadata: dict[str, Any] = {"render_modes": []}  # noqa: RUF012

    def __init__(self, scenario: Scenario) -> None:
        from drive_rl.env.driving_env import env_spaces

        self.observation_space, self.action_space = env_spaces(scenario)


def make_env(
    scenario: Scenario, index: int, ego_driver: str = "policy", pool_pid: int | None = None
) -> gym.Env:
    """One environment of a pool (module level, so worker processes can unpickle it).
    ``pool_pid``: the process creating a worker pool; called there, only the spaces are built
    (no simulator in the parent, no highway-env or libsumo import there)."""
    import multiprocessing

    if pool_pid == os.getpid():
        return _SpacesOnly(scenario)

    from drive_rl.env.driving_env import DrivingEnv

    if multiprocessing.parent_process() is not None:
        # A worker: Ctrl-C in a terminal reaches the whole process group, but only the parent
        # may decide when to stop (it finishes the step, checkpoints, then closes us).
        signal.signal(signal.SIGINT, signal.SIG_IGN)
        signal.signal(signal.SIGTERM, signal.SIG_IGN)

    return _IndexedEnv(DrivingEnv(scenario, ego_driver=ego_driver), index)


@dataclass
class Chunk:
    """One env's part of a rollout played in its worker (``_IndexedEnv.rollout_chunk``): per
    decision t the arrays of a ``Transition`` row, the acting probabilities and the step info;
    ``resets[t]``: (seed, counted, reset info) where the episode ended at t and the next began.
    ``k``, ``end_obs``, ``end_mask``: the running episode and where it stands after the chunk."""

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
    k: int = 0
    end_obs: np.ndarray | None = None
    end_mask: np.ndarray | None = None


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


def _preload_in_forkserver(backend: str) -> None:
    """What the forkserver imports before it forks any worker (no effect once it runs): first
    ``forkserver_signals``, so that every worker ignores SIGINT and SIGTERM from birth; then the
    env's modules, so that a worker starts in milliseconds instead of importing the simulator
    itself (highway-env: about a second each, and the pool's groups start one after another)."""
    import multiprocessing

    from drive_rl.traffic.factory import worker_preload

    modules = ["drive_rl.training.forkserver_signals"]
    simulator = worker_preload(backend)
    if simulator:
        modules += [
            "__main__",  # a worker that finds the main module loaded does not import it again
            "drive_rl.training.loop",
            "drive_rl.env.driving_env",
            *simulator,
        ]
    multiprocessing.get_context("forkserver").set_forkserver_preload(modules)
    _start_forkserver()


def uses_workers(scenario: Scenario, n_envs: int) -> bool:
    """Whether a pool of ``n_envs`` puts its envs in worker processes: several envs, and SUMO
    always (libsumo runs one simulation per process)."""
    return n_envs > 1 or scenario.backend == "sumo"


def start_workers_early(scenario: Scenario, n_envs: int) -> None:
    """Start the forkserver now where a pool of ``n_envs`` will need it: it imports the
    simulator (about a second for highway-env) on another core while the caller builds its
    agent (torch's first optimizer imports for about as long), instead of after."""
    if uses_workers(scenario, n_envs):
        _preload_in_forkserver(scenario.backend)


def _start_forkserver() -> None:
    """Start the forkserver now (if it is not running) with SIGINT and SIGTERM blocked in it
    from its first instruction until ``forkserver_signals`` ignores them. Here they are blocked
    only for the moment of the spawn: one that arrives then waits and is handled right after."""
    from multiprocessing import forkserver, resource_tracker

    # the forkserver starts the resource tracker first, unblocking both signals when it has:
    # started already, it leaves the mask alone
    resource_tracker.ensure_running()
    stop_signals = {signal.SIGINT, signal.SIGTERM}
    previous = signal.pthread_sigmask(signal.SIG_BLOCK, stop_signals)
    try:
        forkserver.ensure_running()
    finally:
        signal.pthread_sigmask(signal.SIG_SETMASK, previous)


StepData = tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, list[dict[str, Any]]]


class EnvPool:
    """N environments stepped together; reset by the loop with seeds it chooses.

    ``groups`` > 1 splits the envs (in worker processes) into that many vector envs of
    consecutive indices that step independently: the loop can then act for one group while
    the others simulate (see ``EpisodeLoop``). Methods taking ``group`` address one of them;
    ``None`` means every env."""

    def __init__(
        self,
        scenario: Scenario,
        n_envs: int,
        *,
        ego_driver: str = "policy",
        workers: bool | None = None,
        groups: int = 1,
    ) -> None:
        if n_envs < 1:
            raise ValueError("n_envs must be at least 1")
        if workers is None:
            workers = uses_workers(scenario, n_envs)
        pid = os.getpid() if workers else None
        fns = [functools.partial(make_env, scenario, i, ego_driver, pid) for i in range(n_envs)]
        if groups < 1 or groups > n_envs or (groups > 1 and not workers):
            raise ValueError(f"{groups} groups need at least as many envs in worker processes")
        mode = gym.vector.AutoresetMode.DISABLED
        if workers:
            _preload_in_forkserver(scenario.backend)
        bounds = np.linspace(0, n_envs, groups + 1).round().astype(int)
        self.group_envs: list[list[int]] = [
            list(range(bounds[g], bounds[g + 1])) for g in range(groups)
        ]
        self.vectors: list[gym.vector.VectorEnv] = []
        for members in self.group_envs:
            group_fns = [fns[i] for i in members]
            if workers:
                # forkserver: workers do not inherit the parent's torch threads or simulator state
                self.vectors.append(
                    gym.vector.AsyncVectorEnv(group_fns, context="forkserver", autoreset_mode=mode)
                )
            else:
                self.vectors.append(gym.vector.SyncVectorEnv(group_fns, autoreset_mode=mode))
        self.n_envs = n_envs
        self.workers = workers
        self._actions: list[np.ndarray] = [np.zeros(len(m), np.int64) for m in self.group_envs]
        self._in_flight: set[int] = set()  # groups with a step started and not yet collected
        self._calling: dict[int, tuple[str, tuple]] = {}  # groups with a call not yet collected
        self.scenario = scenario
        self.observation_space = self.vectors[0].single_observation_space
        self.action_space = self.vectors[0].single_action_space
        self._roads: list[RoadGeometry] | None = None

    def _groups(self, group: int | None) -> list[int]:
        return list(range(len(self.vectors))) if group is None else [group]

    def reset(
        self, seeds: dict[int, int], snapshots: dict[int, bool] | None = None
    ) -> tuple[np.ndarray, list[dict[str, Any] | None]]:
        """Reset the envs named in ``seeds``; their observations (others' rows are stale).
        ``snapshots[i]``: whether env i's step infos carry the full ``snapshot`` this episode
        (default yes); recorders need it, training and evaluation without them do not.
        Only groups without a step in flight may be named."""
        wanted = [True] * self.n_envs  # indexed by the global env index (``_IndexedEnv``)
        for i in seeds:
            wanted[i] = True if snapshots is None else bool(snapshots.get(i, True))
        d = int(np.prod(self.observation_space.shape or (1,)))
        all_obs = np.zeros((self.n_envs, d), np.float32)
        all_infos: list[dict[str, Any] | None] = [None] * self.n_envs
        for vector, members in zip(self.vectors, self.group_envs, strict=True):
            mask = np.array([i in seeds for i in members], bool)
            if not mask.any():
                continue
            seed_list: list[int | None] = [seeds.get(i) for i in members]
            options = {"reset_mask": mask, "info_snapshots": wanted}
            obs, infos = vector.reset(seed=seed_list, options=options)  # type: ignore[arg-type]
            obs = np.asarray(obs).reshape(len(members), d)
            for local, i in enumerate(members):
                if mask[local]:
                    all_obs[i] = obs[local]
                    all_infos[i] = _env_info(infos, local)
        return all_obs, all_infos

    def step(self, actions: np.ndarray) -> StepData:
        self.step_async(actions)
        return self.step_wait()

    def step_async(self, actions: np.ndarray, group: int | None = None) -> None:
        """Start a step of ``group`` (default all envs; ``actions`` for its envs, in order);
        with workers the simulators run while the caller does other work."""
        start = 0
        for g in self._groups(group):
            vector, k = self.vectors[g], len(self.group_envs[g])
            part = np.asarray(actions[start : start + k], np.int64)
            start += k
            self._in_flight.add(g)
            if isinstance(vector, gym.vector.AsyncVectorEnv):
                vector.step_async(part)
            else:
                self._actions[g] = part  # in-process envs step in step_wait

    def step_wait(self, group: int | None = None) -> StepData:
        """The results of the step started by ``step_async`` with the same ``group``."""
        parts = []
        for g in self._groups(group):
            vector = self.vectors[g]
            self._in_flight.discard(g)
            if isinstance(vector, gym.vector.AsyncVectorEnv):
                parts.append(vector.step_wait())
            else:
                parts.append(vector.step(self._actions[g]))
        obs = np.concatenate([np.asarray(p[0]) for p in parts])
        rewards = np.concatenate([np.asarray(p[1], np.float32) for p in parts])
        terminated = np.concatenate([np.asarray(p[2], bool) for p in parts])
        truncated = np.concatenate([np.asarray(p[3], bool) for p in parts])
        infos = [_env_info(p[4], i) for p in parts for i in range(len(p[1]))]
        return obs, rewards, terminated, truncated, infos

    def call_async(self, group: int, name: str, *args: Any) -> None:
        """Start ``name(*args)`` on every env of ``group``; with workers they run while the
        caller does other work. :meth:`call_wait` collects the results."""
        vector = self.vectors[group]
        self._calling[group] = (name, args)
        if isinstance(vector, gym.vector.AsyncVectorEnv):
            vector.call_async(name, *args)

    @property
    def calling(self) -> bool:
        """Whether some group has a call started and not yet collected."""
        return bool(self._calling)

    def call_wait(self, group: int) -> list[Any]:
        """The results of the call started by ``call_async`` on ``group``, in env order."""
        vector = self.vectors[group]
        name, args = self._calling.pop(group)
        if isinstance(vector, gym.vector.AsyncVectorEnv):
            return list(vector.call_wait())
        return list(vector.call(name, *args))  # type: ignore[attr-defined]  # runs in-process now

    def _call(self, name: str, *args: Any) -> list[Any]:
        """``name`` called on every env, results in env order."""
        out: list[Any] = []
        for vector in self.vectors:
            out.extend(vector.call(name, *args))  # type: ignore[attr-defined]
        return out

    def replay(self, plans: dict[int, tuple[int, list[int]]]) -> list[tuple[Any, dict] | None]:
        results = self._call("replay_episode", plans)
        if self._roads is None:
            # a resume's first call, made with every group idle: the lanes now, while a call to
            # every env is possible (once a group has a step in flight it is not)
            self._roads = self._call("road_geometry")
        return results

    def roads(self) -> list[RoadGeometry]:
        """Each env's static lanes, fetched once (valid after the first reset or replay)."""
        if self._roads is None:
            if self._in_flight or self._calling:
                raise RuntimeError("roads() first called with a step in flight: call it earlier")
            self._roads = self._call("road_geometry")
        return self._roads

    def close(self) -> None:
        for g, vector in enumerate(self.vectors):
            if isinstance(vector, gym.vector.AsyncVectorEnv):
                # a step or chunk the loop no longer wants (the end of training): let it finish
                with contextlib.suppress(Exception):
                    if g in self._in_flight:
                        vector.step_wait()
                    elif g in self._calling:
                        vector.call_wait()
            vector.close()


def plays_rollouts(agent: Any) -> bool:
    """Whether training ``agent`` (an instance or its class) plays its rollouts in the envs'
    workers: a rollout agent that hands out its policy as numpy (``actor``: A2C, PPO)."""
    return hasattr(agent, "rollout_length") and hasattr(agent, "actor")


def training_pool(
    scenario: Scenario, n_envs: int, agent_cls: type, *, stagger: bool = True
) -> EnvPool:
    """The pool training uses. An off-policy agent on several envs gets two groups, so the loop
    can stagger them; a rollout agent that acts in the workers (``actor``) gets a group per env
    where they are worker processes, so no worker waits for another between chunks (see
    ``EpisodeLoop``); others, or ``stagger=False``, lockstep."""
    workers = uses_workers(scenario, n_envs)
    if plays_rollouts(agent_cls):
        return EnvPool(scenario, n_envs, groups=n_envs if workers else 1)
    off_policy = bool(getattr(agent_cls, "overlaps_learning", False))
    groups = 2 if stagger and off_policy and n_envs > 1 else 1
    return EnvPool(scenario, n_envs, groups=groups)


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
    decisions: int = 0
    """The loop's decisions (summed over envs) once the episode's last step was taken."""


@dataclass
class StepResult:
    finished: list[Finished]
    stats: dict[str, float]
    act: ActOutput


CHUNK_STEPS = 128
"""Decisions per env in one chunk of a rollout played in the workers: a stop signal, the
progress bar and periodic checkpoints wait for at most this many (about a second on highway)."""


class EpisodeLoop:
    """Steps a pool of envs with one agent; learns when ``learn`` is true.

    Four schedules, all deterministic for a seed:

    * lockstep: act for every env, step them all, learn from the step; the default, and what
      REINFORCE and evaluation use.
    * overlapped (an off-policy learner, workers, one group): learn from step t while the
      workers simulate step t+1, so gradient steps do not idle the simulators.
    * staggered (an off-policy learner on a pool of two or more groups): one ``step`` serves one
      group, in turn: collect its results, act for it and send it off, so that no simulator
      waits for another env, and the parent's own work (acting, bookkeeping, resets, learning)
      hides behind the simulation; the learner learns from the group's step while every group
      simulates. Off-policy learning does not mind acting with a network one or two updates
      behind.
    * rollouts (training a rollout agent with ``actor``: A2C, PPO): the policy does not change
      during a rollout, so every env plays its part of it where it lives, acting with a numpy
      copy of the policy (``agents/actor.py``) and the rollout's uniforms, which the agent drew
      from its generator up front. One ``step`` collects a chunk of up to ``CHUNK_STEPS``
      decisions of every env, sends each group its next chunk of the same rollout at once, then
      does the bookkeeping and hands the agent the full-width steps in order while the workers
      play on; after the rollout's last chunk the agent updates, and the next rollout starts
      with the new policy. No simulator waits for the parent's acting, and the chunking (or
      where the envs live) changes nothing: in-process envs give the same run.
    """

    def __init__(
        self,
        pool: EnvPool,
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
        self.decision_period_s = pool.scenario.episode.decision_period_s
        self.decisions = 0  # decisions taken, summed over envs
        self.episodes = 0  # episodes started (the global episode numbering)
        self.slots: list[_Slot] = []
        self.obs = np.zeros((0,), np.float32)
        self.mask = np.zeros((0,), bool)
        off_policy = learn and bool(getattr(agent, "overlaps_learning", False))
        rollout = getattr(agent, "rollout_length", None) if learn and not off_policy else None
        self.rollouts = bool(rollout) and plays_rollouts(agent)
        self.staggered = off_policy and len(pool.group_envs) > 1
        if len(pool.group_envs) > 1 and not (self.staggered or self.rollouts):
            raise ValueError(
                "a pool of several groups is for training an off-policy or a rollout agent"
            )
        self.overlap = off_policy and pool.workers and not self.staggered
        self.max_decisions = max_decisions
        self._pending: Transition | None = None
        # staggered: the group whose results come next, each group's step in flight
        n_groups = len(pool.group_envs)
        self._next_group = 0
        self._in_flight: list[ActOutput | None] = [None] * n_groups
        # rollouts: the rollout's length, its sampling uniforms (n_steps, N), the decisions of it
        # done (t) and sent (chunks in flight end there), each env's episode k the next chunk
        # starts in, the policy the workers act with, and the decisions that the chunks sent
        # will have made
        self._rollout_length = int(rollout) if rollout else 0
        self._noise: np.ndarray | None = None
        self._t = 0
        self._sent_t = 0
        self._chunk_k: list[int] = []
        self._actor: NumpyActor | None = None
        self._sent_decisions = 0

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
            if self.staggered:
                for g in range(len(self.pool.group_envs)):
                    self._send(g, self._act(g))
            if self.rollouts:
                self._chunk_k = [0] * n
                self._new_rollout()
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
        in_flight, rollout = state.get("in_flight"), state.get("rollout")
        if self.rollouts != (rollout is not None):  # train() refuses such a resume up front
            raise ValueError("checkpoint and loop disagree on rollouts played in the workers")
        if self.staggered != (in_flight is not None):
            raise ValueError("checkpoint and loop disagree on staggered stepping")
        results = self.pool.replay({i: (s.seed, s.actions) for i, s in enumerate(self.slots)})
        for i, result in enumerate(results):
            assert result is not None
            obs, info = result
            self.obs[i] = obs
            self.mask[i] = info["action_mask"]
        if in_flight is not None:
            # the steps in flight at the checkpoint, sent again: the simulators are deterministic
            self._next_group = int(state["next_group"])
            for g, members in enumerate(self.pool.group_envs):
                actions = np.array([in_flight[i] for i in members], np.int64)
                self._send(g, ActOutput(actions=actions))
        if rollout is not None:
            # the rollout goes on where the checkpoint's bookkeeping ended: its chunks then in
            # flight are played again (the simulators are deterministic)
            self._noise = np.asarray(rollout["noise"], np.float64)
            self._t = self._sent_t = int(rollout["t"])
            self._chunk_k = [s.k for s in self.slots]
            self._actor = self.agent.actor()  # type: ignore[attr-defined]
            self._sent_decisions = self.decisions
            self._send_chunks()

    def state_dict(self) -> dict[str, Any]:
        """Plain data (ints, floats, lists) for a checkpoint: enough to rebuild every env."""
        state: dict[str, Any] = {
            "decisions": self.decisions,
            "episodes": self.episodes,
            "pending": None if self._pending is None else _transition_lists(self._pending),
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
        if self.staggered:
            in_flight: list[int | None] = [None] * self.pool.n_envs
            for members, out in zip(self.pool.group_envs, self._in_flight, strict=True):
                for row, i in enumerate(members):
                    in_flight[i] = None if out is None else int(out.actions[row])
            state["in_flight"] = in_flight
            state["next_group"] = self._next_group
        if self.rollouts:
            assert self._noise is not None
            state["rollout"] = {"t": self._t, "noise": self._noise.tolist()}
        return state

    def _begin_episodes(self, ks: dict[int, int]) -> None:
        """Reset the envs in ``ks`` for their k-th episode, with the seed plan's seeds."""
        self._announce(self._reset_envs(ks))

    def _reset_envs(self, ks: dict[int, int]) -> list[tuple[int, dict[str, Any]]]:
        """The simulator side of starting episodes: reset the envs in ``ks`` and give them new
        slots; the (env, reset info) pairs for :meth:`_announce`, which tells the hooks."""
        plan = {i: self.seeds(i, k) for i, k in ks.items()}
        numbers = {i: self.episodes + n for n, i in enumerate(plan)}
        snapshots = {
            i: counted and any(hook.keeps(numbers[i]) for hook in self.hooks)
            for i, (_, counted) in plan.items()
        }
        obs, infos = self.pool.reset({i: seed for i, (seed, _) in plan.items()}, snapshots)
        started = []
        for i, (seed, counted) in plan.items():
            info = infos[i]
            assert info is not None
            self.obs[i] = obs[i]
            self.mask[i] = info["action_mask"]
            self._new_slot(i, ks[i], seed, counted)
            started.append((i, info))
        return started

    def _new_slot(self, i: int, k: int, seed: int, counted: bool) -> None:
        """Env i began its k-th episode (reset with ``seed``): the next global episode number."""
        self.slots[i] = _Slot(
            seed=seed,
            k=k,
            episode=self.episodes,
            counted=counted,
            metrics=EpisodeMetrics(self.decision_period_s),
        )
        self.episodes += 1

    def _announce(self, started: list[tuple[int, dict[str, Any]]]) -> None:
        """The hooks hear of the episodes ``started`` (counted ones) with their reset infos."""
        roads = self.pool.roads() if self.hooks and started else []
        for i, info in started:
            if self.slots[i].counted:
                for hook in self.hooks:
                    hook.episode_start(i, self.slots[i].episode, roads[i], info)

    # --- one vector step --------------------------------------------------------------------
    def step(self) -> StepResult:
        if self.rollouts:
            return self._step_rollout()
        if self.staggered:
            return self._step_group()
        out = self.agent.act(self.obs, self.mask, explore=self.explore)
        actions = np.asarray(out.actions, np.int64)
        stats: dict[str, float] = {}
        self.pool.step_async(actions)
        if self.overlap and self._pending is not None:
            stats = self.agent.observe(self._pending)  # while the workers simulate
            self._pending = None
        next_obs, rewards, terminated, truncated, infos = self.pool.step_wait()
        next_mask = np.stack([np.asarray(info["action_mask"], bool) for info in infos])
        envs = list(range(self.pool.n_envs))
        transition = Transition(
            obs=self.obs,
            mask=self.mask,
            actions=actions,
            rewards=rewards,
            next_obs=next_obs,
            next_mask=next_mask,
            terminated=terminated,
            truncated=truncated,
            next_unsafe=_unsafe_rows(infos),
        )
        finished = self._book(envs, out, transition, infos)
        if self.learn:
            if self.overlap:
                self._pending = transition
            else:
                stats = self.agent.observe(transition)
        return StepResult(finished, stats, out)

    def _step_group(self) -> StepResult:
        """Staggered: collect one group's step, act for it and send it, then learn from it.

        Only what the group's simulators wait for comes before the send: the next observations,
        resets of ended episodes and acting. The step's bookkeeping (metrics, hooks) and
        learning follow while they simulate. Nothing here draws on the agent's random numbers
        but ``act`` and ``observe``, whose order is unchanged, so results are the same."""
        g = self._next_group
        self._next_group = (g + 1) % len(self.pool.group_envs)
        envs = self.pool.group_envs[g]
        out = self._in_flight[g]
        assert out is not None
        next_obs, rewards, terminated, truncated, infos = self.pool.step_wait(g)
        transition = Transition(
            obs=self.obs[envs],
            mask=self.mask[envs],
            actions=np.asarray(out.actions, np.int64),
            rewards=rewards,
            next_obs=next_obs,
            next_mask=np.stack([np.asarray(info["action_mask"], bool) for info in infos]),
            terminated=terminated,
            truncated=truncated,
            envs=np.asarray(envs, np.int64),
            next_unsafe=_unsafe_rows(infos),
        )
        played_in = [self.slots[i] for i in envs]
        started = self._advance(envs, transition)
        self._send(g, self._act(g))
        finished = self._record(envs, played_in, out, transition, infos, started)
        stats = self.agent.observe(transition)  # while every group simulates
        return StepResult(finished, stats, out)

    # --- rollouts played in the workers -----------------------------------------------------
    def _new_rollout(self) -> None:
        """The policy is new (or the run is): draw the rollout's uniforms, send its first chunks."""
        self._noise = self.agent.rollout_noise(self.pool.n_envs)  # type: ignore[attr-defined]
        self._t = self._sent_t = 0
        self._actor = self.agent.actor()  # type: ignore[attr-defined]
        self._sent_decisions = self.decisions
        self._send_chunks()

    def _next_chunk(self) -> tuple[int, int] | None:
        """The rollout's steps [a, b) that the next chunk plays: after those sent, up to
        ``CHUNK_STEPS``, within the rollout and the decision budget (whole steps of every env:
        a budget that is no multiple of the envs ends up to N - 1 decisions beyond it)."""
        a = self._sent_t
        steps = min(CHUNK_STEPS, self._rollout_length - a)
        if self.max_decisions is not None:
            left = self.max_decisions - self._sent_decisions
            steps = min(steps, -(-left // self.pool.n_envs))
        return (a, a + steps) if steps > 0 else None

    def _send_chunks(self, groups: Sequence[int] | None = None) -> tuple[int, int] | None:
        span = self._next_chunk()
        if span is not None:
            for g in range(len(self.pool.group_envs)) if groups is None else groups:
                self._send_chunk(g, span)
            self._mark_sent(span)
        return span

    def _send_chunk(self, g: int, span: tuple[int, int]) -> None:
        assert self._noise is not None
        a, b = span
        snapshots = bool(self.hooks)  # which episodes a hook keeps is known only here
        plans = {
            i: (self._chunk_k[i], self._noise[a:b, i], snapshots) for i in self.pool.group_envs[g]
        }
        self.pool.call_async(g, "rollout_chunk", self._actor, self.seeds, plans)

    def _mark_sent(self, span: tuple[int, int]) -> None:
        self._sent_t = span[1]
        self._sent_decisions += (span[1] - span[0]) * self.pool.n_envs

    def _step_rollout(self) -> StepResult:
        """Collect every env's chunk; each group gets its next chunk of the rollout as soon as
        its own is in; then the bookkeeping and ``observe``, in the order lockstep would have
        them. After the rollout's last chunk (the agent has updated) the next rollout starts."""
        if not self.pool.calling:
            raise RuntimeError("no chunk in flight: the decision budget is spent")
        span = self._next_chunk()
        chunks: list[Chunk] = []
        for g, members in enumerate(self.pool.group_envs):
            got = self.pool.call_wait(g)
            for i, chunk in zip(members, got, strict=True):
                self._chunk_k[i] = chunk.k
            chunks.extend(got)
            if span is not None:
                self._send_chunk(g, span)
        if span is not None:
            self._mark_sent(span)
        result = self._take_chunks(chunks)
        if self._t == self._rollout_length:
            self._new_rollout()
        return result

    def _take_chunks(self, chunks: list[Chunk]) -> StepResult:
        """The chunks of every env (env order) as the full-width steps they are: hooks,
        metrics, new episodes and the agent's ``observe``, step by step."""
        n = len(chunks)
        envs = list(range(n))
        names = ["obs", "mask", "unsafe", "actions", "probs", "rewards", "next_obs", "next_mask"]
        names += ["terminated", "truncated"]
        data = {k: np.stack([getattr(c, k) for c in chunks], axis=1) for k in names}  # (T, N..)
        finished: list[Finished] = []
        stats: dict[str, float] = {}
        out = ActOutput(actions=np.zeros(n, np.int64))
        for t in range(len(chunks[0].actions)):
            transition = Transition(
                obs=data["obs"][t],
                mask=data["mask"][t],
                actions=data["actions"][t],
                rewards=data["rewards"][t],
                next_obs=data["next_obs"][t],
                next_mask=data["next_mask"][t],
                terminated=data["terminated"][t],
                truncated=data["truncated"][t],
                unsafe=data["unsafe"][t],
            )
            out = ActOutput(actions=data["actions"][t], extras={"probs": data["probs"][t]})
            played_in = list(self.slots)
            self.decisions += n
            started = []
            for i, chunk in enumerate(chunks):
                if t in chunk.resets:
                    seed, counted, info = chunk.resets[t]
                    self._new_slot(i, self.slots[i].k + 1, seed, counted)
                    started.append((i, info))
            infos = [chunk.infos[t] for chunk in chunks]
            finished += self._record(envs, played_in, out, transition, infos, started)
            stats = self.agent.observe(transition) or stats
            self._t += 1
        for i, chunk in enumerate(chunks):
            self.obs[i], self.mask[i] = chunk.end_obs, chunk.end_mask
        return StepResult(finished, stats, out)

    def _act(self, g: int) -> ActOutput:
        envs = self.pool.group_envs[g]
        return self.agent.act(self.obs[envs], self.mask[envs], explore=self.explore)

    def _send(self, g: int, out: ActOutput) -> None:
        self._in_flight[g] = out
        self.pool.step_async(np.asarray(out.actions, np.int64), g)

    def _book(
        self, envs: list[int], out: ActOutput, t: Transition, infos: list[dict[str, Any]]
    ) -> list[Finished]:
        """Everything that follows the step ``t`` of ``envs``: next observations, resets of
        ended episodes, metrics and hooks."""
        played_in = [self.slots[i] for i in envs]
        started = self._advance(envs, t)
        return self._record(envs, played_in, out, t, infos, started)

    def _advance(self, envs: list[int], t: Transition) -> list[tuple[int, dict[str, Any]]]:
        """What the next ``act`` for ``envs`` needs after their step ``t``: the next
        observations, and ended episodes reset. The new episodes' reset infos, for
        :meth:`_record`."""
        self.decisions += len(envs)
        if len(envs) == self.pool.n_envs:
            self.obs = t.next_obs.astype(np.float32, copy=True)
            self.mask = t.next_mask.copy()
        else:
            self.obs[envs] = t.next_obs
            self.mask[envs] = t.next_mask
        done = np.asarray(t.terminated) | np.asarray(t.truncated)
        ended = {i: self.slots[i].k + 1 for row, i in enumerate(envs) if done[row]}
        return self._reset_envs(ended) if ended else []

    def _record(
        self,
        envs: list[int],
        played_in: list[_Slot],
        out: ActOutput,
        t: Transition,
        infos: list[dict[str, Any]],
        started: list[tuple[int, dict[str, Any]]],
    ) -> list[Finished]:
        """Metrics and hooks of the step ``t`` of ``envs``, played in the episodes
        ``played_in`` (which :meth:`_advance` may have replaced since); then the hooks hear
        of the episodes ``started``. Ended episodes are summarised."""
        finished: list[Finished] = []
        for row, i in enumerate(envs):
            slot = played_in[row]
            action, reward = int(t.actions[row]), float(t.rewards[row])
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
        self._announce(started)
        return finished

    def close_hooks(self) -> None:
        for hook in self.hooks:
            hook.close()


def _unsafe_rows(infos: list[dict[str, Any]]) -> np.ndarray | None:
    """The shield's ``unsafe_mask`` of each env's step info as (B, A); None without a shield."""
    if "unsafe_mask" not in infos[0]:
        return None
    return np.stack([np.asarray(info["unsafe_mask"], bool) for info in infos])


def _transition_lists(t: Transition) -> dict[str, Any]:
    return {k: v.tolist() for k, v in t._asdict().items() if v is not None}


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
        "envs": np.int64,
        "next_unsafe": bool,
        "unsafe": bool,
    }
    return Transition(**{k: np.asarray(v, dtypes[k]) for k, v in data.items()})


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
