"""The SUMO benchmarks in tools/ still run (not their timings), each as the subprocess a user
starts: they compare fresh processes. A file of their own beside tests/test_tools.py, so that
the two run side by side under ``--dist loadfile`` (together they were the slow run's longest
file)."""

from __future__ import annotations

import pytest
from test_tools import TOOLS, _run


@pytest.mark.slow  # 9 s
def test_bench_sumo_runs() -> None:
    out = _run(
        str(TOOLS / "bench_sumo.py"),
        "--decisions",
        "10",
        "--runs",
        "1",
        "--scenario",
        "sumo-highway",
        "--replay",
        "--split",
    )
    assert "DrivingEnv" in out and "AsyncVectorEnv 2 envs" in out and "training pool" in out
    assert "replaying the env's maneuvers" in out and "the chunks' lockstep allows" in out
    assert "CPU a decision (--split), SUMO's step + the rest: raw loop" in out
    assert "the same work as the 1 worker's" in out and "beside a second such process" in out


REPLAY_ARGS = ("--one", "replay", "--scenario", "sumo-arterial", "--decisions", "4", "--seed", "0")


@pytest.mark.slow  # 3 s
def test_bench_sumo_replay_resets_where_the_env_reset() -> None:
    """The replaying raw loop plays each of the env's episodes from the state the env's
    started from: it resets where the env did (untimed, as the env's), not only re-adding its
    ego where it arrived in a simulation going on from the first episode."""
    import json
    import subprocess
    import sys

    side = subprocess.run(
        [sys.executable, str(TOOLS / "bench_sumo.py"), *REPLAY_ARGS],
        input="0 4 1 1 1 1 ; 2\n",  # four IDLE decisions, the env's reset after the second
        capture_output=True,
        text=True,
        timeout=120,
        check=True,
    )
    answers = [json.loads(line[7:]) for line in side.stdout.splitlines() if line[:7] == "answer "]
    (_wall, _cpu, resets_s, _carried, _resets, _sumo_s), counts = answers
    assert resets_s > 0 and counts["episodes"] == 2


@pytest.mark.slow  # a whole training command, three times
def test_bench_sumo_train_runs_the_command_and_compares_its_metrics() -> None:
    out = _run(
        str(TOOLS / "bench_sumo_train.py"),
        *("--scenario", "sumo-highway", "--envs", "1", "--steps", "20"),
    )
    assert "decisions/s" in out and "metrics.jsonl identical across the runs" in out
    assert "ms a decision: the parent" in out and "workers" in out


@pytest.mark.slow  # 27 s at load 10
def test_bench_sumo_resets_pairs_the_same_episodes() -> None:
    out = _run(
        str(TOOLS / "bench_sumo_resets.py"),
        *("--warmup-s", "20", "--runs", "2", "--resets", "2"),
        *("--decisions", "20", "--episode-decisions", "8"),
    )
    # both sides played the env's episodes (20 decisions, reset after 8: 2 resets), paired,
    # the order alternating episode by episode (the episodes planned first); ratios run by run
    # and pooled
    assert "the same 2 resets and 20 decisions on both sides" in out and "per CPU-second" in out
    assert "in order: " in out and "pooled over the runs" in out
