"""One environment as it lives in a pool, in a worker process or in-process.

``WorkerEnv`` wraps a ``DrivingEnv`` with what the pool calls on it by name: its index (so one
call can address one env), a replay of an episode's actions (exact resume), the worker's part
of a rollout (:func:`play_chunk`, for ``rollouts.WorkerRollouts``), its road geometry.
``make_env`` builds one; it is what worker processes unpickle.

No torch here: the workers import this module, and they need only the env (and the numpy actor).
"""

from __future__ import annotations

import os
import pickle
import signal
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

import gymnasium as gym
import numpy as np

from drive_rl.agents.actor import sample_inverse_cdf
from drive_rl.agents.base import Action
from drive_rl.config import Scenario
from drive_rl.errors import UserError
from drive_rl.types import RoadGeometry

if TYPE_CHECKING:
    from drive_rl.agents.actor import NumpyActor
    from drive_rl.training.seeds import SeedPlan


class WorkerEnv(gym.Wrapper):
    """A DrivingEnv that knows its index in the pool, so ``call`` can address one env."""

    def __init__(self, env: gym.Env, index: int) -> None:
        super().__init__(env)
        self.index = index
        # after the last reset or step: the observation, the action mask, the shield's unsafe mask
        self.last_obs: Any = None
        self.last_mask = np.zeros(0, bool)
        self.last_unsafe: np.ndarray | None = None

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[Any, dict]:
        # The pool sends every env the same options; this env's entry of "info_snapshots".
        options = dict(options or {})
        wanted = options.pop("info_snapshots", None)
        if wanted is not None:
            options["info_snapshot"] = bool(wanted[self.index])
        obs, info = self.env.reset(seed=seed, options=options)
        self._keep(obs, info)
        return obs, info

    def step(self, action: Any) -> tuple[Any, float, bool, bool, dict]:
        if isinstance(action, PlannedStep):  # the pool's step with the reset that may follow it
            return self._planned_step(action)
        obs, reward, terminated, truncated, info = self.env.step(action)
        self._keep(obs, info)
        return obs, float(reward), terminated, truncated, info

    def _planned_step(self, plan: PlannedStep) -> tuple[Any, float, bool, bool, dict]:
        """The step, and where it ends the episode the next one's reset at once (with the
        plan's seed): its (observation, info) travel in the step info under
        :data:`RESET_KEY`, and the pool serves the loop's reset from them."""
        if plan.info_snapshot is not None:  # an episode this worker reset ahead of the loop
            self.env.unwrapped._info_snapshot = plan.info_snapshot  # type: ignore[attr-defined]
        obs, reward, terminated, truncated, info = self.step(plan.action)
        if (terminated or truncated) and plan.reset_seed is not None:
            # its step infos' snapshots: as the loop then wants them (the next step's plan)
            reset = self.reset(seed=plan.reset_seed, options={"info_snapshot": False})
            info = {**info, RESET_KEY: (plan.reset_seed, *reset)}
        return obs, reward, terminated, truncated, info

    def _keep(self, obs: Any, info: dict[str, Any]) -> None:
        self.last_obs, self.last_mask = obs, info["action_mask"]
        self.last_unsafe = info.get("unsafe_mask")

    def replay_episode(self, plans: dict[int, tuple[int, list[Action]]]) -> tuple[Any, dict] | None:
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
        self, actor: NumpyActor, seeds: SeedPlan, plans: dict[int, ChunkPlan]
    ) -> Chunk | None:
        """This env's part of a rollout chunk, played here (``rollouts.play_chunk``)."""
        if self.index not in plans:
            return None
        return play_chunk(self, actor, seeds, plans[self.index])

    def road_geometry(self) -> RoadGeometry:
        return self.env.unwrapped.road()  # type: ignore[attr-defined]


RESET_KEY = "drive_rl.reset"
"""The step-info key of the reset a :class:`PlannedStep` did after ending its episode: (seed,
observation, reset info). The pool takes it out before anything else sees the info."""


@dataclass(frozen=True)
class PlannedStep:
    """What the pool sends a worker env for a step instead of the bare action (``LocalPool``,
    for the staggered schedule): the action; the seed to reset with at once should the step end
    the episode (None: no reset here), so the reset simulates while the loop serves the other
    groups instead of the loop waiting for it; whether this episode's step infos carry their
    snapshot, for an episode the worker reset ahead (None: as it is). The reset is without the
    snapshot wish; on maps, a kept episode's reset is asked for again (its reset info carries
    the map's road only with the wish)."""

    action: Any
    reset_seed: int | None = None
    info_snapshot: bool | None = None


class SpacesOnly(gym.Env):
    """What gymnasium's AsyncVectorEnv builds in the parent only to read the spaces from; the
    workers then check that their envs' spaces equal these."""

    metadata: dict[str, Any] = {"render_modes": []}  # noqa: RUF012

    def __init__(self, scenario: Scenario) -> None:
        from drive_rl.env.driving_env import env_spaces

        self.observation_space, self.action_space = env_spaces(scenario)


class FailedStart(SpacesOnly):
    """A worker's env whose construction was refused with a UserError. Raised at construction,
    outside gymnasium's worker loop, the error would kill the worker with a traceback and leave
    the parent a broken pipe; kept here, it is raised on first use, and the pool re-raises it in
    the parent as the one line it is (``errors.quiet_user_errors``)."""

    def __init__(self, scenario: Scenario, error: UserError) -> None:
        super().__init__(scenario)
        self.error = error

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None) -> Any:
        raise self.error

    def step(self, action: Any) -> Any:
        raise self.error

    def __getattr__(self, name: str) -> Any:  # a pool's call by name: replay_episode ...
        if name.startswith("_"):
            raise AttributeError(name)
        raise self.error


def make_env(
    scenario: Scenario,
    index: int,
    ego_driver: str = "policy",
    pool_pid: int | None = None,
    niceness: int = 0,
) -> gym.Env:
    """One environment of a pool (module level, so worker processes can unpickle it).
    ``pool_pid``: the process creating a worker pool; called there, only the spaces are built
    (no simulator in the parent, no highway-env or libsumo import there). ``niceness``: added
    to a worker process's nice value (``LocalPool``'s ``worker_niceness``)."""
    import multiprocessing

    if pool_pid == os.getpid():
        return SpacesOnly(scenario)

    from drive_rl.env.driving_env import DrivingEnv

    if multiprocessing.parent_process() is not None:
        # A worker: Ctrl-C in a terminal reaches the whole process group, but only the parent
        # may decide when to stop (it finishes the step, checkpoints, then closes us).
        signal.signal(signal.SIGINT, signal.SIG_IGN)
        signal.signal(signal.SIGTERM, signal.SIG_IGN)
        if niceness:
            os.nice(niceness)

    try:
        env = DrivingEnv(scenario, ego_driver=ego_driver)
    except UserError as error:
        if multiprocessing.parent_process() is None:
            raise  # in-process: it reaches the CLI as it is
        return FailedStart(scenario, error)
    return WorkerEnv(env, index)


def quiet_worker(*args: Any) -> None:
    """gymnasium's env worker (``AsyncVectorEnv(worker=...)``), silent once its trainer is gone.

    When the trainer dies (SIGKILL, a crash), the worker's pipe breaks: gymnasium's worker then
    tries to report that on the same broken pipe and prints two tracebacks of it (a
    ``ConnectionResetError`` inside a ``BrokenPipeError``) under the trainer's last line. Nobody
    is left to read a report: the worker just ends (its env was closed by gymnasium's
    ``finally``)."""
    from gymnasium.vector.async_vector_env import _async_worker

    index, env_fn, pipe, parent_pipe, shared_memory, error_queue, *rest = args
    errors: Any = PicklableErrors(error_queue)  # the worker only puts to it
    try:
        _async_worker(index, env_fn, pipe, parent_pipe, shared_memory, errors, *rest)
    except (EOFError, ConnectionError):
        os._exit(0)


class WorkerError(RuntimeError):
    """An env worker's error that could not be sent back as it was (its type and message)."""


class PicklableErrors:
    """A worker's error queue (gymnasium's ``error_queue``), but an error that cannot be
    pickled is put as a :class:`WorkerError` with its type's name and its message.

    libsumo's exceptions hold a SWIG pointer (``FatalTraCIError``, ``TraCIException``): the
    queue's feeder thread failed to pickle them, printed that in the worker, and the trainer,
    told by the pipe that the step failed, waited on the queue for a report that never came
    (until the pool's step limit, 300 s)."""

    def __init__(self, queue: Any) -> None:
        self._queue = queue

    def put(self, item: tuple[int, type, Any, str]) -> None:
        index, kind, value, trace = item
        try:
            pickle.dumps((kind, value))
        except Exception:  # any failure to pickle: sent as text
            kind, value = WorkerError, f"{kind.__module__}.{kind.__qualname__}: {value}"
        self._queue.put((index, kind, value, trace))


@dataclass(frozen=True)
class PackedSnapshot:
    """A step info's snapshot as a worker sends it in a chunk: pickled there, unpickled by the
    parent only for the steps of an episode a hook keeps (one in ``record_every``); the rest
    cross the pipe as bytes, with no object built on either side of it for each vehicle."""

    data: bytes

    def unpack(self) -> Any:
        return pickle.loads(self.data)


ChunkPlan = tuple[int, np.ndarray, bool, bool]
"""One env's part of a chunk: (the running episode's number for that env (seed plan), the
chunk's uniforms (T,), whether step infos carry snapshots, whether they carry them packed
(:class:`PackedSnapshot`: the env lives in another process than the loop))."""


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
    infos: list[dict[str, Any]] = field(default_factory=list)  # snapshots: PackedSnapshot
    resets: dict[int, tuple[int, bool, dict[str, Any]]] = field(default_factory=dict)
    episode_of_env: int = 0
    end_obs: np.ndarray | None = None
    end_mask: np.ndarray | None = None


def play_chunk(env: WorkerEnv, actor: NumpyActor, seeds: SeedPlan, plan: ChunkPlan) -> Chunk:
    """Play ``len(uniforms)`` decisions of a rollout in ``env`` (the worker side), acting with
    ``actor``: step t samples with ``uniforms[t]``; an ended episode is reset at once with the
    seed plan's seed for this env's next episode."""
    episode_of_env, uniforms, snapshots, packed = plan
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
        if packed and "snapshot" in info:  # unpacked only where a hook keeps the episode
            info["snapshot"] = PackedSnapshot(
                pickle.dumps(info["snapshot"], pickle.HIGHEST_PROTOCOL)
            )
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
