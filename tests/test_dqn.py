"""DQN on its own: learns a tiny task, deterministically; masks; n-step targets; checkpoints."""

from __future__ import annotations

import io
from dataclasses import replace

import gymnasium as gym
import numpy as np
import pytest
import torch

from drive_rl.agents.base import Transition, config_dict
from drive_rl.agents.dqn import DQN, DQNConfig, SumTree, masked_argmax
from drive_rl.errors import UserError

N_CONTEXTS = 4
N_ACTIONS = 5
MASKED = 4  # the tiny task never offers maneuver 4


class ContextBandit(gym.Env):
    """One-step episodes: the observation names a context; the matching action pays 1."""

    def __init__(self) -> None:
        self.observation_space = gym.spaces.Box(0.0, 1.0, (N_CONTEXTS,), np.float32)
        self.action_space = gym.spaces.Discrete(N_ACTIONS)
        self.context = 0

    def reset(self, *, seed=None, options=None):  # type: ignore[no-untyped-def]
        super().reset(seed=seed)
        self.context = int(self.np_random.integers(N_CONTEXTS))
        return self._obs(), {}

    def step(self, action):  # type: ignore[no-untyped-def]
        reward = 1.0 if int(action) == self.context else 0.0
        return self._obs(), reward, True, False, {}

    def _obs(self) -> np.ndarray:
        obs = np.zeros(N_CONTEXTS, np.float32)
        obs[self.context] = 1.0
        return obs


def _mask(b: int) -> np.ndarray:
    mask = np.ones((b, N_ACTIONS), bool)
    mask[:, MASKED] = False
    return mask


TINY = DQNConfig(
    hidden=(32,),
    lr=3e-3,
    gamma=0.9,
    batch_size=32,
    buffer_size=500,
    learning_starts=32,
    target_update_every=20,
    epsilon_decay_steps=200,
)


def _train_bandit(seed: int, steps: int = 400, config: DQNConfig = TINY) -> tuple[DQN, list[int]]:
    env = ContextBandit()
    agent = DQN(env.observation_space, env.action_space, config, seed)
    obs, _ = env.reset(seed=seed)
    chosen = []
    for _ in range(steps):
        out = agent.act(obs[None], _mask(1), explore=True)
        action = int(out.actions[0])
        chosen.append(action)
        next_obs, reward, terminated, truncated, _ = env.step(action)
        agent.observe(
            Transition(
                obs[None],
                _mask(1),
                out.actions,
                np.array([reward], np.float32),
                next_obs[None],
                _mask(1),
                np.array([terminated]),
                np.array([truncated]),
            )
        )
        obs, _ = env.reset()
    return agent, chosen


@pytest.mark.parametrize("prioritized", [False, True])
def test_dqn_learns_a_tiny_task_and_never_picks_a_masked_maneuver(prioritized: bool) -> None:
    agent, chosen = _train_bandit(seed=0, config=replace(TINY, prioritized=prioritized))
    assert MASKED not in chosen  # not even while exploring
    contexts = np.eye(N_CONTEXTS, dtype=np.float32)
    greedy = agent.act(contexts, _mask(N_CONTEXTS), explore=False).actions
    assert list(greedy) == list(range(N_CONTEXTS))
    assert agent.updates > 0 and agent.target_refreshes == 400 // TINY.target_update_every


def test_dqn_is_deterministic_for_a_seed() -> None:
    a, chosen_a = _train_bandit(seed=3, steps=150)
    b, chosen_b = _train_bandit(seed=3, steps=150)
    assert chosen_a == chosen_b
    for (name, pa), (_, pb) in zip(a.q.state_dict().items(), b.q.state_dict().items(), strict=True):
        assert torch.equal(pa, pb), name
    c, _ = _train_bandit(seed=4, steps=150)
    assert not torch.equal(a.q.body[0].weight, c.q.body[0].weight)


def test_the_learning_rate_decays_linearly_from_its_start_and_is_saved_only_when_set() -> None:
    decay = replace(TINY, lr=1e-3, lr_decay_start=100, lr_decay_steps=100, lr_end=1e-4)
    constant = replace(TINY, lr=1e-3)
    before, _ = _train_bandit(seed=0, steps=100, config=decay)
    plain, _ = _train_bandit(seed=0, steps=100, config=constant)
    assert before.optimizer.param_groups[0]["lr"] == pytest.approx(1e-3)
    assert all(torch.equal(plain.q.state_dict()[k], v) for k, v in before.q.state_dict().items())
    after, _ = _train_bandit(seed=0, steps=200, config=decay)
    plain, _ = _train_bandit(seed=0, steps=200, config=constant)
    assert after.optimizer.param_groups[0]["lr"] == pytest.approx(1e-4)  # what Adam stepped with
    assert not torch.equal(plain.q.body[0].weight, after.q.body[0].weight)
    assert plain.optimizer.param_groups[0]["lr"] == 1e-3  # off: never touched
    for decisions, lr in {0: 1e-3, 100: 1e-3, 150: 5.5e-4, 200: 1e-4, 10_000: 1e-4}.items():
        after.decisions = decisions
        assert after.learning_rate() == pytest.approx(lr)
    # off, the keys are not saved (checkpoints as before they existed); read back, the default
    assert not {"lr_decay_steps", "lr_decay_start", "lr_end"} & set(config_dict(TINY))
    assert DQNConfig(**config_dict(TINY)) == TINY
    assert config_dict(decay)["lr_decay_steps"] == 100 and config_dict(decay)["lr_end"] == 1e-4
    assert plain.state_dict()["config"] == config_dict(constant)


def test_masked_argmax_ignores_unavailable_and_falls_back_when_none() -> None:
    q = torch.tensor([[5.0, 1.0, 2.0], [5.0, 1.0, 2.0]])
    mask = torch.tensor([[False, True, True], [False, False, False]])
    assert masked_argmax(q, mask).tolist() == [2, 0]


def _space(d: int = 3) -> tuple[gym.spaces.Box, gym.spaces.Discrete]:
    return gym.spaces.Box(-1.0, 1.0, (d,), np.float32), gym.spaces.Discrete(N_ACTIONS)


def _step(
    agent: DQN,
    reward: float,
    *,
    terminated: bool = False,
    truncated: bool = False,
    value: float = 0.0,
) -> None:
    obs = np.full((1, 3), value, np.float32)
    agent.observe(
        Transition(
            obs,
            _mask(1),
            np.array([1]),
            np.array([reward], np.float32),
            obs + 0.1,
            _mask(1),
            np.array([terminated]),
            np.array([truncated]),
        )
    )


def test_n_step_returns_truncation_bootstraps_termination_does_not() -> None:
    config = DQNConfig(
        hidden=(4,), buffer_size=64, batch_size=4, learning_starts=10**6, gamma=0.5, n_step=3
    )
    agent = DQN(*_space(), config, seed=0)
    for r in (1.0, 2.0, 4.0):
        _step(agent, r)
    assert agent.buffer.size == 1  # the first 3-step transition is complete
    assert agent.buffer.returns[0] == pytest.approx(1 + 0.5 * 2 + 0.25 * 4)
    assert agent.buffer.discount[0] == pytest.approx(0.125)
    _step(agent, 8.0, truncated=True)  # time limit: the 3 pending steps bootstrap
    assert agent.buffer.size == 4
    assert agent.buffer.returns[1:4].tolist() == pytest.approx([2 + 2 + 2, 4 + 4, 8])
    assert agent.buffer.discount[1:4].tolist() == pytest.approx([0.125, 0.25, 0.5])
    _step(agent, 1.0)
    _step(agent, 1.0, terminated=True)  # a crash: no bootstrap at all
    assert agent.buffer.discount[4:6].tolist() == [0.0, 0.0]
    assert agent.buffer.returns[4:6].tolist() == pytest.approx([1.5, 1.0])


def test_a_buffer_that_cannot_fit_in_memory_is_refused_up_front() -> None:
    with pytest.raises(UserError, match="buffer_size"):
        DQN(*_space(), DQNConfig(buffer_size=10**12), seed=0)


def test_out_of_range_config_is_a_user_error() -> None:
    with pytest.raises(UserError, match="gamma"):
        DQNConfig(gamma=1.5)


def test_sum_tree_samples_in_proportion_to_priority() -> None:
    tree = SumTree(10)
    priorities = np.array([1.0, 2.0, 3.0, 4.0, 0.0, 0.0, 10.0])
    tree.update(np.arange(7), priorities)
    rng = np.random.default_rng(0)
    counts = np.bincount(np.concatenate([tree.sample(rng, 32) for _ in range(2000)]), minlength=10)
    np.testing.assert_allclose(counts[:7] / counts.sum(), priorities / 20.0, atol=0.01)
    assert counts[7:].sum() == 0  # never an empty slot
    tree.update(np.array([6]), np.array([0.0]))
    assert tree.tree[1] == 10.0


def test_prioritized_replay_weights_rare_large_errors_up() -> None:
    config = replace(TINY, prioritized=True, learning_starts=10**6)
    agent = DQN(*_space(), config, seed=0)
    for i in range(20):
        _step(agent, 1.0 if i == 7 else 0.0, value=0.1)
    idx = np.arange(20)
    agent.priorities.update(idx, np.where(idx == 7, 5.0, 0.1))  # type: ignore[union-attr]
    w = agent._importance_weights(idx)
    assert w[7] == w.min() and w.max() == 1.0  # the often-sampled one counts less per sample


@pytest.mark.parametrize("prioritized", [False, True])
def test_state_dict_loads_with_weights_only_and_continues_identically(prioritized: bool) -> None:
    config = DQNConfig(
        prioritized=prioritized,
        hidden=(8,),
        buffer_size=64,
        batch_size=4,
        learning_starts=4,
        n_step=2,
        target_update_every=3,
        dueling=True,
    )
    a = DQN(*_space(), config, seed=1)
    for i in range(7):
        _step(a, float(i), value=i / 10)
    buffer = io.BytesIO()
    torch.save(a.state_dict(), buffer)
    buffer.seek(0)
    b = DQN(*_space(), config, seed=99)
    b.load_state_dict(torch.load(buffer, weights_only=True))
    for agent in (a, b):
        for i in range(5):
            _step(agent, 1.0, value=0.5 + i / 10, terminated=i == 4)
    for key, value in a.state_dict()["q"].items():
        assert torch.equal(value, b.state_dict()["q"][key])
    assert a.state_dict()["counters"] == b.state_dict()["counters"]
    obs = np.zeros((3, 3), np.float32)
    assert (
        a.act(obs, _mask(3), explore=True).actions.tolist()
        == b.act(obs, _mask(3), explore=True).actions.tolist()
    )


@pytest.mark.parametrize("margin", [0.0, 3.0])
def test_the_shield_margin_keeps_what_the_shield_judged_unsafe_below_the_safe(
    margin: float,
) -> None:
    """Maneuver 3 pays most in every context, and the shield judges it unsafe at every state
    (``next_unsafe``). Plain DQN learns to prefer it; with the margin, the greedy policy never
    picks it: it keeps to the shield where no shield is."""
    unsafe_action, config = 3, replace(TINY, shield_margin=margin, gamma=0.5)
    agent = DQN(
        gym.spaces.Box(0.0, 1.0, (N_CONTEXTS,), np.float32), gym.spaces.Discrete(5), config, 0
    )
    unsafe = np.zeros((1, N_ACTIONS), bool)
    unsafe[0, unsafe_action] = True
    rng = np.random.default_rng(0)
    contexts = np.eye(N_CONTEXTS, dtype=np.float32)
    for _ in range(600):
        c = int(rng.integers(N_CONTEXTS - 1))  # contexts 0..2: their own maneuver pays 1
        out = agent.act(contexts[c][None], _mask(1), explore=True)
        action = int(out.actions[0])
        reward = 2.0 if action == unsafe_action else float(action == c)
        agent.observe(
            Transition(
                contexts[c][None],
                _mask(1),
                out.actions,
                np.array([reward], np.float32),
                contexts[c][None],
                _mask(1),
                np.array([False]),
                np.array([True]),  # truncated: the state is acted in (bootstrapped)
                next_unsafe=unsafe,
            )
        )
    greedy = agent.act(contexts[:3], _mask(3), explore=False).actions.tolist()
    assert greedy == ([0, 1, 2] if margin else [unsafe_action] * 3)


def test_a_replay_buffer_of_an_earlier_drive_rl_is_refused_with_one_line() -> None:
    spaces = (gym.spaces.Box(0.0, 1.0, (4,), np.float32), gym.spaces.Discrete(5))
    agent = DQN(*spaces, DQNConfig(hidden=(8,), buffer_size=50, batch_size=8), 0)
    state = agent.state_dict()
    del state["buffer"]["next_unsafe"]  # an earlier drive-rl's buffer had no shield judgement
    with pytest.raises(UserError, match=r"earlier drive-rl.*next_unsafe"):
        agent.load_state_dict(state)


def test_the_sb3_peer_takes_our_dqn_hyperparameters() -> None:
    from drive_rl.agents.peers import sb3_dqn_kwargs

    assert sb3_dqn_kwargs() == {  # the highway-env documentation's, as presets/dqn.toml
        "policy_kwargs": {"net_arch": [256, 256]},
        "learning_rate": 5e-4,
        "buffer_size": 15_000,
        "learning_starts": 200,
        "batch_size": 32,
        "gamma": 0.8,
        "train_freq": 1,
        "gradient_steps": 1,
        "target_update_interval": 50,
    }
    assert sb3_dqn_kwargs(DQNConfig(gamma=0.9, hidden=(64,)))["policy_kwargs"] == {"net_arch": [64]}


def test_agents_act_on_the_envs_read_only_masks_without_a_warning() -> None:
    """The env's info hands its masks out as read-only arrays (one cached array per set of
    flags); an agent acting on one as ``agent.act(obs[None], info["action_mask"][None])`` must
    not make torch warn about a non-writable array. In a fresh process with warnings as errors:
    torch warns once per process, so an earlier test could hide it here."""
    import subprocess
    import sys

    code = """
import numpy as np
from drive_rl.agents.actor_critic import PPO, PPOConfig
from drive_rl.agents.dqn import DQN, DQNConfig
from drive_rl.env.driving_env import DrivingEnv
from drive_rl.traffic.checks import validate_scenario

env = DrivingEnv(validate_scenario("highway"))
obs, info = env.reset(seed=0)
mask = info["action_mask"]
assert not mask.flags.writeable
for agent in (DQN(env.observation_space, env.action_space, DQNConfig(), 0),
              PPO(env.observation_space, env.action_space, PPOConfig(), 0)):
    agent.act(obs[None], mask[None], explore=False)
env.close()
"""
    done = subprocess.run(
        [sys.executable, "-W", "error", "-c", code], capture_output=True, text=True, timeout=120
    )
    assert done.returncode == 0, done.stderr[-2000:]
