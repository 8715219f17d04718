"""A stop (SIGTERM, Ctrl-C) during a run's evaluation: the budget's checkpoint is kept, the stop
is prompt, and ``--resume`` does the evaluation that is missing and nothing else.

Before: the final evaluation ran with the stop flag unheeded, and the budget's checkpoint was
written only after it, so a scheduler's SIGKILL after its SIGTERM lost everything since the last
periodic checkpoint; a periodic evaluation ignored the stop too. The real CLI in a subprocess,
real highway-env; each test waits for a file the evaluation writes (its first recorded episode),
never for a time, and the evaluation asked for is one no test could wait for.
"""

from __future__ import annotations

import json
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import pytest
from conftest import assert_same_run, main_cli

from drive_rl.training.checkpoint import load_checkpoint

LONG_EVAL = "5000"  # episodes: never done within a test's limits
STOP_LIMIT_S = 300.0  # a bound on a wait, not a timing: a hang fails instead of blocking CI
SMALL = ["--set", "hidden=[16]"]


def _train(scenario: Path, run_dir: Path, agent: str, envs: int, *extra: str) -> Any:
    args = ["--scenario", str(scenario), "--agent", agent, "--envs", str(envs), "--seed", "2"]
    args += ["--steps", "20", "--checkpoint-every", "10", "--record-every", "0"]
    args += ["--eval-episodes", LONG_EVAL, "--out", str(run_dir), "--no-progress", *SMALL, *extra]
    if agent == "dqn":
        args += ["--set", "learning_starts=5"]
    else:  # a3c: two actor-learners, short rollouts
        args += ["--set", "n_steps=4"]
    return subprocess.Popen(
        [sys.executable, "-m", "drive_rl", "train", *args],
        start_new_session=True,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
        text=True,
        env={**os.environ, "PYTHONUNBUFFERED": "1"},
    )


def _stop_once_evaluating(proc: Any, run_dir: Path, prefix: str) -> str:
    """SIGTERM once the evaluation ``prefix`` recorded its first episode; its stderr, after
    checking that it stopped by the signal, one line, in time."""
    deadline = time.monotonic() + STOP_LIMIT_S
    try:
        while not any((run_dir / "episodes").glob(f"{prefix}*.rrd")):
            assert proc.poll() is None, proc.communicate()
            assert time.monotonic() < deadline, "the evaluation never began"
            time.sleep(0.05)
        proc.send_signal(signal.SIGTERM)
        _, err = proc.communicate(timeout=STOP_LIMIT_S)  # before: 5000 episodes first
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait()
    assert proc.returncode == 130, err
    assert "Traceback" not in err and "stopped at a clean point" in err, err
    return str(err)


def _records(run_dir: Path, kind: str) -> list[dict[str, Any]]:
    lines = (run_dir / "metrics.jsonl").read_text().splitlines()
    return [r for r in map(json.loads, lines) if r["kind"] == kind]


@pytest.mark.parametrize(
    "agent, envs",
    # the two-env schedule's and A3C's drivers in the slow run (a process and a training each):
    # the one loop's in the default run
    [
        ("dqn", 1),
        pytest.param("dqn", 2, marks=pytest.mark.slow),
        pytest.param("a3c", 1, marks=pytest.mark.slow),
    ],
)
def test_a_stop_during_the_final_evaluation_keeps_the_budget_and_resume_only_evaluates(
    short_scenario: Path, tmp_path: Path, agent: str, envs: int
) -> None:
    """The budget's checkpoint is on disk before the final evaluation begins; a SIGTERM during
    it stops the run at once (exit 130); ``--resume`` runs that evaluation alone (no decision
    more, one ``eval`` record) and a second says the run is done; a kill before the final
    latest.pt does not double the record. One run driver for the episode loop, its two-env
    schedule and A3C's workers."""
    run_dir = tmp_path / "run"
    proc = _train(short_scenario, run_dir, agent, envs, "--eval-every", "0")
    _stop_once_evaluating(proc, run_dir, "eval-step-")
    latest = run_dir / "checkpoints" / "latest.pt"
    stopped = load_checkpoint(latest)
    done = stopped["loop"]["decisions"]
    assert done >= 20 and (run_dir / "checkpoints" / f"step-{done}.pt").is_file()
    assert _records(run_dir, "eval") == [] and not (run_dir / "eval").exists()
    episodes = _records(run_dir, "episode")

    resumed = main_cli("train", "--resume", str(run_dir), "--eval-episodes", "1", "--no-progress")
    assert resumed.returncode == 0, resumed.stderr
    assert "final evaluation was stopped before it was done: running it" in resumed.stderr
    assert [r["step"] for r in _records(run_dir, "eval")] == [done]
    assert _records(run_dir, "episode") == episodes  # nothing trained
    final = load_checkpoint(latest)
    assert final["loop"] == stopped["loop"] and final["train"]["counters"]["last_eval"] == done
    assert json.loads((run_dir / "eval" / f"step-{done}.json").read_text())["step"] == done

    again = main_cli("train", "--resume", str(run_dir), "--no-progress")
    assert again.returncode == 0 and "already trained" in again.stdout, again
    assert len(_records(run_dir, "eval")) == 1

    # a SIGKILL after the evaluation's eval line, before latest.pt recorded it, leaves the
    # budget's checkpoint written before it: the resume evaluates again, one eval record stays
    folder = run_dir / "checkpoints"
    assert load_checkpoint(folder / f"step-{done}.pt")["train"]["counters"]["last_eval"] != done
    shutil.copy(folder / f"step-{done}.pt", latest)
    killed = main_cli("train", "--resume", str(run_dir), "--no-progress")
    assert killed.returncode == 0, killed.stderr
    assert [r["step"] for r in _records(run_dir, "eval")] == [done]


def test_a_stop_during_a_periodic_evaluation_is_prompt_and_resume_ends_as_unbroken(
    short_scenario: Path, tmp_path: Path
) -> None:
    """A SIGTERM during the evaluation at decision 10: a prompt stop with the checkpoint at 10,
    nothing of the evaluation written; ``--resume`` evaluates at 10 first, then trains on, and
    ends as a run never stopped (the same agent, loop and episodes; one ``eval`` per step)."""
    run_dir = tmp_path / "run"
    proc = _train(short_scenario, run_dir, "dqn", 1, "--eval-every", "10")
    _stop_once_evaluating(proc, run_dir, "eval-step-10-")
    folder = run_dir / "checkpoints"
    assert load_checkpoint(folder / "latest.pt")["loop"]["decisions"] == 10
    assert (folder / "step-10.pt").is_file() and _records(run_dir, "eval") == []

    tail = ["--eval-episodes", "1", "--no-progress"]
    resumed = main_cli("train", "--resume", str(run_dir), *tail)
    assert resumed.returncode == 0, resumed.stderr
    assert [r["step"] for r in _records(run_dir, "eval")] == [10, 20]

    straight = tmp_path / "straight"
    args = ["--scenario", str(short_scenario), "--seed", "2", "--steps", "20", *tail]
    args += ["--checkpoint-every", "10", "--eval-every", "10", "--record-every", "0"]
    unbroken = main_cli(
        "train", *args, "--out", str(straight), *SMALL, "--set", "learning_starts=5"
    )
    assert unbroken.returncode == 0, unbroken.stderr
    assert_same_run(straight, run_dir)
    assert [r["step"] for r in _records(straight, "eval")] == [10, 20]
