"""A2C, PPO and REINFORCE through the Agent protocol on a tiny task: they learn it, the same seed
gives the same result, a checkpoint mid-rollout resumes exactly, and masked maneuvers are never
sampled. The tiny vectorised task and its driver live here only: the package has one loop.
"""

from __future__ import annotations

import copy
import dataclasses
import json
from typing import Any

import numpy as np
import pytest
import torch
from conftest import main_cli, plain, write_short_scenario
from gymnasium import spaces

from drive_rl.agents.actor_critic import (
    A2C,
    PPO,
    A2CConfig,
    PPOConfig,
    Reinforce,
    ReinforceConfig,
    generalized_advantages,
    sample_masked,
)
from drive_rl.agents.base import Transition
from drive_rl.errors import UserError

N_ACTIONS = 5
OBS_SIZE = 4
TARGET = np.array([3, 2, 0])  # the right maneuver in each of the 3 contexts
MASKED = np.array([1, 3, 2])  # one more unavailable maneuver per context, never the target
HORIZON = 4

OBSERVATION_SPACE = spaces.Box(-1.0, 1.0, (OBS_SIZE,), dtype=np.float32)
ACTION_SPACE: spaces.Discrete = spaces.Discrete(N_ACTIONS)


class ContextChain:
    """B copies of a 4-step task: each step shows one of 3 contexts; the right maneuver pays 1
    and the episode goes on, a wrong one pays 0 and ends it (terminated); after 4 steps it is
    truncated. SLOWER is never available, and each context masks one more maneuver."""

    def __init__(self, n_envs: int, seed: int) -> None:
        self.rng = np.random.default_rng(seed)
        self.n_envs = n_envs
        self.context = self.rng.integers(3, size=n_envs)
        self.t = np.zeros(n_envs, dtype=np.int64)

    def observation(self) -> np.ndarray:
        obs = np.zeros((self.n_envs, OBS_SIZE), dtype=np.float32)
        obs[np.arange(self.n_envs), self.context] = 1.0
        obs[:, 3] = self.t / HORIZON
        return obs

    def mask(self) -> np.ndarray:
        mask = np.ones((self.n_envs, N_ACTIONS), dtype=bool)
        mask[:, 4] = False
        mask[np.arange(self.n_envs), MASKED[self.context]] = False
        return mask

    def step(self, actions: np.ndarray) -> Transition:
        obs, mask = self.observation(), self.mask()
        assert mask[np.arange(self.n_envs), actions].all(), "a masked maneuver was chosen"
        right = actions == TARGET[self.context]
        self.t += 1
        self.context = self.rng.integers(3, size=self.n_envs)
        terminated = ~right
        truncated = right & (self.t >= HORIZON)
        next_obs, next_mask = self.observation(), self.mask()  # the true next state
        self.t[terminated | truncated] = 0
        return Transition(
            obs,
            mask,
            actions.astype(np.int64),
            right.astype(np.float32),
            next_obs,
            next_mask,
            terminated,
            truncated,
        )


def drive(agent, env: ContextChain, decisions: int) -> list[dict[str, float]]:
    """The test's tiny driver: act on the current state, step, observe."""
    stats = []
    for _ in range(decisions // env.n_envs):
        out = agent.act(env.observation(), env.mask(), explore=True)
        assert out.extras["probs"].shape == (env.n_envs, N_ACTIONS)
        update = agent.observe(env.step(out.actions))
        if update:
            stats.append(update)
    return stats


def _contexts() -> ContextChain:
    env = ContextChain(3, seed=0)
    env.context = np.arange(3)
    return env


def greedy_accuracy(agent) -> float:
    env = _contexts()
    actions = agent.act(env.observation(), env.mask(), explore=False).actions
    return float(np.mean(actions == TARGET))


def greedy_probs(agent) -> np.ndarray:
    """The policy's probability of the right maneuver in each context (3,)."""
    env = _contexts()
    probs = agent.act(env.observation(), env.mask(), explore=False).extras["probs"]
    return probs[np.arange(3), TARGET]


# small networks, a high step size: each learns the task in 1,500 decisions, in about a second
SMALL = (32, 32)
AGENTS: dict[str, tuple[type, Any, int]] = {
    "a2c": (A2C, A2CConfig(hidden=SMALL, n_steps=5, lr=3e-3), 1500),
    "ppo": (
        PPO,
        PPOConfig(
            hidden=SMALL,
            n_steps=16,
            n_epochs=4,
            minibatch_size=32,
            lr=3e-3,
            value_clip=0.2,
        ),
        1500,
    ),
    "reinforce": (
        Reinforce,
        ReinforceConfig(hidden=SMALL, episodes_per_update=8, lr=3e-3),
        1500,
    ),
}


def make(name: str, seed: int):
    cls, config, _ = AGENTS[name]
    return cls(OBSERVATION_SPACE, ACTION_SPACE, config, seed)


@pytest.mark.parametrize("name", sorted(AGENTS))
def test_learns_the_tiny_task(name: str) -> None:
    agent = make(name, seed=0)
    assert greedy_probs(agent).max() < 0.5  # near uniform over the 3 available at init
    stats = drive(agent, ContextChain(4, seed=1), AGENTS[name][2])
    assert stats and all(np.isfinite(s["loss"]) for s in stats)
    assert {"loss", "entropy"} <= set(stats[-1])
    assert greedy_accuracy(agent) == 1.0
    # and the sampled policy is nearly always right too
    env = ContextChain(64, seed=2)
    probs = agent.act(env.observation(), env.mask(), explore=True).extras["probs"]
    assert probs[np.arange(64), TARGET[env.context]].mean() > 0.8


def _parameters(agent) -> list[torch.Tensor]:
    return [p.detach().clone() for p in agent.net.parameters()]


@pytest.mark.parametrize("name", sorted(AGENTS))
def test_same_seed_same_result(name: str) -> None:
    runs = []
    for _ in range(2):
        agent = make(name, seed=7)
        stats = drive(agent, ContextChain(4, seed=3), 800)
        runs.append((stats, _parameters(agent)))
    np.testing.assert_equal(runs[0][0], runs[1][0])
    assert all(torch.equal(a, b) for a, b in zip(runs[0][1], runs[1][1], strict=True))
    other = make(name, seed=8)
    assert not all(torch.equal(a, b) for a, b in zip(runs[0][1], _parameters(other), strict=True))


@pytest.mark.parametrize("name", sorted(AGENTS))
def test_resume_mid_rollout_equals_unbroken_run(name: str, tmp_path) -> None:
    # 404 decisions = 101 vector steps: inside an A2C/PPO rollout and inside episodes
    unbroken = make(name, seed=5)
    env = ContextChain(4, seed=4)
    stats_unbroken = drive(unbroken, env, 808)

    first = make(name, seed=5)
    env = ContextChain(4, seed=4)
    stats = drive(first, env, 404)
    assert first.state_dict()["buffer"]  # the partial rollout / running episodes travel along
    torch.save(first.state_dict(), tmp_path / "agent.pt")
    resumed = make(name, seed=999)  # a different seed: everything must come from the checkpoint
    resumed.load_state_dict(torch.load(tmp_path / "agent.pt", weights_only=True))
    stats += drive(resumed, env, 404)

    np.testing.assert_equal(stats, stats_unbroken)
    assert all(
        torch.equal(a, b) for a, b in zip(_parameters(unbroken), _parameters(resumed), strict=True)
    )
    obs = ContextChain(8, seed=6)
    a = unbroken.act(obs.observation(), obs.mask(), explore=True).actions
    b = resumed.act(obs.observation(), obs.mask(), explore=True).actions
    assert np.array_equal(a, b)  # the sampling generator continues identically too
    assert resumed.decisions == unbroken.decisions and resumed.updates == unbroken.updates


@pytest.mark.parametrize("name", sorted(AGENTS))
def test_learning_rate_decays_linearly_to_zero_and_resumes_on_it(name: str, tmp_path) -> None:
    cls, config, _ = AGENTS[name]
    decaying = dataclasses.replace(config, lr_decay_decisions=400)
    agent = cls(OBSERVATION_SPACE, ACTION_SPACE, decaying, 5)
    env = ContextChain(4, seed=4)
    stats = drive(agent, env, 200)
    lrs = [s["lr"] for s in stats]
    assert lrs == sorted(lrs, reverse=True) and 0 < lrs[-1] < lrs[0] < config.lr
    assert agent.learning_rate() == pytest.approx(config.lr * (1 - 200 / 400))
    torch.save(agent.state_dict(), tmp_path / "agent.pt")
    resumed = cls(OBSERVATION_SPACE, ACTION_SPACE, decaying, 999)
    resumed.load_state_dict(torch.load(tmp_path / "agent.pt", weights_only=True))
    env_copy = copy.deepcopy(env)
    stats += drive(agent, env, 300)  # past 400 decisions: the step size is 0
    assert stats[-1]["lr"] == 0.0
    frozen = _parameters(agent)
    drive(agent, env, 100)
    assert all(torch.equal(a, b) for a, b in zip(frozen, _parameters(agent), strict=True))
    # the resumed agent continues on the same schedule, to the same parameters
    drive(resumed, env_copy, 400)
    assert all(torch.equal(a, b) for a, b in zip(frozen, _parameters(resumed), strict=True))


def test_checkpoint_of_another_algorithm_is_refused() -> None:
    with pytest.raises(ValueError, match="ppo"):
        make("a2c", 0).load_state_dict(make("ppo", 0).state_dict())


@pytest.mark.parametrize("name", sorted(AGENTS))
def test_masked_maneuvers_are_never_sampled(name: str) -> None:
    agent = make(name, seed=1)
    rng = np.random.default_rng(0)
    obs = rng.uniform(-1, 1, (4000, OBS_SIZE)).astype(np.float32)
    mask = rng.random((4000, N_ACTIONS)) < 0.4
    mask[np.arange(4000), rng.integers(N_ACTIONS, size=4000)] = True  # one available at least
    for explore in (True, False):
        out = agent.act(obs, mask, explore=explore)
        assert mask[np.arange(4000), out.actions].all()
        probs = out.extras["probs"]
        assert np.all(probs[~mask] == 0.0)  # exactly zero, not merely small
        np.testing.assert_allclose(probs.sum(1), 1.0, rtol=1e-5)
    with pytest.raises(ValueError, match="mask"):
        agent.act(obs[:1], np.zeros((1, N_ACTIONS), dtype=bool), explore=True)


def test_sampler_never_lands_on_zero_probability() -> None:
    generator = torch.Generator().manual_seed(0)
    probs = torch.tensor(
        [[0.0, 1.0, 0.0, 0.0, 0.0], [0.0, 0.0, 0.0, 0.0, 1.0], [0.5, 0.0, 0.0, 0.5, 0.0]]
    ).repeat(2000, 1)
    actions = sample_masked(probs, generator)
    assert (probs[torch.arange(len(probs)), actions] > 0).all()


def test_advantages_bootstrap_on_truncation_not_on_termination() -> None:
    # one env, 3 steps: step 0 truncated (final V = 10), step 1 terminated, step 2 cut by the
    # rollout's end (V(next) = 4); gamma 0.5, lambda 1: plain n-step returns minus V
    rewards = torch.tensor([[1.0], [2.0], [3.0]])
    values = torch.tensor([[0.5], [0.25], [1.0]])
    next_values = torch.tensor([[10.0], [7.0], [4.0]])
    terminated = torch.tensor([[False], [True], [False]])
    truncated = torch.tensor([[True], [False], [False]])
    adv = generalized_advantages(rewards, values, next_values, terminated, truncated, 0.5, 1.0)
    expected = torch.tensor([[1 + 0.5 * 10 - 0.5], [2 - 0.25], [3 + 0.5 * 4 - 1.0]])
    torch.testing.assert_close(adv, expected)
    # lambda 0: one-step TD errors
    ends = torch.ones(3, 1, dtype=torch.bool)
    adv0 = generalized_advantages(rewards, values, next_values, ends, ~ends, 0.5, 0.0)
    torch.testing.assert_close(adv0, rewards - values)


def test_config_validation() -> None:
    assert PPOConfig(hidden=[8]).hidden == (8,)  # type: ignore[arg-type]
    with pytest.raises(UserError, match="ppo: clip_range"):
        PPOConfig(clip_range=0.0)
    with pytest.raises(UserError, match="a2c: n_steps"):
        A2CConfig(n_steps=0)
    with pytest.raises(TypeError):
        ReinforceConfig(n_steps=5)  # type: ignore[call-arg]


@pytest.mark.parametrize(
    ("agent", "config_cls"),
    [("a2c", A2CConfig), ("ppo", PPOConfig), ("reinforce", ReinforceConfig)],
)
def test_shipped_presets_resolve_for_every_shipped_scenario(agent: str, config_cls: type) -> None:
    from drive_rl.traffic.scenario import scenario_paths
    from drive_rl.training.presets import resolve_config, shipped_presets

    assert shipped_presets(agent, "highway")  # the agent's own preset ships with the package
    for scenario in scenario_paths():
        config = resolve_config(config_cls, agent, scenario)
        assert isinstance(config, config_cls)


# --- end to end: the real CLI on a short highway-env scenario -----------------------------------

# small rollouts so that 48 decisions hold three PPO updates and a partial rollout
SMALL_PPO = [
    "--set",
    "n_steps=16",
    "--set",
    "n_epochs=2",
    "--set",
    "minibatch_size=8",
    "--set",
    "hidden=[16, 16]",
]
QUIET = ["--no-progress", "--eval-every", "0", "--eval-episodes", "1", "--record-every", "0"]


def _train(scenario, out, steps: int, *extra: str):
    result = main_cli(
        "train",
        "--scenario",
        str(scenario),
        "--agent",
        "ppo",
        "--steps",
        str(steps),
        "--seed",
        "3",
        "--out",
        str(out),
        *QUIET,
        *extra,
    )
    assert result.returncode == 0, result.stderr
    return result


def test_cli_trains_ppo_writes_a_checkpoint_and_evaluates_it(tmp_path) -> None:
    from drive_rl.env.metrics import METRIC_KEYS
    from drive_rl.training.checkpoint import load_checkpoint

    scenario = write_short_scenario(tmp_path)
    run = tmp_path / "run"
    _train(scenario, run, 40, *SMALL_PPO)
    state = load_checkpoint(run / "checkpoints" / "latest.pt")
    assert state["agent_state"]["algorithm"] == "ppo"
    assert state["agent_state"]["updates"] == 2  # 40 decisions: two rollouts of 16, 8 pending
    episodes = [json.loads(line) for line in (run / "metrics.jsonl").read_text().splitlines()]
    assert sum(e["kind"] == "episode" for e in episodes) >= 40 // 5

    result = main_cli(
        "eval",
        str(run),
        "--episodes",
        "2",
        "--json",
        str(tmp_path / "eval.json"),
        "--record",
        str(tmp_path / "rec"),
    )
    assert result.returncode == 0, result.stderr
    report = json.loads((tmp_path / "eval.json").read_text())
    (metrics,) = [p["metrics"] for p in report["policies"].values()]
    assert set(METRIC_KEYS) <= set(metrics)
    # the recording shows the policy's maneuver probabilities
    from rerun.chunk import RrdReader

    files = sorted((tmp_path / "rec").rglob("*.rrd"))
    assert len(files) == 2
    entities = {c.entity_path.strip("/") for c in RrdReader(files[0]).stream().to_chunks()}
    assert "agent/probs" in entities, sorted(entities)


def test_cli_resume_mid_rollout_equals_an_unbroken_run(tmp_path) -> None:
    from drive_rl.training.checkpoint import load_checkpoint

    scenario = write_short_scenario(tmp_path)
    _train(scenario, tmp_path / "straight", 48, *SMALL_PPO)
    _train(scenario, tmp_path / "stopped", 24, *SMALL_PPO)  # 8 decisions into a rollout
    result = main_cli("train", "--resume", str(tmp_path / "stopped"), "--steps", "48", *QUIET)
    assert result.returncode == 0, result.stderr
    a = load_checkpoint(tmp_path / "straight" / "checkpoints" / "latest.pt")["agent_state"]
    b = load_checkpoint(tmp_path / "stopped" / "checkpoints" / "latest.pt")["agent_state"]
    assert a["updates"] == b["updates"] == 3
    for key in ("net", "buffer"):
        for name, tensor in a[key].items():
            if isinstance(tensor, torch.Tensor):
                assert torch.equal(tensor, b[key][name]), f"{key}.{name}"
    assert torch.equal(a["generator"], b["generator"])


@pytest.mark.parametrize("coef", [0.0, 1.0])
def test_the_shield_term_moves_the_policy_off_what_the_shield_masked(coef: float) -> None:
    """A masking shield takes maneuver 3 away everywhere (``unsafe``): PPO never samples it, so
    without the shield term its probability over the available maneuvers stays where the
    initialisation left it; with the term the policy puts (almost) none there, and drives
    without the shield as with it."""
    config = PPOConfig(hidden=(32,), n_steps=16, n_epochs=4, minibatch_size=16, shield_coef=coef)
    agent = PPO(OBSERVATION_SPACE, ACTION_SPACE, config, seed=0)
    env = ContextChain(4, seed=1)
    available = env.mask()
    available[:, 3] = True  # the ego could, the shield says no
    unsafe = np.zeros_like(available)
    unsafe[:, 3] = True
    for _ in range(40 * config.n_steps):
        shielded = env.mask() & ~unsafe
        obs = env.observation()
        out = agent.act(obs, shielded, explore=True)
        t = env.step(out.actions)
        agent.observe(t._replace(mask=shielded, unsafe=unsafe))
    everywhere = agent.act(env.observation(), env.mask() | unsafe, explore=False).extras["probs"]
    if coef:
        assert everywhere[:, 3].max() < 0.02
    else:  # never trained: where the other logits have not grown, it keeps a good share
        assert everywhere[:, 3].max() > 0.1


def test_the_sb3_peer_takes_our_ppo_hyperparameters() -> None:
    """SB3's PPO built from ``sb3_ppo_kwargs`` of the shipped highway preset holds our values
    (a keyword SB3 does not know would fail here), and highway-env's documented example keeps
    its 64 * 12 decisions per rollout over the envs."""
    import gymnasium as gym
    from stable_baselines3 import PPO as SB3PPO

    from drive_rl.agents.peers import highway_env_docs_ppo_kwargs, sb3_ppo_kwargs
    from drive_rl.training.presets import resolve_config

    config = resolve_config(PPOConfig, "ppo", "highway")
    model = SB3PPO("MlpPolicy", gym.make("CartPole-v1"), **sb3_ppo_kwargs(config), device="cpu")
    assert (model.n_steps, model.batch_size, model.n_epochs) == (768, 64, 10)
    assert (model.gamma, model.gae_lambda, model.ent_coef) == (config.gamma, 0.95, 0.01)
    assert model.vf_coef == config.value_coef / 2 and model.max_grad_norm == 0.5
    assert model.policy.net_arch == {"pi": [256, 256], "vf": [256, 256]}
    assert highway_env_docs_ppo_kwargs(2)["n_steps"] == 384
    assert highway_env_docs_ppo_kwargs(1)["gamma"] == 0.8


def test_adam_without_the_compiler_steps_as_torchs_adam_bit_for_bit() -> None:
    """``agents/optim.py`` steps Adam without the wrappers that import ``torch._dynamo``: after
    a few steps on the same gradients, the parameters and the optimizer's state equal torch's
    own ``step()``'s exactly; an optimizer with a step hook takes torch's own path."""
    from drive_rl.agents.optim import adam, adam_step

    torch.manual_seed(0)
    ours_net = torch.nn.Sequential(torch.nn.Linear(4, 8), torch.nn.Tanh(), torch.nn.Linear(8, 2))
    torchs_net = copy.deepcopy(ours_net)
    ours = adam(ours_net.parameters(), lr=1e-2, eps=1e-5)
    torchs = torch.optim.Adam(torchs_net.parameters(), lr=1e-2, eps=1e-5)
    for step in range(4):
        x = torch.randn(16, 4, generator=torch.Generator().manual_seed(step))
        for net, optimizer in ((ours_net, ours), (torchs_net, torchs)):
            optimizer.zero_grad()
            net(x).square().mean().backward()
        adam_step(ours)
        torchs.step()
    for a, b in zip(ours_net.parameters(), torchs_net.parameters(), strict=True):
        assert torch.equal(a, b)
    assert plain(ours.state_dict()) == plain(torchs.state_dict())
    called: list[int] = []
    ours.register_step_post_hook(lambda *args: called.append(1))
    adam_step(ours)
    assert called == [1]
