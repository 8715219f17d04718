"""The one loop and ``drive-rl train``: exact resume, stops on signals, the run directory."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
import torch
from conftest import main_cli

from drive_rl.agents.dqn import DQNConfig
from drive_rl.traffic.scenario import load_scenario
from drive_rl.training.checkpoint import load_checkpoint
from drive_rl.training.local_pool import LocalPool
from drive_rl.training.loop import EpisodeLoop
from drive_rl.training.seeds import TRAIN_SEED_BASE, train_seed
from drive_rl.training.train import TrainSettings, train

SMALL_DQN = DQNConfig(
    hidden=(16,),
    buffer_size=200,
    batch_size=8,
    learning_starts=10,
    target_update_every=7,
    epsilon_decay_steps=40,
)


def _settings(scenario: Path, steps: int, envs: int = 1) -> TrainSettings:
    return TrainSettings(
        scenario=str(scenario),
        steps=steps,
        seed=7,
        envs=envs,
        checkpoint_every=10**6,
        eval_every=0,
        eval_episodes=1,
        record_every=0,
        log_every=10,
    )


def _assert_same_state(a: dict, b: dict, where: str = "") -> None:
    assert type(a) is type(b), where
    if isinstance(a, dict):
        assert a.keys() == b.keys(), where
        for key in a:
            _assert_same_state(a[key], b[key], f"{where}/{key}")
    elif isinstance(a, list | tuple):
        assert len(a) == len(b), where
        for i, (x, y) in enumerate(zip(a, b, strict=True)):
            _assert_same_state(x, y, f"{where}[{i}]")
    elif isinstance(a, torch.Tensor):
        assert torch.equal(a, b), where
    else:
        assert a == b or (a != a and b != b), where  # nan == nan here


def _episode_lines(run_dir: Path) -> list[dict]:
    lines = [json.loads(line) for line in (run_dir / "metrics.jsonl").read_text().splitlines()]
    return [line for line in lines if line["kind"] == "episode"]


# the second: DQN's opt-in learning-rate decay (its keys in the checkpoint and config.toml only
# then), on 2 envs (a case of 2 envs without the decay checked nothing these two do not)
DECAYING_DQN = replace(SMALL_DQN, lr_decay_start=16, lr_decay_steps=24, lr_end=1e-5)


@pytest.mark.parametrize(("envs", "config"), [(1, SMALL_DQN), (2, DECAYING_DQN)], ids=["1", "2-lr"])
def test_train_2k_straight_equals_k_then_resume_k(
    short_scenario: Path, tmp_path: Path, envs: int, config: DQNConfig
) -> None:
    total = 48
    straight, split = tmp_path / "straight", tmp_path / "split"
    straight.mkdir()
    split.mkdir()
    train(_settings(short_scenario, total, envs), config, straight, progress=False)
    # stop where no episode ended, so the resume has to rebuild running episodes
    ends = {line["step"] for line in _episode_lines(straight)}
    k = next(s for s in range(total // 2, total, envs) if s not in ends)
    train(_settings(short_scenario, k, envs), config, split, progress=False)
    middle = load_checkpoint(split / "checkpoints" / "latest.pt")
    assert middle["loop"]["decisions"] == k
    assert all(slot["actions"] for slot in middle["loop"]["slots"])  # really mid-episode
    train(_settings(short_scenario, total, envs), config, split, resume=middle, progress=False)
    a = load_checkpoint(straight / "checkpoints" / "latest.pt")
    b = load_checkpoint(split / "checkpoints" / "latest.pt")
    assert a["loop"]["decisions"] == b["loop"]["decisions"] == total
    _assert_same_state(a["agent_state"], b["agent_state"], "agent")
    _assert_same_state(a["loop"], b["loop"], "loop")
    assert _episode_lines(straight) == _episode_lines(split)
    saved = "lr_decay_steps" in (split / "config.toml").read_text()
    assert saved == ("lr_decay_steps" in a["agent_config"]) == (config is DECAYING_DQN)
    if config is DECAYING_DQN:  # decayed to its end over the run, resumed on it
        assert b["agent_state"]["optimizer"]["param_groups"][0]["lr"] == pytest.approx(1e-5)


def test_training_seeds_are_disjoint_from_evaluation_seeds() -> None:
    seeds = {train_seed(0, i, k) for i in range(4) for k in range(200)}
    assert min(seeds) >= TRAIN_SEED_BASE and len(seeds) == 800


def test_loop_passes_the_true_final_observation(short_scenario: Path) -> None:
    scenario = load_scenario(short_scenario)

    class Recorder:
        name = "idle"

        def __init__(self) -> None:
            self.transitions = []

        def act(self, obs, mask, *, explore):  # type: ignore[no-untyped-def]
            from drive_rl.agents.base import ActOutput

            return ActOutput(np.ones(len(obs), np.int64), {"q_values": np.zeros((len(obs), 5))})

        def observe(self, t):  # type: ignore[no-untyped-def]
            self.transitions.append(t)
            return {}

        def state_dict(self):  # type: ignore[no-untyped-def]
            return {}

        def load_state_dict(self, state):  # type: ignore[no-untyped-def]
            pass

    agent = Recorder()
    pool = LocalPool(scenario, 1)
    try:
        loop = EpisodeLoop(pool, agent, lambda i, k: (100 + k, True), explore=True, learn=True)
        loop.start()
        finished = []
        while not finished:
            finished = loop.step().finished
        last = agent.transitions[-1]
        assert last.terminated[0] or last.truncated[0]
        # the next step starts from the reset observation, not the final one
        assert not np.array_equal(loop.obs[0], last.next_obs[0])
        assert finished[0].seed == 100 and finished[0].summary["length"] == len(agent.transitions)
    finally:
        pool.close()


def test_step_infos_carry_snapshots_only_for_episodes_a_hook_keeps(short_scenario: Path) -> None:
    from drive_rl.agents.baselines import Idle

    class KeepsEven:
        def __init__(self) -> None:
            self.seen: dict[int, list[bool]] = {}
            self._episode: dict[int, int] = {}

        def keeps(self, episode: int) -> bool:
            return episode % 2 == 0

        def episode_start(self, env_index, episode, road, info):  # type: ignore[no-untyped-def]
            assert "snapshot" in info  # the reset info always has it
            self._episode[env_index] = episode
            self.seen[episode] = []

        def step(self, env_index, action, reward, info, extras):  # type: ignore[no-untyped-def]
            self.seen[self._episode[env_index]].append("snapshot" in info)

        def episode_end(self, env_index, episode, summary):  # type: ignore[no-untyped-def]
            pass

        def close(self) -> None:
            pass

    hook = KeepsEven()
    pool = LocalPool(load_scenario(short_scenario), 2)  # worker processes: infos cross a pipe
    try:
        agent = Idle(pool.observation_space, pool.action_space)
        seeds = lambda i, k: (100 + 2 * k + i, True)  # noqa: E731
        loop = EpisodeLoop(pool, agent, seeds, explore=False, learn=False, hooks=[hook])
        loop.start()
        while len([e for e, steps in hook.seen.items() if steps]) < 4:
            loop.step()
    finally:
        pool.close()
    for episode, steps in hook.seen.items():
        if steps:
            assert all(steps) if episode % 2 == 0 else not any(steps), episode


def _cli(*args: str, **kwargs) -> subprocess.Popen:  # type: ignore[no-untyped-def]
    env = {**os.environ, "PYTHONUNBUFFERED": "1"}
    return subprocess.Popen(
        [sys.executable, "-m", "drive_rl", *args],
        start_new_session=True,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        env=env,
        **kwargs,
    )


def _train_for_long(scenario: Path, run_dir: Path, envs: int, *extra: str) -> subprocess.Popen:
    """`drive-rl train` with a budget no test waits for: it is meant to be stopped."""
    return _cli(
        "train",
        "--envs",
        str(envs),
        "--scenario",
        str(scenario),
        "--steps",
        "100000",
        "--out",
        str(run_dir),
        "--no-progress",
        "--set",
        "hidden=[16]",
        "--set",
        "learning_starts=10",
        *extra,
    )


def _resume_in_process(run_dir: Path, steps: int) -> None:
    """``drive-rl train --resume`` of a run a signal stopped: what is tested is the run
    directory the stopped process left, so the resume need not be a process of its own."""
    resumed = main_cli("train", "--resume", str(run_dir), "--steps", str(steps), "--no-progress")
    assert resumed.returncode == 0, resumed.stderr


@pytest.mark.parametrize(
    "sig, envs, group",
    # the cases that differ: SIGTERM to the process alone (one handler serves both signals),
    # and Ctrl-C in a terminal, which reaches the workers too (group)
    # (the group's case slow: a group's SIGTERM to 2 envs is also in the default run, below)
    [(signal.SIGTERM, 1, False), pytest.param(signal.SIGINT, 2, True, marks=pytest.mark.slow)],
)
def test_signal_during_cli_train_leaves_a_checkpoint_that_resumes(
    short_scenario: Path, tmp_path: Path, sig: signal.Signals, envs: int, group: bool
) -> None:
    """SIGTERM; and Ctrl-C in a terminal, which reaches the workers too (group)."""
    run_dir = tmp_path / "run"
    proc = _train_for_long(
        short_scenario, run_dir, envs, "--eval-episodes", "1", "--record-every", "0"
    )
    metrics = run_dir / "metrics.jsonl"
    deadline = time.monotonic() + 120
    while time.monotonic() < deadline and proc.poll() is None:
        if metrics.is_file() and metrics.read_text().count("\n") >= 3:
            break
        time.sleep(0.2)
    assert proc.poll() is None, proc.communicate()
    if group:
        os.killpg(proc.pid, sig)
    else:
        proc.send_signal(sig)
    _, err = proc.communicate(timeout=120)
    assert proc.returncode == 130, err
    assert "Traceback" not in err and "--resume" in err
    state = load_checkpoint(run_dir / "checkpoints" / "latest.pt")
    done = state["loop"]["decisions"]
    assert 0 < done < 100000
    lines = metrics.read_text().splitlines()
    assert all(json.loads(line) for line in lines)  # every line whole
    _resume_in_process(run_dir, done + 12)
    final = load_checkpoint(run_dir / "checkpoints" / "latest.pt")
    assert final["loop"]["decisions"] >= done + 12
    assert (run_dir / "eval" / f"step-{final['loop']['decisions']}.json").is_file()


def test_sigterm_while_the_workers_start_still_leaves_a_checkpoint(
    short_scenario: Path, tmp_path: Path
) -> None:
    """A SIGTERM right after the run directory appears, while the worker processes start: a
    clean stop with a checkpoint, not a dead parent and a run directory that cannot be resumed.
    Sent to the parent only: one sent to the whole group in the first milliseconds of the
    forkserver kills it before it can ignore the signal (a known, narrow race; see the notes)."""
    run_dir = tmp_path / "run"
    # one evaluation episode and no recordings: the resume below evaluates and records nothing else
    proc = _train_for_long(
        short_scenario, run_dir, 2, "--eval-episodes", "1", "--record-every", "0"
    )
    deadline = time.monotonic() + 120
    while time.monotonic() < deadline and not (run_dir / "config.toml").is_file():
        time.sleep(0.01)
    proc.send_signal(signal.SIGTERM)
    _, err = proc.communicate(timeout=120)
    assert proc.returncode == 130, err
    assert "Traceback" not in err and "--resume" in err
    done = load_checkpoint(run_dir / "checkpoints" / "latest.pt")["loop"]["decisions"]
    _resume_in_process(run_dir, done + 12)


# the forkserver starting, the workers starting, the first decisions
@pytest.mark.parametrize(
    "delay_s",
    [pytest.param(0.0, marks=pytest.mark.slow), 0.08, pytest.param(0.3, marks=pytest.mark.slow)],
)
def test_group_sigterm_while_the_workers_start_stops_cleanly_and_resumes(
    short_scenario: Path, tmp_path: Path, delay_s: float
) -> None:
    """A batch scheduler's SIGTERM reaches the whole job: the training process, the forkserver
    and the workers while they start. Whenever it lands, a clean stop with a checkpoint (exit
    130, one line, no traceback) that ``--resume`` continues. (Before the forkserver started
    with the signals blocked, delays of 10 to 200 ms killed it, and the run had nothing to
    resume from.)"""
    run_dir = tmp_path / "run"
    proc = _train_for_long(short_scenario, run_dir, 2, "--eval-episodes", "1")
    deadline = time.monotonic() + 120
    while time.monotonic() < deadline and not (run_dir / "config.toml").is_file():
        time.sleep(0.005)
    time.sleep(delay_s)
    os.killpg(proc.pid, signal.SIGTERM)
    _, err = proc.communicate(timeout=120)
    assert proc.returncode == 130, err
    assert "Traceback" not in err and "--resume" in err, err
    assert "stopped at a clean point" in err, err
    latest = run_dir / "checkpoints" / "latest.pt"
    done = load_checkpoint(latest)["loop"]["decisions"]
    _resume_in_process(run_dir, done + 12)
    assert load_checkpoint(latest)["loop"]["decisions"] >= done + 12


def test_resume_of_a_run_that_never_wrote_a_checkpoint_trains_it_from_the_start(
    short_scenario: Path, tmp_path: Path
) -> None:
    """A run killed before its first checkpoint (SIGKILL, power loss) left its config.toml and
    some metrics lines, all before that checkpoint's decision: ``--resume`` trains it from
    decision 0 with the saved configuration, and ends where an unbroken run ends (its lines
    written again, the same). Records past the first checkpoint with no checkpoint left are
    refused instead (tests/data/bad/cases.toml), as nothing could continue them."""
    run_dir = tmp_path / "run"
    args = ["--scenario", str(short_scenario), "--out", str(run_dir), "--seed", "5"]
    args += ["--steps", "24", "--eval-episodes", "1", "--record-every", "0", "--no-progress"]
    args += ["--checkpoint-every", "1000"]  # the first (and only) checkpoint: the end, at 24
    first = main_cli("train", *args, "--set", "hidden=[16]", "--set", "learning_starts=5")
    assert first.returncode == 0, first.stderr
    metrics = run_dir / "metrics.jsonl"
    unbroken = metrics.read_text()
    unbroken_loop = load_checkpoint(run_dir / "checkpoints" / "latest.pt")["loop"]
    for path in (run_dir / "checkpoints").iterdir():
        path.unlink()  # as if killed before the first checkpoint was written, at decision 24
    before = [line for line in unbroken.splitlines(True) if json.loads(line)["step"] < 24]
    assert before
    metrics.write_text("".join(before))
    resumed = main_cli("train", "--resume", str(run_dir), "--no-progress")
    assert resumed.returncode == 0, resumed.stderr
    assert "no checkpoint yet" in resumed.stderr and "decision 0" in resumed.stderr
    assert (run_dir / "metrics.jsonl").read_text() == unbroken
    _assert_same_state(
        load_checkpoint(run_dir / "checkpoints" / "latest.pt")["loop"], unbroken_loop
    )
    # a folder that is not a run at all is still refused in one line
    other = tmp_path / "other"
    other.mkdir()
    refused = main_cli("train", "--resume", str(other))
    assert refused.returncode == 2 and len(refused.stderr.strip().splitlines()) == 1, refused


def test_cli_train_writes_the_run_directory(short_scenario: Path, tmp_path: Path) -> None:
    run_dir = tmp_path / "run"
    done = main_cli(
        "train",
        "--scenario",
        str(short_scenario),
        "--steps",
        "30",
        "--out",
        str(run_dir),
        "--eval-episodes",
        "2",
        "--eval-every",
        "15",
        "--checkpoint-every",
        "10",
        "--record-every",
        "0",
        "--no-progress",
        "--set",
        "hidden=[16]",
        "--set",
        "learning_starts=5",
        "--seed",
        "3",
    )
    assert done.returncode == 0, done.stderr
    assert f"run directory: {run_dir}" in done.stdout and "collision rate" in done.stdout
    assert "[run]" in (run_dir / "config.toml").read_text()
    assert {p.name for p in (run_dir / "checkpoints").iterdir()} >= {
        "latest.pt",
        "step-10.pt",
        "step-20.pt",
        "step-30.pt",
    }
    assert {p.name for p in (run_dir / "eval").iterdir()} == {"step-15.json", "step-30.json"}
    kinds = {
        json.loads(line)["kind"] for line in (run_dir / "metrics.jsonl").read_text().splitlines()
    }
    assert kinds == {"episode", "update", "eval"}
    # an existing run directory is never overwritten
    again = main_cli(
        "train", "--scenario", str(short_scenario), "--steps", "5", "--out", str(run_dir)
    )
    err = again.stderr
    assert again.returncode == 2 and len(err.strip().splitlines()) == 1 and "--resume" in err
    # resuming with a different seed is refused
    conflict = main_cli("train", "--resume", str(run_dir), "--seed", "4", "--steps", "40")
    err = conflict.stderr
    assert conflict.returncode == 2 and "seed" in err and len(err.strip().splitlines()) == 1


def test_resume_is_exact_on_sumo_too(tmp_path: Path) -> None:
    """SUMO runs in a worker process even with one env; its seed pins the episode."""
    straight, split = tmp_path / "straight", tmp_path / "split"
    straight.mkdir()
    split.mkdir()

    def settings(steps: int) -> TrainSettings:
        return TrainSettings(
            scenario="sumo-highway",
            steps=steps,
            seed=3,
            eval_every=0,
            eval_episodes=0,
            record_every=0,
            checkpoint_every=10**6,
        )

    train(settings(30), SMALL_DQN, straight, progress=False)
    train(settings(13), SMALL_DQN, split, progress=False)
    middle = load_checkpoint(split / "checkpoints" / "latest.pt")
    assert all(slot["actions"] for slot in middle["loop"]["slots"])
    train(settings(30), SMALL_DQN, split, resume=middle, progress=False)
    a = load_checkpoint(straight / "checkpoints" / "latest.pt")
    b = load_checkpoint(split / "checkpoints" / "latest.pt")
    _assert_same_state(a["agent_state"], b["agent_state"], "agent")
    _assert_same_state(a["loop"], b["loop"], "loop")


def test_the_schedule_follows_what_the_agent_declares() -> None:
    """``choose_schedule`` reads the agent protocols (``agents/base.py``) and the pool's shape:
    off-policy learners are staggered on groups, overlapped on workers, else lockstep; rollout
    agents play their rollouts in the workers; REINFORCE and evaluation go in lockstep."""
    from types import SimpleNamespace

    from gymnasium import spaces

    from drive_rl.agents.actor_critic import PPO, PPOConfig, Reinforce, ReinforceConfig
    from drive_rl.agents.base import OffPolicyAgent, RolloutAgent
    from drive_rl.agents.dqn import DQN
    from drive_rl.training.lockstep import Lockstep, Overlapped
    from drive_rl.training.loop import choose_schedule
    from drive_rl.training.rollouts import WorkerRollouts
    from drive_rl.training.staggered import Staggered

    obs_space, act_space = spaces.Box(-1.0, 1.0, (4,), np.float32), spaces.Discrete(5)
    dqn = DQN(obs_space, act_space, SMALL_DQN, 0)
    ppo = PPO(obs_space, act_space, PPOConfig(hidden=(8,)), 0)
    reinforce = Reinforce(obs_space, act_space, ReinforceConfig(hidden=(8,)), 0)
    assert isinstance(dqn, OffPolicyAgent) and not isinstance(dqn, RolloutAgent)
    assert isinstance(ppo, RolloutAgent) and not isinstance(ppo, OffPolicyAgent)
    assert not isinstance(reinforce, OffPolicyAgent | RolloutAgent)
    assert isinstance(DQN, OffPolicyAgent) and isinstance(PPO, RolloutAgent)  # classes too

    def schedule(agent, groups: int, workers: bool, learn: bool = True) -> type:  # type: ignore[no-untyped-def]
        pool = SimpleNamespace(
            group_envs=[[g] for g in range(groups)], workers=workers, n_envs=groups
        )
        return type(choose_schedule(SimpleNamespace(agent=agent, pool=pool, learn=learn)))  # type: ignore[arg-type]

    assert schedule(dqn, 2, True) is Staggered
    assert schedule(dqn, 1, True) is Overlapped
    assert schedule(dqn, 1, False) is Lockstep
    assert schedule(ppo, 2, True) is WorkerRollouts and schedule(ppo, 1, False) is WorkerRollouts
    assert schedule(reinforce, 1, True) is Lockstep
    assert (
        schedule(dqn, 1, True, learn=False) is Lockstep
        and schedule(ppo, 1, True, False) is Lockstep
    )
    with pytest.raises(ValueError, match="several groups"):
        schedule(reinforce, 2, True)
