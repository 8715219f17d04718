"""The staggered schedule: two groups of worker envs, one served while the other simulates.

Real highway-env in worker processes, the real DQN and PPO; what must hold is that staggering
changes nothing a learner could tell apart from lockstep except the order of its own acting:
the simulators give the same results, a rollout agent sees full-width steps of one policy, and a
run stopped anywhere (a group in flight, a group waiting for the update) resumes exactly.
"""

from __future__ import annotations

import json
import subprocess
import sys
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
import torch

from drive_rl.agents.actor_critic import PPO, PPOConfig
from drive_rl.agents.dqn import DQNConfig
from drive_rl.traffic.scenario import load_scenario
from drive_rl.training.checkpoint import load_checkpoint
from drive_rl.training.loop import EnvPool, EpisodeLoop, training_seeds
from drive_rl.training.train import TrainSettings, train

SMALL = {
    "dqn": DQNConfig(
        hidden=(16,), buffer_size=200, batch_size=8, learning_starts=10, epsilon_decay_steps=40
    ),
    "ppo": PPOConfig(hidden=(16,), n_steps=8, n_epochs=2, minibatch_size=8),
}


def _settings(scenario: Path, agent: str, steps: int) -> TrainSettings:
    return TrainSettings(
        scenario=str(scenario),
        agent=agent,
        steps=steps,
        seed=5,
        envs=2,
        checkpoint_every=10**6,
        eval_every=0,
        eval_episodes=0,
        record_every=0,
        log_every=10,
    )


def test_two_groups_step_like_one_vector(short_scenario: Path) -> None:
    scenario = load_scenario(short_scenario)
    actions = np.random.default_rng(0).integers(0, 5, (12, 2))
    results = []
    for groups in (1, 2):
        pool = EnvPool(scenario, 2, groups=groups)
        try:
            obs, _ = pool.reset({0: 11, 1: 12})
            rows = [obs]
            for a in actions:
                if groups == 1:
                    step = pool.step(a)
                else:  # group 1 starts first and is collected last: they are independent
                    pool.step_async(a[1:], 1)
                    pool.step_async(a[:1], 0)
                    first, second = pool.step_wait(0), pool.step_wait(1)
                    step = tuple(
                        np.concatenate([x, y]) for x, y in zip(first[:4], second[:4], strict=True)
                    )
                rows += [step[0], step[1][:, None]]
            results.append(np.concatenate([r.reshape(2, -1) for r in rows], axis=1))
        finally:
            pool.close()
    np.testing.assert_array_equal(results[0], results[1])


def test_staggered_ppo_sees_full_width_steps_of_one_policy(short_scenario: Path) -> None:
    """Every action of a rollout comes from the policy of that rollout: no group acts with the
    old policy after its part of the rollout, none misses the update."""

    class CheckedPPO(PPO):
        def __init__(self, *args, **kwargs) -> None:  # type: ignore[no-untyped-def]
            super().__init__(*args, **kwargs)
            self.acted_with: list[int] = []  # per act call: the update count then
            self.widths: list[int] = []

        def act(self, obs, mask, *, explore):  # type: ignore[no-untyped-def]
            self.acted_with += [self.updates] * len(obs)
            return super().act(obs, mask, explore=explore)

        def observe(self, transition):  # type: ignore[no-untyped-def]
            self.widths.append(len(transition.actions))
            return super().observe(transition)

    scenario = load_scenario(short_scenario)
    config = SMALL["ppo"]
    pool = EnvPool(scenario, 2, groups=2)
    try:
        agent = CheckedPPO(pool.observation_space, pool.action_space, config, 0)
        loop = EpisodeLoop(pool, agent, training_seeds(0), explore=True, learn=True)
        assert loop.staggered
        loop.start()
        while loop.decisions < 3 * 2 * config.n_steps:
            loop.step()
    finally:
        pool.close()
    assert agent.updates == 3
    assert set(agent.widths) == {2}  # lockstep-shaped steps, the groups joined
    # 2 envs x 8 steps per rollout, then the first actions of the next: all from one policy each
    acted = np.array(agent.acted_with[: 3 * 16 + 2])
    assert (acted[:48].reshape(3, 16) == np.arange(3)[:, None]).all(), acted
    assert (acted[48:] == 3).all()


def test_staggered_ppo_learns_exactly_what_lockstep_does(short_scenario: Path) -> None:
    """The groups act in the order lockstep acts (env 0, env 1, env 0, ...) and the update comes
    between the same two actions, so the sampling generator, and everything, is bit-identical."""
    scenario = load_scenario(short_scenario)
    states = []
    for groups in (1, 2):
        pool = EnvPool(scenario, 2, groups=groups)
        try:
            agent = PPO(pool.observation_space, pool.action_space, SMALL["ppo"], 3)
            loop = EpisodeLoop(pool, agent, training_seeds(3), explore=True, learn=True)
            loop.start()
            while loop.decisions < 40:
                loop.step()
            state = agent.state_dict()
            del state["generator"]  # staggered has already sampled the actions now in flight
            states.append(json.dumps(_plain(state)))
        finally:
            pool.close()
    assert states[0] == states[1]


@pytest.mark.parametrize(
    "agent, stop",
    [
        ("dqn", 23),  # group 0 collected, group 1 in flight
        ("ppo", 9),  # into the second rollout, group 0's step waiting for group 1's
        ("ppo", 15),  # group 0 done with the rollout, waiting for the update
    ],
)
def test_staggered_resume_equals_an_unbroken_run(
    short_scenario: Path, tmp_path: Path, agent: str, stop: int
) -> None:
    total = 40
    straight, split = tmp_path / "straight", tmp_path / "split"
    straight.mkdir()
    split.mkdir()
    config = SMALL[agent]
    train(_settings(short_scenario, agent, total), config, straight, progress=False)
    train(_settings(short_scenario, agent, stop), config, split, progress=False)
    middle = load_checkpoint(split / "checkpoints" / "latest.pt")
    assert middle["loop"]["decisions"] == stop and "in_flight" in middle["loop"]
    if stop == 15:
        assert middle["loop"]["in_flight"][0] is None  # group 0 waits for the update
    train(_settings(short_scenario, agent, total), config, split, resume=middle, progress=False)
    a = load_checkpoint(straight / "checkpoints" / "latest.pt")
    b = load_checkpoint(split / "checkpoints" / "latest.pt")
    for key in ("agent_state", "loop"):
        assert json.dumps(_plain(a[key])) == json.dumps(_plain(b[key])), key
    lines = [(straight / "metrics.jsonl").read_text(), (split / "metrics.jsonl").read_text()]
    episodes = [[x for x in t.splitlines() if '"episode"' in x] for t in lines]
    assert episodes[0] == episodes[1]


def test_staggered_resume_with_recordings(short_scenario: Path, tmp_path: Path) -> None:
    """Recorders need each env's lanes, fetched from every worker at once: a resumed staggered
    run must fetch them before it sends a step again (it failed with gymnasium's
    AlreadyPendingCallError at the first episode end after the resume)."""
    settings = replace(_settings(short_scenario, "ppo", 9), record_every=1)
    train(settings, SMALL["ppo"], tmp_path, progress=False)
    middle = load_checkpoint(tmp_path / "checkpoints" / "latest.pt")
    before = sorted(p.name for p in (tmp_path / "episodes").glob("*.rrd"))
    train(replace(settings, steps=40), SMALL["ppo"], tmp_path, resume=middle, progress=False)
    after = sorted(p.name for p in (tmp_path / "episodes").glob("*.rrd"))
    assert set(before) < set(after)  # the episodes after the resume are recorded, none lost


def _plain(x):  # type: ignore[no-untyped-def]
    if isinstance(x, dict):
        return {str(k): _plain(v) for k, v in x.items()}
    if isinstance(x, list | tuple):
        return [_plain(v) for v in x]
    if isinstance(x, torch.Tensor):
        return x.tolist()
    if isinstance(x, np.ndarray):
        return x.tolist()
    return x


def test_a_worker_pool_builds_no_simulator_in_the_parent() -> None:
    """gymnasium builds one env in the parent only to read its spaces; ours builds the spaces
    alone, so a training parent never imports highway-env (nor starts a simulator)."""
    code = (
        "import sys, numpy as np\n"
        "from drive_rl.traffic.scenario import load_scenario\n"
        "from drive_rl.training.loop import EnvPool\n"
        "if __name__ == '__main__':\n"
        "    pool = EnvPool(load_scenario('highway'), 2, groups=2)\n"
        "    pool.reset({0: 1, 1: 2})\n"
        "    pool.step(np.array([1, 1]))\n"
        "    pool.close()\n"
        "    print('highway_env' in sys.modules)\n"
    )
    result = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, timeout=120, check=False
    )
    assert result.returncode == 0, result.stderr
    assert result.stdout.strip() == "False"


def test_a_lockstep_checkpoint_resumes_in_lockstep(
    short_scenario: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """A run checkpointed before the staggered schedule existed (no steps in flight in its
    checkpoint) goes on in lockstep, exactly as an unbroken lockstep run."""
    import drive_rl.training.train as train_module
    from drive_rl.training.loop import training_pool

    def lockstep_pool(*args, **kwargs):  # type: ignore[no-untyped-def]
        return training_pool(*args, **{**kwargs, "stagger": False})

    straight, split = tmp_path / "straight", tmp_path / "split"
    straight.mkdir()
    split.mkdir()
    config = SMALL["dqn"]
    with monkeypatch.context() as patch:
        patch.setattr(train_module, "training_pool", lockstep_pool)
        train(_settings(short_scenario, "dqn", 40), config, straight, progress=False)
        train(_settings(short_scenario, "dqn", 22), config, split, progress=False)
    middle = load_checkpoint(split / "checkpoints" / "latest.pt")
    assert "in_flight" not in middle["loop"]
    train(_settings(short_scenario, "dqn", 40), config, split, resume=middle, progress=False)
    a = load_checkpoint(straight / "checkpoints" / "latest.pt")
    b = load_checkpoint(split / "checkpoints" / "latest.pt")
    for key in ("agent_state", "loop"):
        assert json.dumps(_plain(a[key])) == json.dumps(_plain(b[key])), key
