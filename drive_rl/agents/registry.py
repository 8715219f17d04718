"""The one list of agent and baseline names; the CLI reads its choices from here.

Agent names map to (config dataclass, agent class), baselines to their class; both are imported
lazily (importing this module stays cheap). Every agent class is built as
``Agent(observation_space, action_space, config, seed)``. A new agent is one entry below.
"""

from __future__ import annotations

import importlib
from typing import Any

from drive_rl.errors import UserError

# name -> (module, config class, agent class)
_AGENTS: dict[str, tuple[str, str, str]] = {
    "dqn": ("drive_rl.agents.dqn", "DQNConfig", "DQN"),
    "a2c": ("drive_rl.agents.actor_critic", "A2CConfig", "A2C"),
    "ppo": ("drive_rl.agents.actor_critic", "PPOConfig", "PPO"),
    "reinforce": ("drive_rl.agents.actor_critic", "ReinforceConfig", "Reinforce"),
    "q-learning": ("drive_rl.agents.tabular", "QLearningConfig", "QLearning"),
    "sarsa": ("drive_rl.agents.tabular", "SarsaConfig", "Sarsa"),
    "value-iteration": ("drive_rl.agents.value_iteration", "ModelBasedConfig", "ValueIteration"),
    "policy-iteration": ("drive_rl.agents.value_iteration", "ModelBasedConfig", "PolicyIteration"),
    "a3c": ("drive_rl.agents.a3c", "A3CConfig", "A3C"),
    "ddpg": ("drive_rl.agents.ddpg", "DDPGConfig", "DDPG"),
    "td3": ("drive_rl.agents.ddpg", "TD3Config", "TD3"),
}

AGENT_NAMES = tuple(_AGENTS)

# name -> class in drive_rl/agents/baselines.py (a rule-based policy: no config, nothing learned)
_BASELINES: dict[str, str] = {
    "random": "RandomPolicy",
    "idle": "Idle",
    "slower": "Slower",
    "rule": "Rule",
}

BASELINE_NAMES = tuple(_BASELINES)


def get_baseline(name: str) -> Any:
    """The baseline policy class for a name; an unknown name is a UserError."""
    if name not in _BASELINES:
        raise UserError(f"unknown baseline {name!r} (known: {', '.join(_BASELINES)})")
    from drive_rl.agents import baselines

    return getattr(baselines, _BASELINES[name])


def ego_driver_for(policy: str) -> str:
    """Who drives the ego for a policy: ``simulator`` for the ``rule`` baseline, else
    ``policy`` (a baseline class's ``ego_driver``)."""
    if policy not in BASELINE_NAMES:
        return "policy"
    return str(getattr(get_baseline(policy), "ego_driver", "policy"))


def get_agent(name: str) -> tuple[type, Any]:
    """``(ConfigDataclass, AgentClass)`` for an agent name; an unknown name is a UserError."""
    if name not in _AGENTS:
        raise UserError(f"unknown agent {name!r} (known: {', '.join(_AGENTS)})")
    module_name, config_name, class_name = _AGENTS[name]
    try:
        module = importlib.import_module(module_name)
    except ModuleNotFoundError as error:
        if error.name != module_name:
            raise
        raise UserError(
            f"agent {name!r} is not available in this install ({module_name} is missing)"
        ) from None
    return getattr(module, config_name), getattr(module, class_name)
