"""Runs that survive faults: an env worker killed with SIGKILL mid-training, a full disk.

Real workers, real highway-env and libsumo, the real DQN and PPO. A worker is killed from a
training hook at a chosen decision (deterministic, unlike a timer); the pool replaces it and
replays its episode, so the run must equal one that was never killed, bit for bit, and count
the restart in metrics.jsonl. A worker that keeps dying stops the run with one line.
"""

from __future__ import annotations

import json
import multiprocessing
import os
import signal
from pathlib import Path
from typing import Any

import pytest
from conftest import assert_same_run, write_short_scenario

from drive_rl.agents.dqn import DQNConfig
from drive_rl.training.hooks import RunOutputs
from drive_rl.training.train import TrainSettings, train

AGENTS: dict[str, Any] = {
    "dqn": DQNConfig(
        hidden=(16,), buffer_size=200, batch_size=8, learning_starts=10, epsilon_decay_steps=40
    ),
}


def _ppo_config() -> Any:
    from drive_rl.agents.registry import get_agent

    config_cls, _ = get_agent("ppo")
    return config_cls(hidden=(16,), n_steps=8, n_epochs=1, minibatch_size=8)


class KillWorker:
    """A training hook that SIGKILLs one env worker (the last started) at its ``at``-th step
    call; ``at`` None: kills nothing (the run to compare with)."""

    def __init__(self, at: int | None) -> None:
        self.at, self.steps, self.killed = at, 0, 0

    def keeps(self, episode: int) -> bool:
        return False

    def episode_start(self, *args: Any) -> None:
        pass

    def step(self, *args: Any) -> None:
        self.steps += 1
        if self.steps == self.at:
            workers = [p for p in multiprocessing.active_children() if p.name.startswith("Worker")]
            os.kill(workers[-1].pid, signal.SIGKILL)  # type: ignore[arg-type]
            self.killed += 1

    def episode_end(self, *args: Any) -> None:
        pass

    def close(self) -> None:
        pass


def _train(scenario: str, agent: str, config: Any, out: Path, envs: int, kill_at: int | None):
    settings = TrainSettings(
        scenario=scenario,
        agent=agent,
        steps=40,
        seed=3,
        envs=envs,
        checkpoint_every=10**6,
        eval_every=0,
        eval_episodes=0,
        record_every=1,
        log_every=10,
    )
    out.mkdir()
    hook = KillWorker(kill_at)
    outputs = RunOutputs(episode_recorder=lambda *args: hook)
    train(settings, config, out, progress=False, outputs=outputs)
    assert hook.killed == (kill_at is not None)
    return [json.loads(line) for line in (out / "metrics.jsonl").read_text().splitlines()]


@pytest.fixture(scope="session")
def straight_dqn(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, list[dict[str, Any]]]:
    """The DQN run on 2 local workers, never killed, that the killed runs (here and on Ray,
    tests/test_ray.py) must equal: its run directory and metrics records."""
    root = tmp_path_factory.mktemp("straight")
    scenario = write_short_scenario(root)
    return root / "run", _train(str(scenario), "dqn", AGENTS["dqn"], root / "run", 2, None)


@pytest.mark.parametrize(
    "agent",
    ["dqn", pytest.param("ppo", marks=pytest.mark.slow)],  # ppo: two runs of its own
)
def test_a_killed_worker_is_replaced_and_the_run_is_unchanged(
    agent: str,
    short_scenario: Path,
    tmp_path: Path,
    capfd: pytest.CaptureFixture[str],
    request: pytest.FixtureRequest,
) -> None:
    """DQN on 2 envs in staggered groups, PPO with its rollouts played in the 2 workers."""
    config = AGENTS["dqn"] if agent == "dqn" else _ppo_config()
    if agent == "dqn":
        straight_dir, straight = request.getfixturevalue("straight_dqn")
    else:
        straight_dir = tmp_path / "straight"
        straight = _train(str(short_scenario), agent, config, straight_dir, 2, None)
    killed = _train(str(short_scenario), agent, config, tmp_path / "killed", 2, 13)
    restarts = [r for r in killed if r["kind"] == "worker_restart"]
    assert len(restarts) == 1, killed
    assert "SIGKILL" in restarts[0]["reason"]
    assert restarts[0]["failures_in_a_row"] == 1
    assert [r for r in killed if r["kind"] != "worker_restart"] == straight
    assert_same_run(straight_dir, tmp_path / "killed")
    err = capfd.readouterr().err
    assert "short-highway" in err and "restarting it" in err and "Traceback" not in err


def test_a_killed_sumo_worker_is_replaced(tmp_path: Path) -> None:
    """DQN on one SUMO env (its worker process, overlapped schedule)."""
    records = _train("sumo-highway", "dqn", AGENTS["dqn"], tmp_path / "sumo", 1, 7)
    restarts = [r for r in records if r["kind"] == "worker_restart"]
    assert len(restarts) == 1 and restarts[0]["envs"] == [0]
    assert restarts[0]["replayed_decisions"] >= 1
    assert (tmp_path / "sumo" / "checkpoints" / "step-40.pt").is_file()


def test_a_worker_that_keeps_dying_stops_the_run_with_one_line(short_scenario: Path) -> None:
    from drive_rl.traffic.scenario import load_scenario
    from drive_rl.training import recovery as recovery_module
    from drive_rl.training.local_pool import LocalPool
    from drive_rl.training.recovery import WorkerFailed

    pool = LocalPool(load_scenario(short_scenario), 2, groups=2)
    try:
        pool.reset({0: 1, 1: 2})
        start_workers = pool._new_workers

        def stillborn(group: int) -> Any:  # every new worker dies at once
            vector = start_workers(group)
            for process in vector.processes:
                os.kill(process.pid, signal.SIGKILL)  # type: ignore[arg-type]
                process.join()
            return vector

        pool._new_workers = stillborn  # type: ignore[method-assign]
        worker = pool.vectors[1].processes[0]  # type: ignore[attr-defined]
        os.kill(worker.pid, signal.SIGKILL)
        worker.join()
        with pytest.raises(WorkerFailed) as failed:
            pool.step(pool.action_space.sample() * 0 + [1, 1])
        message = str(failed.value)
        assert "\n" not in message and "short-highway" in message
        assert f"{recovery_module.MAX_FAILURES} times in a row" in message
        assert len(pool.take_restarts()) == recovery_module.MAX_FAILURES
    finally:
        pool.close()


@pytest.fixture
def small_disk(tmp_path: Path):  # type: ignore[no-untyped-def]
    """A 3 MB tmpfs (root only), unmounted after the test."""
    import shutil
    import subprocess

    disk = tmp_path / "disk"
    disk.mkdir()
    if os.geteuid() != 0 or shutil.which("mount") is None:
        pytest.skip("mounting a small tmpfs needs root")
    mounted = subprocess.run(["mount", "-t", "tmpfs", "-o", "size=3m", "tmpfs", str(disk)])
    if mounted.returncode != 0:
        pytest.skip("cannot mount a tmpfs here")
    try:
        yield disk
    finally:
        subprocess.run(["umount", "-l", str(disk)], check=False)


def test_a_full_disk_stops_with_one_line_and_the_run_resumes(
    small_disk: Path, short_scenario: Path, tmp_path: Path
) -> None:
    """Checkpoints of about 1 MB every 10 decisions on 3 MB: the third write finds it full."""
    import shutil

    from conftest import main_cli

    from drive_rl.training.checkpoint import load_checkpoint, newest_checkpoint

    run = small_disk / "run"
    done = main_cli(
        "train", "--scenario", str(short_scenario), "--agent", "dqn", "--steps", "200",
        "--checkpoint-every", "10", "--eval-every", "0", "--eval-episodes", "0",
        "--record-every", "0", "--out", str(run), "--no-progress",
    )  # fmt: skip
    assert done.returncode == 2, done.stderr
    lines = done.stderr.strip().splitlines()
    assert lines[-1].startswith(f"drive-rl: error: {run}") and "no space left" in lines[-1]
    assert "Traceback" not in done.stderr
    assert not [p for p in run.rglob("*") if ".tmp-" in p.name]  # no half-written file left
    _, state = newest_checkpoint(run / "checkpoints")  # the last good one loads
    assert state["loop"]["decisions"] > 0
    roomy = tmp_path / "roomy"
    shutil.copytree(run, roomy)
    resumed = main_cli("train", "--resume", str(roomy), "--steps", "60", "--no-progress")
    assert resumed.returncode == 0, resumed.stderr
    assert "no checkpoint yet" not in resumed.stderr
    assert load_checkpoint(roomy / "checkpoints" / "latest.pt")["loop"]["decisions"] == 60


def test_a_replayed_episode_keeps_the_snapshots_a_recorder_asked_for(short_scenario: Path) -> None:
    from drive_rl.traffic.scenario import load_scenario
    from drive_rl.training.local_pool import LocalPool

    pool = LocalPool(load_scenario(short_scenario), 2, groups=2)
    try:
        pool.reset({0: 1, 1: 2}, snapshots={0: False, 1: True})
        pool.step([1, 1])
        worker = pool.vectors[1].processes[0]  # type: ignore[attr-defined]
        os.kill(worker.pid, signal.SIGKILL)
        worker.join()
        *_, infos = pool.step([1, 1])
        assert "snapshot" in infos[1] and "snapshot" not in infos[0]
        assert pool.take_restarts()[0]["replayed_decisions"] == 1
    finally:
        pool.close()


def test_a_hung_worker_is_taken_for_lost_after_the_wait_limit(
    short_scenario: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """A worker stopped (SIGSTOP) is replaced after $DRIVE_RL_STEP_LIMIT_S (1 s here; 300 s,
    the default, stalled every env of a run for 5 minutes)."""
    from drive_rl.errors import UserError
    from drive_rl.traffic.scenario import load_scenario
    from drive_rl.training.local_pool import LocalPool
    from drive_rl.training.recovery import step_limit_s

    for bad in ("abc", "0", "-5", "nan", "inf"):
        monkeypatch.setenv("DRIVE_RL_STEP_LIMIT_S", bad)
        with pytest.raises(UserError, match="DRIVE_RL_STEP_LIMIT_S="):
            step_limit_s()
    monkeypatch.setenv("DRIVE_RL_STEP_LIMIT_S", "1")
    pool = LocalPool(load_scenario(short_scenario), 2, groups=2)
    try:
        pool.reset({0: 1, 1: 2})
        pool.step([1, 1])
        os.kill(pool.vectors[1].processes[0].pid, signal.SIGSTOP)  # type: ignore[attr-defined]
        pool.step([3, 3])  # group 1 does not answer: killed, rebuilt, replayed, stepped again
        restarts = pool.take_restarts()
        assert len(restarts) == 1 and "did not answer within 1 s" in restarts[0]["reason"]
        assert restarts[0]["envs"] == [1] and restarts[0]["replayed_decisions"] == 1
    finally:
        pool.close()


# --- prompt, clean exits on SIGTERM (issue 31) ------------------------------------------------
def _group(pgid: int) -> list[tuple[int, str]]:
    """(pid, command name) of the processes of process group ``pgid``."""
    found = []
    for entry in Path("/proc").iterdir():
        try:
            fields = (entry / "stat").read_text().rsplit(")", 1)[1].split()
            name = (entry / "comm").read_text().strip()
        except (OSError, IndexError):
            continue  # not a process, or gone meanwhile
        if entry.name.isdigit() and int(fields[2]) == pgid:
            found.append((int(entry.name), name))
    return found


def _start(*args: str, cwd: Path, env: dict[str, str] | None = None) -> Any:
    import subprocess
    import sys

    return subprocess.Popen(
        [sys.executable, "-m", "drive_rl", *args],
        cwd=cwd,
        env={**os.environ, **(env or {})},
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
        text=True,
        start_new_session=True,  # its own group: what is left of it can be found (and killed)
    )


def _wait_for(condition: Any, limit_s: float = 120.0) -> None:
    import time

    deadline = time.monotonic() + limit_s
    while not condition():
        assert time.monotonic() < deadline, "timed out"
        time.sleep(0.05)


def test_sigterm_to_scenario_check_stops_it_and_its_sumo_child(tmp_path: Path) -> None:
    """``timeout`` sends SIGTERM to the command only: its ``sumo`` child went on running
    (orphaned, 100 % CPU) before; now the check stops, the child with it, and says one line."""
    import time

    check = _start("scenario", "check", "sumo-arterial", cwd=tmp_path)
    try:
        _wait_for(lambda: any(name == "sumo" for _, name in _group(check.pid)))
        check.send_signal(signal.SIGTERM)
        t0 = time.monotonic()
        _, err = check.communicate(timeout=30)
        assert time.monotonic() - t0 < 10
        assert check.returncode == 130 and err.strip() == "drive-rl: stopped (SIGTERM)", err
        time.sleep(0.5)
        assert _group(check.pid) == []  # no sumo left
    finally:
        for pid, _ in _group(check.pid):
            os.kill(pid, signal.SIGKILL)


_TOOL_LOOP = """
import signal, sys
from drive_rl.cli import Terminated, _stop_again_when_swallowed, _terminated
from drive_rl.errors import ScenarioError
from drive_rl.traffic.sumo_files import run_tool
signal.signal(signal.SIGTERM, _terminated)
sys.unraisablehook = _stop_again_when_swallowed
print("ready", flush=True)
try:
    while True:
        try:
            run_tool(["sleep", "30"], "a tool", timeout_s=0.003)
        except ScenarioError:
            pass
except Terminated:
    sys.exit(130)
"""


def test_sigterm_at_any_moment_of_a_tool_run_stops_it_with_its_child(tmp_path: Path) -> None:
    """The CI failure above, made likely: a tool started and killed (its time limit) every few
    ms, SIGTERM at spread moments. It landed inside ``Popen()`` after the fork, or inside
    ``kill()`` before the kill, 4-6 times in 60 before, and the child ran on; or in a weakref
    callback of the import system, where it was swallowed and the process ran on (1 in 150)."""
    import subprocess
    import sys
    import time

    for trial in range(8):
        loop = subprocess.Popen(
            [sys.executable, "-c", _TOOL_LOOP],
            cwd=tmp_path,
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
            start_new_session=True,
        )
        try:
            assert loop.stdout is not None and loop.stdout.readline() == "ready\n"
            time.sleep(0.01 + 0.025 * trial)
            loop.send_signal(signal.SIGTERM)
            _, err = loop.communicate(timeout=20)
            assert loop.returncode == 130, err
            time.sleep(0.05)
            assert _group(loop.pid) == [], f"trial {trial}: a child left"
        finally:
            for pid, _ in _group(loop.pid):
                os.kill(pid, signal.SIGKILL)
            if loop.returncode is None:
                loop.kill()


_HALF_BUILT = """
import argparse, os, signal, sys, time
from drive_rl import cli

class HalfBuilt:  # as rerun's RecordingStream: its finaliser reads what its __init__ sets last
    def __init__(self):
        os.kill(os.getpid(), signal.SIGTERM)
        time.sleep(5)
        self.inner = 1

    def __del__(self):
        self.inner

def command(args):
    HalfBuilt()
    return 0

parser = argparse.ArgumentParser()
parser.set_defaults(handler=command, command="half-built")
cli.build_parser = lambda: parser
sys.exit(cli.main([]))
"""


def test_a_stop_inside_an_init_whose_finaliser_then_fails_still_says_one_line(
    tmp_path: Path,
) -> None:
    """The CI failure of a SIGTERM'd eval that was recording: the signal landed inside rerun's
    ``RecordingStream.__init__``; the half-built stream's ``__del__`` raised AttributeError
    when the traceback let it go, and Python printed its "Exception ignored" after the line."""
    import subprocess
    import sys

    done = subprocess.run(
        [sys.executable, "-c", _HALF_BUILT],
        cwd=tmp_path,
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert done.returncode == 130
    assert done.stderr.strip() == "drive-rl: stopped (SIGTERM)", done.stderr


@pytest.mark.slow  # 16 s: two commands started and stopped
def test_sigterm_to_eval_and_replay_stops_them_in_one_line(
    tmp_path: Path,
    straight_dqn: tuple[Path, list[dict[str, Any]]],
) -> None:
    """Each stopped once it records (an episode's .rrd in its folder or its temp folder): exit
    130 within seconds, one line, no worker and no temp folder left."""
    import time

    run, _ = straight_dqn
    scratch = tmp_path / "tmp"
    for command in (
        ["eval", str(run), "--episodes", "50", "--record", str(tmp_path / "rec")],
        ["replay", "--checkpoint", str(run), "--episodes", "50", "--save", str(tmp_path / "r.rrd")],
    ):
        scratch.mkdir()
        process = _start(*command, cwd=tmp_path, env={"TMPDIR": str(scratch)})
        try:
            _wait_for(
                lambda: any(tmp_path.rglob("*.rrd")) or process.poll() is not None  # noqa: B023
            )
            process.send_signal(signal.SIGTERM)
            t0 = time.monotonic()
            _, err = process.communicate(timeout=60)
            assert time.monotonic() - t0 < 20, command
            assert process.returncode == 130, (command, err)
            assert err.strip().splitlines()[-1] == "drive-rl: stopped (SIGTERM)", err
            assert "Traceback" not in err
            time.sleep(0.5)
            assert _group(process.pid) == []  # no worker left
            assert list(scratch.iterdir()) == []  # no temp folder left
        finally:
            for pid, _ in _group(process.pid):
                os.kill(pid, signal.SIGKILL)
        scratch.rmdir()
        for recording in tmp_path.rglob("*.rrd"):
            recording.unlink()


def test_sigterm_to_sweep_stops_its_running_trials(short_scenario: Path, tmp_path: Path) -> None:
    """SIGTERM to the sweep alone: its trial (a ``drive-rl train`` process) was left running
    before; now each gets SIGTERM, and the sweep ends with one line, nothing left."""
    import time

    sweep = _start(
        "sweep", "--scenario", str(short_scenario), "--seeds", "0", "--steps", "100000",
        "--eval-episodes", "1", "--out", str(tmp_path / "sweep"), cwd=tmp_path,
    )  # fmt: skip
    try:
        _wait_for(lambda: len(_group(sweep.pid)) > 1)  # its trial runs
        sweep.send_signal(signal.SIGTERM)
        t0 = time.monotonic()
        _, err = sweep.communicate(timeout=90)
        assert time.monotonic() - t0 < 70
        assert sweep.returncode == 130, err
        assert err.strip().splitlines()[-1] == "drive-rl: stopped (SIGTERM)", err
        time.sleep(0.5)
        assert _group(sweep.pid) == []
    finally:
        for pid, _ in _group(sweep.pid):
            os.kill(pid, signal.SIGKILL)


def test_workers_of_a_killed_trainer_end_quietly(short_scenario: Path, tmp_path: Path) -> None:
    """SIGKILL to the trainer: its workers printed two BrokenPipe tracebacks each before; now
    they end without a word, and none outlives it. (A trainer killed so leaves the folder of
    its forkserver's socket, multiprocessing's ``pymp-*``, in $TMPDIR: here a folder of the
    test's own, removed after it, not the machine's /tmp, where each run of the suite left one.
    It is made directly in the system's temporary folder: under tmp_path the socket's path can
    pass AF_UNIX's 107 characters.)"""
    import shutil
    import tempfile
    import time

    run, scratch = tmp_path / "run", Path(tempfile.mkdtemp(prefix="drive-rl-test-"))
    trainer = _start(
        "train", "--scenario", str(short_scenario), "--envs", "2", "--steps", "100000",
        "--eval-episodes", "0", "--record-every", "0", "--no-progress", "--out", str(run),
        cwd=tmp_path, env={"TMPDIR": str(scratch)},
    )  # fmt: skip
    try:
        _wait_for(lambda: (run / "metrics.jsonl").is_file() or trainer.poll() is not None)
        trainer.kill()
        _, err = trainer.communicate(timeout=60)  # (its workers share the stderr pipe)
        _wait_for(lambda: _group(trainer.pid) == [], limit_s=30)
        time.sleep(0.5)
        assert "Traceback" not in err and "BrokenPipeError" not in err, err
    finally:
        for pid, _ in _group(trainer.pid):
            os.kill(pid, signal.SIGKILL)
        shutil.rmtree(scratch, ignore_errors=True)


_LIBSUMO_FAILS_IN_THE_WORKER = """
import functools
import gymnasium as gym
import numpy as np
from drive_rl.training.local_pool import _raise_worker_errors
from drive_rl.training.worker_env import quiet_worker


class Failing(gym.Env):
    observation_space = gym.spaces.Box(-1.0, 1.0, (2,), np.float32)
    action_space = gym.spaces.Discrete(2)

    def reset(self, *, seed=None, options=None):
        import libsumo

        libsumo.vehicle.getSpeed("ego")  # no simulation loaded: libsumo's FatalTraCIError


if __name__ == "__main__":
    vector = gym.vector.AsyncVectorEnv([Failing], context="forkserver", worker=quiet_worker)
    vector._raise_if_errors = functools.partial(_raise_worker_errors, vector)
    try:
        vector.reset(seed=0)
    except Exception as error:
        print(type(error).__name__, "|", error)
    vector.close(terminate=True)
"""


def test_a_libsumo_error_in_a_worker_reaches_the_trainer(tmp_path: Path) -> None:
    """A real libsumo exception raised in a pool's worker (they hold a SWIG pointer and cannot
    be pickled): it reaches the trainer as a WorkerError with its type and message. Before, the
    worker's error queue failed to pickle it and the trainer waited for the report for good."""
    import subprocess
    import sys

    script = tmp_path / "fails.py"
    script.write_text(_LIBSUMO_FAILS_IN_THE_WORKER)
    done = subprocess.run(
        [sys.executable, str(script)], capture_output=True, text=True, timeout=60, check=False
    )
    assert done.returncode == 0, done.stderr[-2000:]
    kind, _, message = done.stdout.strip().splitlines()[-1].partition(" | ")
    assert kind == "WorkerError", done.stdout
    assert message == "libsumo.libsumo.FatalTraCIError: A network was not yet constructed."
