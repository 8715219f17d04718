"""What the one training loop needs from an agent: act on a batch, learn from a batch.

Every agent sees arrays only. ``B`` is the number of environments stepped together.
The loop calls, per vector step::

    out = agent.act(obs, mask, explore=True)             # (B, D), (B, 5) -> ActOutput
    ... envs step with out.actions ...
    stats = agent.observe(Transition(...))                # learning happens in here
and ``state_dict()`` / ``load_state_dict()`` for checkpoints that resume exactly (networks,
optimizers, counters, schedules, buffers, RNG states of the agent's own generators).

Two kinds of agent change how the loop plays the envs (``training/loop.choose_schedule``), and
say so by the protocols below, checked with ``isinstance`` (on an agent or its class: their
members are class attributes): an :class:`OffPolicyAgent` (DQN, tabular, model-based) may be
handed step t while it acts on step t+1; a :class:`RolloutAgent` (A2C, PPO) has its rollouts
played in the env workers by a numpy copy of its policy.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field, fields
from typing import TYPE_CHECKING, Any, NamedTuple, Protocol, runtime_checkable

import numpy as np

from drive_rl.errors import UserError

if TYPE_CHECKING:
    from drive_rl.agents.actor import NumpyActor


SAVED_IF_SET = {"saved_if_set": True}
"""Field metadata of an agent key added after runs were recorded: :func:`config_dict` leaves it
out while it holds its default (off), so the checkpoints and ``config.toml`` of every run
without it stay byte for byte what they were (the schedule fingerprints,
``tools/schedule_fingerprint.py``); reading them back gives the default again."""


def config_dict(config: Any) -> dict[str, Any]:
    """``dataclasses.asdict(config)`` without the :data:`SAVED_IF_SET` keys at their default."""
    values = asdict(config)
    for f in fields(config):
        if f.metadata.get("saved_if_set") and values[f.name] == f.default:
            del values[f.name]
    return values


def earlier_checkpoint(what: str) -> UserError:
    """The one-line refusal of a checkpoint an earlier drive-rl wrote (``what`` it lacks):
    drive-rl keeps no branches for old checkpoint formats."""
    return UserError(
        f"the checkpoint was written by an earlier drive-rl ({what}): "
        "it loads only with the drive-rl that wrote it"
    )


Action = int | list[float]
"""One env's action as plain data (checkpoints, replays, hooks): a maneuver's index for a
discrete action space, the command's components for a continuous (``Box``) one."""


def as_actions(actions: Any) -> np.ndarray:
    """A batch of actions as the loop passes them: (B,) int64 maneuvers, or (B, K) float32
    commands for a continuous action space (floats stay floats, whatever their container)."""
    array = np.asarray(actions)
    return array.astype(np.float32) if array.dtype.kind == "f" else array.astype(np.int64)


def plain_action(action: Any) -> Action:
    """One env's action (a row of :func:`as_actions`) as plain data; float32 values survive
    the round trip through Python floats exactly, so a replay steps the same commands."""
    array = np.asarray(action)
    if array.dtype.kind == "f":
        return [float(v) for v in array.reshape(-1)]
    return int(array)


def mask_width(action_space: Any) -> int:
    """Columns of the availability mask: one per maneuver of a discrete space; none for a
    continuous one (its env keeps the command within what is available)."""
    from gymnasium import spaces

    return int(action_space.n) if isinstance(action_space, spaces.Discrete) else 0


class Transition(NamedTuple):
    """One vector step. ``next_obs`` is the true next observation: at an episode's end it is the
    final observation (not the reset one), so truncation can bootstrap from it."""

    obs: np.ndarray  # (B, D) float32
    mask: np.ndarray  # (B, A) bool: maneuvers available at obs ((B, 0) for a Box action)
    actions: np.ndarray  # (B,) int64, or (B, K) float32 for a Box action (``as_actions``)
    rewards: np.ndarray  # (B,) float32
    next_obs: np.ndarray  # (B, D) float32
    next_mask: np.ndarray  # (B, A) bool: maneuvers available at next_obs
    terminated: np.ndarray  # (B,) bool: crash / off-road / route end: no bootstrap
    truncated: np.ndarray  # (B,) bool: time limit: bootstrap from next_obs
    envs: np.ndarray | None = None
    """(B,) int64: the pool index of each row's env, where a step holds only some of the envs
    (the loop's staggered schedule); None: rows are envs 0..B-1."""
    next_unsafe: np.ndarray | None = None
    """(B, A) bool: the available maneuvers at next_obs that a safety shield judged unsafe
    (whether or not it masks them); None: the scenario has no shield."""
    unsafe: np.ndarray | None = None
    """(B, A) bool: the same at obs, where the loop knows it (rollouts played in the workers;
    all False without a shield); None: not given."""


@dataclass
class ActOutput:
    actions: np.ndarray  # (B,) int64, or (B, K) float32 for a Box action
    extras: dict[str, np.ndarray] = field(default_factory=dict)
    """What the recording shows: ``q_values`` (B, A) for DQN, ``probs`` (B, A) for actor-critic."""


class Agent(Protocol):
    name: str

    def act(self, obs: np.ndarray, mask: np.ndarray, *, explore: bool) -> ActOutput: ...

    def observe(self, transition: Transition) -> dict[str, float]:
        """Store the step and learn when due; the returned numbers go to the training log."""
        ...

    def state_dict(self) -> dict[str, Any]: ...

    def load_state_dict(self, state: dict[str, Any]) -> None: ...


@runtime_checkable
class OffPolicyAgent(Agent, Protocol):
    """Learns from stored steps of any earlier policy (a replay buffer, counts): acting with a
    network one or two updates behind costs it nothing, so the loop may learn from step t while
    the envs simulate step t+1 (overlapped) or serve groups of envs in turn (staggered)."""

    overlaps_learning: bool
    """True: the class attribute that declares the kind."""


@runtime_checkable
class EpisodeSeededAgent(Agent, Protocol):
    """Draws its acting randomness per episode from that episode's reset seed (the random
    baseline): the loop tells it, env by env, each episode's seed as the episode begins, so an
    episode plays the same for its seed however many episodes ran before it."""

    def episode_start(self, env: int, seed: int) -> None: ...


@runtime_checkable
class AsynchronousAgent(Agent, Protocol):
    """Trained by actor-learner processes of its own (A3C, ``training/a3c.py``), not the loop."""

    asynchronous: bool
    """True: the class attribute that declares the kind."""


@runtime_checkable
class RolloutAgent(Agent, Protocol):
    """Learns from whole rollouts of its current policy, which it hands out as numpy arrays: the
    env workers play each rollout with it and the rollout's uniforms (``agents/actor.py``)."""

    @property
    def rollout_length(self) -> int:
        """Vector steps per update: the policy is the same for that many steps."""
        ...

    def actor(self) -> NumpyActor:
        """The policy now, for the workers to act with during the next rollout."""
        ...

    def rollout_noise(self, n_envs: int) -> np.ndarray:
        """The next rollout's sampling uniforms, (rollout_length, n_envs) in [0, 1)."""
        ...


def replay_checks(config: Any) -> dict[str, tuple[bool, str]]:
    """The ranges of an off-policy agent's replay keys (DQN, DDPG / TD3), for ``check_ranges``."""
    return {
        "gamma": (0.0 <= config.gamma <= 1.0, "in [0, 1]"),
        "batch_size": (config.batch_size > 0, "above 0"),
        "buffer_size": (
            config.buffer_size >= config.batch_size,
            f"at least batch_size ({config.batch_size})",
        ),
        "learning_starts": (config.learning_starts >= 0, "0 or above"),
        "train_every": (config.train_every > 0, "above 0"),
        "gradient_steps": (config.gradient_steps >= 0, "0 or above"),
    }


def check_ranges(agent: str, config: Any, checks: dict[str, tuple[bool, str]]) -> None:
    """An agent configuration's ranges: per key, (its value is in range, the range in words);
    the first out of range as one line naming the value and what it must be."""
    for key, (ok, allowed) in checks.items():
        if not ok:
            raise UserError(
                f"{agent}: {key} = {getattr(config, key)!r} is out of range: must be {allowed}"
            )
