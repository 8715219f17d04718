"""The Stable-Baselines3 peer's hyperparameters, derived from ours so that "the same
hyperparameters" cannot drift: ``drive-rl benchmark``'s sb3-dqn entry, tools/bench_dqn.py,
tools/bench_ppo.py and tools/bench_train.py build SB3's DQN and PPO from these keyword arguments.
(SB3 keeps its own exploration schedule, 1.0 -> 0.05 over 10 % of the budget, and draws no
availability mask.) Beside them, highway-env's documented PPO example as it is written, for the
peer users run today on raw ``highway-fast-v0``. No SB3 import here."""

from __future__ import annotations

from typing import Any

from drive_rl.agents.actor_critic import PPOConfig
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


def sb3_ppo_kwargs(config: PPOConfig) -> dict[str, Any]:
    """``stable_baselines3.PPO`` keyword arguments of ``config`` (e.g. presets/ppo.toml resolved
    for the scenario): the same networks, rollout per env, minibatch, epochs, step size,
    discount, GAE, clipping, loss weights and gradient clip. Not carried over: a decaying step
    size (``lr_decay_decisions``; SB3 takes a callable), value clipping, target KL, the shield
    loss. Our value loss is 0.5 * MSE and SB3's is MSE, so SB3's ``vf_coef`` is half ours."""
    return {
        "policy_kwargs": {"net_arch": {"pi": list(config.hidden), "vf": list(config.hidden)}},
        "learning_rate": config.lr,
        "n_steps": config.n_steps,
        "batch_size": config.minibatch_size,
        "n_epochs": config.n_epochs,
        "gamma": config.gamma,
        "gae_lambda": config.gae_lambda,
        "clip_range": config.clip_range,
        "ent_coef": config.entropy_coef,
        "vf_coef": config.value_coef / 2,
        "max_grad_norm": config.max_grad_norm,
        "normalize_advantage": config.normalize_advantages,
    }


def highway_env_docs_ppo_kwargs(n_envs: int) -> dict[str, Any]:
    """highway-env's documented PPO example for ``highway-fast-v0`` (its
    ``scripts/sb3_highway_ppo.py``) as written, with its ``n_cpu`` envs as ``n_envs``: a rollout
    of 64 * 12 decisions over all envs, SB3's defaults for everything it does not set."""
    batch_size = 64
    return {
        "policy_kwargs": {"net_arch": {"pi": [256, 256], "vf": [256, 256]}},
        "n_steps": batch_size * 12 // n_envs,
        "batch_size": batch_size,
        "n_epochs": 10,
        "learning_rate": 5e-4,
        "gamma": 0.8,
    }
