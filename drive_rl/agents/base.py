"""What the one training loop needs from an agent: act on a batch, learn from a batch.

Every agent sees arrays only. ``B`` is the number of environments stepped together.
The loop calls, per vector step::

    out = agent.act(obs, mask, explore=True)             # (B, D), (B, 5) -> ActOutput
    ... envs step with out.actions ...
    stats = agent.observe(Transition(...))                # learning happens in here
and ``state_dict()`` / ``load_state_dict()`` for checkpoints that resume exactly (networks,
optimizers, counters, schedules, buffers, RNG states of the agent's own generators).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, NamedTuple, Protocol

import numpy as np


class Transition(NamedTuple):
    """One vector step. ``next_obs`` is the true next observation: at an episode's end it is the
    final observation (not the reset one), so truncation can bootstrap from it."""

    obs: np.ndarray  # (B, D) float32
    mask: np.ndarray  # (B, A) bool: maneuvers available at obs
    actions: np.ndarray  # (B,) int64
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
    actions: np.ndarray  # (B,) int64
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
