"""Baseline policies that learn nothing: the yardsticks a trained policy must beat.

- ``random``: a uniformly random available maneuver.
- ``idle``: always keep lane and speed.
- ``slower``: always slow down (safe on highway-fast-v0, ~21.0 of 30, but not a lane-change policy).
- ``rule``: the simulator's own driver drives the ego (IDM + MOBIL in highway-env, SUMO's models in
  SUMO); the env is built with ``ego_driver="simulator"`` and ignores the actions sent.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
from gymnasium import spaces

from drive_rl.agents.base import ActOutput, Transition

IDLE, SLOWER = 1, 4  # Maneuver values (agents do not import the env's types)


@dataclass(frozen=True)
class BaselineConfig:
    """Baselines have no hyperparameters."""


class _Fixed:
    """Always the same maneuver where available, else IDLE."""

    name = "fixed"
    maneuver = IDLE

    def __init__(
        self,
        observation_space: spaces.Space,
        action_space: spaces.Space,
        config: BaselineConfig | None = None,
        seed: int = 0,
    ) -> None:
        self.config = config or BaselineConfig()

    def act(self, obs: np.ndarray, mask: np.ndarray, *, explore: bool) -> ActOutput:
        b = len(obs)
        ok = mask[:, self.maneuver] if mask.size else np.ones(b, bool)
        return ActOutput(actions=np.where(ok, self.maneuver, IDLE).astype(np.int64))

    def observe(self, transition: Transition) -> dict[str, float]:
        return {}

    def state_dict(self) -> dict[str, Any]:
        return {}

    def load_state_dict(self, state: dict[str, Any]) -> None:
        pass


class Idle(_Fixed):
    name = "idle"
    maneuver = IDLE


class Slower(_Fixed):
    name = "slower"
    maneuver = SLOWER


class Rule(_Fixed):
    """The simulator drives; the action sent is ignored (the env's mask offers only IDLE)."""

    name = "rule"
    maneuver = IDLE
    ego_driver = "simulator"


class RandomPolicy(_Fixed):
    """A uniformly random available maneuver, drawn from a stream of each episode's own: the
    loop names the episode's reset seed as it begins (``EpisodeSeededAgent``), so the episode of
    seed S is the same alone (``--episodes 1 --seed S``) as inside a longer evaluation. An env
    the loop has not named draws from the stream of the policy's ``seed``."""

    name = "random"
    _STREAM = 0x52414E44  # keeps the policy's draws apart from the simulator's, seeded alike

    def __init__(
        self,
        observation_space: spaces.Space,
        action_space: spaces.Space,
        config: BaselineConfig | None = None,
        seed: int = 0,
    ) -> None:
        super().__init__(observation_space, action_space, config, seed)
        self.seed = seed
        self.rngs: dict[int, np.random.Generator] = {}  # per env: its episode's stream

    def episode_start(self, env: int, seed: int) -> None:
        self.rngs[env] = np.random.default_rng([self._STREAM, seed])

    def act(self, obs: np.ndarray, mask: np.ndarray, *, explore: bool) -> ActOutput:
        actions = np.empty(len(obs), np.int64)
        for i, row in enumerate(mask):
            if i not in self.rngs:
                self.episode_start(i, self.seed)
            available = np.flatnonzero(row) if row.any() else np.arange(row.size)
            actions[i] = available[int(self.rngs[i].random() * len(available))]
        return ActOutput(actions=actions)

    def state_dict(self) -> dict[str, Any]:
        return {"rngs": {str(env): rng.bit_generator.state for env, rng in self.rngs.items()}}

    def load_state_dict(self, state: dict[str, Any]) -> None:
        self.rngs = {}
        for env, rng_state in state["rngs"].items():
            self.rngs[int(env)] = np.random.default_rng()
            self.rngs[int(env)].bit_generator.state = rng_state
