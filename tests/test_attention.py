"""The ego-attention body (``network = "ego_attention"``) for DQN, A2C and PPO.

Real highway-env observations, the real agents. What must hold: the output is the same for any
order of the other vehicles' rows and whatever an absent row holds (the MLP's is not: the test
could fail); the numpy copy the workers act with is the torch policy; a PPO run with it in the
workers resumes bit for bit; an observation without vehicle rows is refused in one line.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch
from conftest import assert_same_run
from test_rollouts import _settings  # the same small PPO run settings

from drive_rl.agents.actor_critic import A2C, PPO, A2CConfig, PPOConfig
from drive_rl.agents.dqn import DQN, DQNConfig
from drive_rl.env.driving_env import DrivingEnv, env_spaces
from drive_rl.errors import UserError
from drive_rl.traffic.scenario import load_scenario
from drive_rl.training.checkpoint import load_checkpoint
from drive_rl.training.train import train


@pytest.fixture(scope="module")
def highway_obs() -> tuple[np.ndarray, np.ndarray, object]:
    """Observations of real highway-env episodes: (M, D) and their masks (M, 5); the space."""
    env = DrivingEnv("highway")
    obs, masks = [], []
    try:
        for seed in (0, 1):
            o, info = env.reset(seed=seed)
            for t in range(4):
                obs.append(o)
                masks.append(info["action_mask"])
                o, _, terminated, truncated, info = env.step(1 if t % 2 else 3)
                if terminated or truncated:
                    break
    finally:
        env.close()
    return np.stack(obs), np.stack(masks), env.observation_space


def _outputs(agent: object, obs: np.ndarray) -> np.ndarray:
    """Everything the agent computes from ``obs``: Q-values, or log-probs and values."""
    x = torch.as_tensor(obs)
    with torch.no_grad():
        if isinstance(agent, DQN):
            return agent.q(x).numpy()
        assert isinstance(agent, A2C | PPO)
        mask = torch.ones(len(obs), 5, dtype=torch.bool)
        log_probs, values = agent.net(x, mask)
        return np.concatenate([log_probs.numpy(), values.numpy()[:, None]], axis=1)


def _agents(space: object, network: str) -> list[object]:
    action = env_spaces(load_scenario("highway"))[1]
    return [
        DQN(space, action, DQNConfig(network=network, buffer_size=100), 0),  # type: ignore[arg-type]
        PPO(space, action, PPOConfig(network=network), 0),  # type: ignore[arg-type]
        A2C(space, action, A2CConfig(network=network), 0),  # type: ignore[arg-type]
    ]


def _rows(obs: np.ndarray, space: object) -> np.ndarray:
    r = space.vehicle_rows  # type: ignore[attr-defined]
    return obs[:, r.start : r.stop].reshape(len(obs), r.count, r.features)  # a view


def test_the_same_output_for_any_order_of_the_other_vehicles(highway_obs) -> None:  # type: ignore[no-untyped-def]
    obs, _, space = highway_obs
    assert _rows(obs, space)[:, :, 0].sum(1).min() >= 3  # most rows present on this highway
    rng = np.random.default_rng(0)
    shuffled = obs.copy()
    for i in range(len(obs)):
        _rows(shuffled, space)[i] = _rows(obs, space)[i][rng.permutation(5)]
    assert not np.array_equal(shuffled, obs)
    for agent in _agents(space, "ego_attention"):
        np.testing.assert_allclose(_outputs(agent, shuffled), _outputs(agent, obs), atol=1e-6)
    # the MLP over the same vector depends on the order: what the attention body mends
    for agent in _agents(space, "mlp"):
        assert np.abs(_outputs(agent, shuffled) - _outputs(agent, obs)).max() > 1e-4


def test_absent_vehicles_do_not_matter(highway_obs) -> None:  # type: ignore[no-untyped-def]
    obs, _, space = highway_obs
    fewer = obs.copy()
    _rows(fewer, space)[:, 2:] = 0.0  # vehicles 3 to 5 gone: absent rows read all zero
    garbage = fewer.copy()
    _rows(garbage, space)[:, 2:, 1:] = np.random.default_rng(1).uniform(-1, 1, (len(obs), 3, 6))
    for agent in _agents(space, "ego_attention"):
        assert np.array_equal(_outputs(agent, garbage), _outputs(agent, fewer))
        assert not np.allclose(_outputs(agent, fewer), _outputs(agent, obs))  # presence counts


def test_the_numpy_attention_actor_is_the_torch_policy(highway_obs) -> None:  # type: ignore[no-untyped-def]
    obs, masks, space = highway_obs
    obs = obs.copy()
    agent = PPO(
        space, env_spaces(load_scenario("highway"))[1], PPOConfig(network="ego_attention"), 0
    )
    with torch.no_grad():  # a policy far from uniform, so differences would show
        agent.net.policy[1].weight.mul_(300)
    _rows(obs, space)[::2, 4, 0] = 0.0  # some rows absent
    actor = agent.actor()
    with torch.no_grad():
        torch_probs = agent.net.log_probs(torch.as_tensor(obs), torch.as_tensor(masks)).exp()
    numpy_probs = np.stack([actor.probs(o, m) for o, m in zip(obs, masks, strict=True)])
    assert numpy_probs.std() > 0.1
    np.testing.assert_allclose(numpy_probs, torch_probs.numpy(), atol=1e-5)
    assert (numpy_probs[~masks] == 0).all()


def test_a_ppo_run_with_attention_in_the_workers_resumes_bit_for_bit(
    short_scenario: Path, tmp_path: Path
) -> None:
    config = PPOConfig(network="ego_attention", n_steps=8, n_epochs=2, minibatch_size=8)

    straight, split = tmp_path / "straight", tmp_path / "split"
    straight.mkdir()
    split.mkdir()
    train(_settings(short_scenario, "ppo", 26), config, straight, progress=False)
    # stopped 5 steps into the first rollout of 8 steps x 2 envs
    train(_settings(short_scenario, "ppo", 10), config, split, progress=False)
    middle = load_checkpoint(split / "checkpoints" / "latest.pt")
    assert middle["agent_config"]["network"] == "ego_attention"
    train(_settings(short_scenario, "ppo", 26), config, split, resume=middle, progress=False)
    assert_same_run(straight, split)


def test_attention_without_vehicle_rows_is_refused_naming_the_key() -> None:
    scenario = load_scenario("highway-ttc")  # the tabular agents' finite state: no rows
    space, action = env_spaces(scenario)
    with pytest.raises(UserError, match="network = 'ego_attention'") as error:
        DQN(space, action, DQNConfig(network="ego_attention"), 0)
    assert "\n" not in str(error.value)
    with pytest.raises(UserError, match="network"):
        PPOConfig(network="transformer")
