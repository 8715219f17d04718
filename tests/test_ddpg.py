"""DDPG and TD3 (agents/ddpg.py): the update math on hand-made tensors, and training through the
one loop on the continuous action with exact resume."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch
from conftest import SHORT_SCENARIO, main_cli
from gymnasium import spaces
from test_training import _assert_same_state, _episode_lines, _settings

from drive_rl.agents.base import Transition
from drive_rl.agents.ddpg import (
    DDPG,
    TD3,
    DDPGConfig,
    TD3Config,
    smoothed_target_action,
    soft_update,
    td_target,
)
from drive_rl.training.checkpoint import load_checkpoint
from drive_rl.training.train import train

CONTINUOUS = SHORT_SCENARIO + '\n[action]\nkind = "continuous"\n'
SMALL = {"hidden": (16,), "buffer_size": 200, "batch_size": 8, "learning_starts": 10}


def test_soft_update_moves_each_target_parameter_tau_of_the_way() -> None:
    target, online = torch.nn.Linear(2, 1), torch.nn.Linear(2, 1)
    with torch.no_grad():
        target.weight[:] = torch.tensor([[1.0, -2.0]])
        target.bias[:] = 4.0
        online.weight[:] = torch.tensor([[3.0, 2.0]])
        online.bias[:] = 0.0
    soft_update(target, online, 0.25)
    assert torch.allclose(target.weight, torch.tensor([[1.5, -1.0]]))  # 0.75 t + 0.25 o
    assert torch.allclose(target.bias, torch.tensor([3.0]))
    assert torch.equal(online.weight, torch.tensor([[3.0, 2.0]]))  # the online net untouched


def test_td3_target_takes_the_smaller_critic_and_no_bootstrap_after_a_crash() -> None:
    rewards = torch.tensor([1.0, 2.0, -1.0])
    discount = torch.tensor([0.9, 0.9, 0.0])  # the third ended in a crash
    q1, q2 = torch.tensor([3.0, 5.0, 7.0]), torch.tensor([4.0, 1.0, 9.0])
    assert torch.allclose(td_target(rewards, discount, [q1, q2]), torch.tensor([3.7, 2.9, -1.0]))
    assert torch.allclose(td_target(rewards, discount, [q1]), torch.tensor([3.7, 6.5, -1.0]))


def test_target_policy_smoothing_clips_the_noise_then_the_action() -> None:
    action = torch.tensor([[0.9, -0.2], [0.0, 0.0]])
    noise = torch.tensor([[0.3, -0.8], [-0.1, 0.7]])
    smoothed = smoothed_target_action(action, noise, noise_clip=0.5)
    assert torch.allclose(smoothed, torch.tensor([[1.0, -0.7], [-0.1, 0.5]]))


def _pendulum_like(agent_cls: type, config: DDPGConfig) -> DDPG:
    obs, act = spaces.Box(-1, 1, (3,), np.float32), spaces.Box(-2, 2, (1,), np.float32)
    return agent_cls(obs, act, config, seed=0)


def _transition(rng: np.random.Generator, n: int = 4) -> Transition:
    return Transition(
        obs=rng.standard_normal((n, 3)).astype(np.float32),
        mask=np.zeros((n, 0), bool),
        actions=rng.uniform(-2, 2, (n, 1)).astype(np.float32),
        rewards=rng.standard_normal(n).astype(np.float32),
        next_obs=rng.standard_normal((n, 3)).astype(np.float32),
        next_mask=np.zeros((n, 0), bool),
        terminated=rng.random(n) < 0.1,
        truncated=np.zeros(n, bool),
    )


def test_td3_updates_the_actor_and_the_targets_every_second_critic_step() -> None:
    agent = _pendulum_like(TD3, TD3Config(**{**SMALL, "learning_starts": 1}))
    rng = np.random.default_rng(1)
    changed = []
    for step in range(1, 5):  # one decision, one critic step each
        actor = [p.clone() for p in agent.actor.parameters()]
        target = [p.clone() for p in agent.critics_target.parameters()]
        stats = agent.observe(_transition(rng, n=1))
        assert agent.updates == step and "critic_loss" in stats
        moved = any(
            not torch.equal(a, b) for a, b in zip(actor, agent.actor.parameters(), strict=True)
        )
        soft = any(
            not torch.equal(a, b)
            for a, b in zip(target, agent.critics_target.parameters(), strict=True)
        )
        assert moved == soft == ("actor_loss" in stats)
        changed.append(moved)
    assert changed == [False, True, False, True]
    assert len(agent.critics) == 2
    obs = rng.standard_normal((5, 3)).astype(np.float32)
    actions = agent.act(obs, np.zeros((5, 0), bool), explore=True).actions
    assert actions.shape == (5, 1) and actions.dtype == np.float32
    assert np.all(np.abs(actions) <= 2.0)


def test_ddpg_refuses_a_discrete_action_in_one_line() -> None:
    from drive_rl.errors import UserError

    with pytest.raises(UserError, match='kind = "continuous"'):
        DDPG(spaces.Box(-1, 1, (3,)), spaces.Discrete(5), DDPGConfig(), 0)


@pytest.mark.parametrize(
    ("agent", "config", "envs"),
    [
        ("td3", TD3Config(**SMALL), 1),
        ("ddpg", DDPGConfig(**SMALL, noise="ou"), 1),
        # staggered on worker envs: commands in flight kept and sent again (slow: workers)
        pytest.param("td3", TD3Config(**SMALL), 2, marks=pytest.mark.slow),
    ],
)
def test_resume_mid_training_is_bit_identical(
    tmp_path: Path, agent: str, config: DDPGConfig, envs: int
) -> None:
    scenario = tmp_path / "continuous.toml"
    scenario.write_text(CONTINUOUS)
    total = 24
    straight, split = tmp_path / "straight", tmp_path / "split"
    straight.mkdir()
    split.mkdir()
    settings = _settings(scenario, total, envs)
    settings = type(settings)(**{**settings.__dict__, "agent": agent})
    train(settings, config, straight, progress=False)
    ends = {line["step"] for line in _episode_lines(straight)}
    k = next(s for s in range(total // 2, total, envs) if s not in ends)
    train(type(settings)(**{**settings.__dict__, "steps": k}), config, split, progress=False)
    middle = load_checkpoint(split / "checkpoints" / "latest.pt")
    assert middle["loop"]["decisions"] == k
    assert all(slot["actions"] for slot in middle["loop"]["slots"])  # really mid-episode
    assert isinstance(middle["loop"]["slots"][0]["actions"][0], list)  # commands, not maneuvers
    train(settings, config, split, resume=middle, progress=False)
    a = load_checkpoint(straight / "checkpoints" / "latest.pt")
    b = load_checkpoint(split / "checkpoints" / "latest.pt")
    assert a["agent_state"]["counters"]["updates"] > 0  # it learned before and after the stop
    _assert_same_state(a["agent_state"], b["agent_state"], "agent")
    _assert_same_state(a["loop"], b["loop"], "loop")
    assert _episode_lines(straight) == _episode_lines(split)


def test_td3_trains_and_evaluates_from_the_cli(tmp_path: Path) -> None:
    scenario = tmp_path / "continuous.toml"
    scenario.write_text(CONTINUOUS)
    run_dir = tmp_path / "run"
    done = main_cli(
        "train", "--scenario", str(scenario), "--agent", "td3", "--steps", "12", "--seed", "1",
        "--eval-every", "0", "--eval-episodes", "1", "--record-every", "0",
        "--out", str(run_dir), "--no-progress",
        "--set", "hidden=[16]", "--set", "buffer_size=100", "--set", "batch_size=8",
        "--set", "learning_starts=5",
    )  # fmt: skip
    assert done.returncode == 0, done.stderr
    done = main_cli("eval", str(run_dir), "--episodes", "2")
    assert done.returncode == 0, done.stderr
    assert "collision rate" in done.stdout


def test_a_benchmark_suite_of_td3_on_the_continuous_action_runs(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    from drive_rl.commands import benchmark

    scenario = tmp_path / "continuous.toml"
    scenario.write_text(CONTINUOUS)
    suite = tmp_path / "benchmarks.toml"
    suite.write_text(
        f'[tiny]\ndescription = "t"\nscenario = "{scenario}"\nseeds = [0]\neval_episodes = 2\n'
        'eval_seed = 20000\nbaselines = []\n\n[[tiny.agents]]\nagent = "td3"\nsteps = 8\n'
        'set = ["hidden=[16]", "buffer_size=100", "batch_size=8", "learning_starts=4"]\n'
    )
    monkeypatch.setattr(benchmark, "BENCHMARKS", suite)
    done = main_cli("benchmark", "tiny", "--out", str(tmp_path / "bench"), "--envs", "1")
    assert done.returncode == 0, done.stderr
    assert "td3" in done.stdout
