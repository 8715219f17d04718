"""The Stable-Baselines3 peer's hyperparameters, derived from ours so that "the same
hyperparameters" cannot drift: ``drive-rl benchmark``'s sb3-dqn entry and tools/bench_dqn.py
build SB3's DQN from these keyword arguments. (SB3 keeps its own exploration schedule, 1.0 ->
0.05 over 10 % of the budget, and draws no availability mask.) No SB3 import here."""

from __future__ import annotations

from typing import Any

from drive_rl.agents.dqn import DQNConfig


def sb3_dqn_kwargs(config: DQNConfig | None = None) -> dict[str, Any]:
    """``stable_baselines3.DQN`` keyword arguments of ``config`` (default: ``DQNConfig()``, the
    highway-env documentation's settings, as presets/dqn.toml)."""
    c = config or DQNConfig()
    return {
        "policy_kwargs": {"net_arch": list(c.hidden)},
        "learning_rate": c.lr,
        "buffer_size": c.buffer_size,
        "learning_starts": c.learning_starts,
        "batch_size": c.batch_size,
        "gamma": c.gamma,
        "train_freq": c.train_every,
        "gradient_steps": c.gradient_steps,
        "target_update_interval": c.target_update_every,
    }
