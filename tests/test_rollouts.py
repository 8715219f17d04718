"""Rollouts played in the workers: every env plays its part of a rollout where it lives, acting
with a numpy copy of the policy and uniforms the agent drew up front.

Real highway-env in worker processes and in-process, the real PPO and A2C. What must hold: the
numpy copy is the torch policy; where the envs live and how a rollout is cut into chunks
change nothing (bit-identical agents, generators included); each rollout is acted by its own
policy in full-width steps; a run stopped anywhere (mid-chunk, at a rollout's end, on a budget
that is no multiple of the envs) resumes exactly, recordings included.
"""

from __future__ import annotations

import json
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
import torch
from conftest import assert_same_run, plain
from gymnasium import spaces

import drive_rl.training.rollouts as rollouts_module
from drive_rl.agents.actor import sample_inverse_cdf
from drive_rl.agents.actor_critic import A2C, PPO, A2CConfig, PPOConfig, sample_masked
from drive_rl.traffic.scenario import load_scenario
from drive_rl.training.checkpoint import load_checkpoint
from drive_rl.training.local_pool import LocalPool, training_pool
from drive_rl.training.loop import EpisodeLoop
from drive_rl.training.seeds import training_seeds
from drive_rl.training.train import TrainSettings, train

SMALL = {
    "ppo": (PPO, PPOConfig(hidden=(16,), n_steps=8, n_epochs=2, minibatch_size=8)),
    "a2c": (A2C, A2CConfig(hidden=(16,), n_steps=5)),
}


def _settings(scenario: Path, agent: str, steps: int, **extra: int) -> TrainSettings:
    values = {
        "checkpoint_every": 10**6,
        "eval_every": 0,
        "eval_episodes": 0,
        "record_every": 0,
        "log_every": 10,
        **extra,
    }
    return TrainSettings(scenario=str(scenario), agent=agent, steps=steps, seed=5, envs=2, **values)


def test_the_numpy_actor_is_the_torch_policy() -> None:
    obs_space = spaces.Box(-1.0, 1.0, (25,), np.float32)
    agent = PPO(obs_space, spaces.Discrete(5), PPOConfig(hidden=(64, 64)), seed=0)
    with torch.no_grad():  # a policy far from uniform, so differences would show
        for p in agent.net.policy.parameters():
            p.mul_(30)
    actor = agent.actor()
    rng = np.random.default_rng(0)
    obs = rng.uniform(-1, 1, (200, 25)).astype(np.float32)
    mask = rng.random((200, 5)) < 0.7
    mask[np.arange(200), rng.integers(0, 5, 200)] = True
    torch_probs = agent.act(obs, mask, explore=False).extras["probs"]
    ours = np.stack([actor.probs(o, m) for o, m in zip(obs, mask, strict=True)])
    np.testing.assert_allclose(ours, torch_probs, atol=1e-6)
    assert (ours[~mask] == 0).all()


def test_inverse_cdf_samples_as_the_torch_sampler_and_never_a_masked_maneuver() -> None:
    rng = np.random.default_rng(1)
    probs = rng.random((500, 5)).astype(np.float32)
    probs[rng.random((500, 5)) < 0.4] = 0
    probs[np.arange(500), rng.integers(0, 5, 500)] = 0.5
    probs /= probs.sum(1, keepdims=True)
    u = torch.rand(500, 1, generator=torch.Generator().manual_seed(3))
    expected = sample_masked(torch.from_numpy(probs), torch.Generator().manual_seed(3)).numpy()
    ours = np.array([sample_inverse_cdf(p, float(x)) for p, x in zip(probs, u[:, 0], strict=True)])
    np.testing.assert_array_equal(ours, expected)
    for p in probs:  # the edges: u = 0 and u on the total
        for x in (0.0, 1.0 - 1e-17, 1.0):
            assert p[sample_inverse_cdf(p, x)] > 0


def _train_loop(pool: LocalPool, name: str, decisions: int) -> tuple[str, list[int]]:
    cls, config = SMALL[name]
    agent = cls(pool.observation_space, pool.action_space, config, 3)
    loop = EpisodeLoop(pool, agent, training_seeds(3), explore=True, learn=True)
    assert loop.rollouts
    loop.start()
    widths: list[int] = []
    while loop.decisions < decisions:
        loop.step()
        widths.append(loop.decisions)
    return json.dumps(plain(agent.state_dict())), widths


@pytest.mark.parametrize("name", sorted(SMALL))
def test_where_the_envs_live_and_the_chunking_change_nothing(
    short_scenario: Path, name: str, monkeypatch: pytest.MonkeyPatch
) -> None:
    scenario = load_scenario(short_scenario)
    states = []
    for workers, chunk in ((True, 128), (False, 128), (True, 3)):
        monkeypatch.setattr(rollouts_module, "CHUNK_STEPS", chunk)
        pool = LocalPool(scenario, 2, workers=workers, groups=2 if workers else 1)
        try:
            state, _ = _train_loop(pool, name, 48)
        finally:
            pool.close()
        states.append(state)
    assert states[0] == states[1] == states[2]  # networks, optimiser, buffer and generator


def test_each_rollout_is_acted_by_its_own_policy_in_full_width_steps(short_scenario: Path) -> None:
    class CheckedPPO(PPO):
        def __init__(self, *args, **kwargs) -> None:  # type: ignore[no-untyped-def]
            super().__init__(*args, **kwargs)
            self.actors: list[tuple[int, int]] = []  # (updates, decisions) at each actor()
            self.widths: list[int] = []
            self.valid: list[bool] = []

        def actor(self):  # type: ignore[no-untyped-def]
            self.actors.append((self.updates, self.decisions))
            self.current = super().actor()
            return self.current

        def observe(self, transition):  # type: ignore[no-untyped-def]
            self.widths.append(len(transition.actions))
            for o, m, a in zip(transition.obs, transition.mask, transition.actions, strict=True):
                self.valid.append(bool(self.current.probs(o, m)[a] > 0))  # the rollout's policy
            return super().observe(transition)

    scenario = load_scenario(short_scenario)
    _, config = SMALL["ppo"]
    pool = training_pool(scenario, 2, CheckedPPO)
    assert len(pool.group_envs) == 2 and pool.workers
    try:
        agent = CheckedPPO(pool.observation_space, pool.action_space, config, 0)
        loop = EpisodeLoop(pool, agent, training_seeds(0), explore=True, learn=True)
        loop.start()
        while loop.decisions < 3 * 2 * config.n_steps:
            loop.step()
    finally:
        pool.close()
    assert agent.updates == 3
    assert set(agent.widths) == {2} and all(agent.valid)
    # one policy per rollout, taken right after the update before it
    assert agent.actors == [(u, u * 16) for u in range(4)]


@pytest.mark.parametrize(
    "name, stops",
    [
        # a budget no multiple of 2 envs: whole steps, 10 decisions, 5 steps into a rollout of
        # 8; then at a rollout's end (16): updated, the next rollout's uniforms drawn
        pytest.param("ppo", (9, 16), id="ppo-9-16"),
        pytest.param("a2c", (7,), id="a2c-7", marks=pytest.mark.slow),  # ppo-9-16 stops more
    ],
)
def test_resume_anywhere_equals_an_unbroken_run(
    short_scenario: Path, tmp_path: Path, name: str, stops: tuple[int, ...]
) -> None:
    """One split run stopped at each of ``stops`` and resumed (each stop once a run of its
    own before: the same checkpoints, twice the trainings) ends as the unbroken run."""
    total = 40
    straight, split = tmp_path / "straight", tmp_path / "split"
    straight.mkdir()
    split.mkdir()
    config = SMALL[name][1]
    train(_settings(short_scenario, name, total), config, straight, progress=False)
    middle = None
    for stop in stops:
        settings = _settings(short_scenario, name, stop)
        train(settings, config, split, resume=middle, progress=False)
        middle = load_checkpoint(split / "checkpoints" / "latest.pt")
        assert middle["loop"]["decisions"] == stop + stop % 2 and "rollout" in middle["loop"]
    train(_settings(short_scenario, name, total), config, split, resume=middle, progress=False)
    assert_same_run(straight, split)


def test_recordings_of_rollouts_in_the_workers_resume_too(
    short_scenario: Path, tmp_path: Path
) -> None:
    """Recorders get each env's lanes and every kept episode's snapshots from the workers; the
    episodes after a resume are recorded and none before is lost."""
    from rerun.chunk import RrdReader

    from drive_rl.commands.recording import recording_outputs

    settings = _settings(short_scenario, "ppo", 10, record_every=2)
    config = SMALL["ppo"][1]
    train(settings, config, tmp_path, progress=False, outputs=recording_outputs())
    middle = load_checkpoint(tmp_path / "checkpoints" / "latest.pt")
    before = sorted(p.name for p in (tmp_path / "episodes").glob("*.rrd"))
    more = replace(settings, steps=40)
    train(more, config, tmp_path, resume=middle, progress=False, outputs=recording_outputs())
    after = sorted(p.name for p in (tmp_path / "episodes").glob("*.rrd"))
    assert before and set(before) < set(after)
    # a kept episode's recording has the traffic and the policy's probabilities
    reader = RrdReader(tmp_path / "episodes" / after[-1])
    entities = {c.entity_path.strip("/") for c in reader.stream().to_chunks()}
    assert {"agent/probs", "world/vehicles"} <= entities, sorted(entities)


def test_an_old_schedules_checkpoint_is_refused_with_one_line(
    short_scenario: Path, tmp_path: Path
) -> None:
    from drive_rl.errors import UserError

    config = SMALL["ppo"][1]
    train(_settings(short_scenario, "ppo", 10), config, tmp_path, progress=False)
    state = load_checkpoint(tmp_path / "checkpoints" / "latest.pt")
    del state["loop"]["rollout"], state["schedule"]  # what an earlier drive-rl's lockstep wrote
    written = {p: p.read_bytes() for p in tmp_path.rglob("*") if p.is_file()}
    refused = r"another schedule \(lockstep/overlapped\) than this run's \(rollouts\)"
    with pytest.raises(UserError, match=refused):
        train(_settings(short_scenario, "ppo", 20), config, tmp_path, resume=state, progress=False)
    assert {p: p.read_bytes() for p in tmp_path.rglob("*") if p.is_file()} == written
    assert load_checkpoint(tmp_path / "checkpoints" / "latest.pt")["schedule"] == "rollouts"
    state["schedule"] = "staggered"  # a checkpoint names its schedule: that one is refused too
    with pytest.raises(UserError, match=r"another schedule \(staggered\)"):
        train(_settings(short_scenario, "ppo", 20), config, tmp_path, resume=state, progress=False)
