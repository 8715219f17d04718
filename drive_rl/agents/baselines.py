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
    name = "random"

    def __init__(
        self,
        observation_space: spaces.Space,
        action_space: spaces.Space,
        config: BaselineConfig | None = None,
        seed: int = 0,
    ) -> None:
        super().__init__(observation_space, action_space, config, seed)
        self.rng = np.random.default_rng(seed)

    def act(self, obs: np.ndarray, mask: np.ndarray, *, explore: bool) -> ActOutput:
        pick = self.rng.random(len(obs))
        actions = np.empty(len(obs), np.int64)
        for i, row in enumerate(mask):
            available = np.flatnonzero(row) if row.any() else np.arange(row.size)
            actions[i] = available[int(pick[i] * len(available))]
        return ActOutput(actions=actions)

    def state_dict(self) -> dict[str, Any]:
        return {"rng": self.rng.bit_generator.state}

    def load_state_dict(self, state: dict[str, Any]) -> None:
        self.rng.bit_generator.state = state["rng"]


def ego_driver_for(policy: str) -> str:
    """Who drives the ego for a baseline: ``simulator`` for ``rule``, else ``policy``."""
    from drive_rl.agents.registry import BASELINE_NAMES, get_baseline

    if policy not in BASELINE_NAMES:
        return "policy"
    return str(getattr(get_baseline(policy), "ego_driver", "policy"))
