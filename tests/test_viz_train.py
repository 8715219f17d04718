"""Recording through the one training loop: a short `drive-rl train` run, one cut by SIGTERM."""

from __future__ import annotations

import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
from test_viz_recording import ROOT, assert_real_png, read_entities, run_cli, verify


@pytest.fixture(scope="module")
def trained(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, str]:
    run_dir = tmp_path_factory.mktemp("train") / "run"
    done = run_cli(
        "train",
        "--scenario",
        "highway",
        "--agent",
        "dqn",
        "--steps",
        "60",
        "--record-every",
        "2",
        "--eval-every",
        "0",
        "--eval-episodes",
        "1",
        "--out",
        str(run_dir),
        "--no-progress",
    )
    return run_dir, done.stderr if done.returncode else ""


def test_train_run_directory_has_recordings_curves_and_picture(trained, tmp_path: Path) -> None:
    run_dir, error = trained
    assert not error, error
    episodes = sorted((run_dir / "episodes").glob("*.rrd"))
    train = [p for p in episodes if p.name.startswith("train-") and "partial" not in p.name]
    evals = [p for p in episodes if p.name.startswith("eval-")]
    assert train and evals, [p.name for p in episodes]
    assert all(int(p.stem.split("-")[1]) % 2 == 0 for p in train)
    for path in [*episodes, run_dir / "train.rrd"]:
        verify(path)
    entities = read_entities(train[0])
    assert "/agent/q_values" in entities and "/world/vehicles" in entities
    assert len(entities["/agent/q_values"]["step"]) == len(entities["/reward/total"]["step"])
    curves = read_entities(run_dir / "train.rrd")
    for entity in ("/train/return", "/train/collision", "/train/mean_speed_mps", "/eval/return"):
        assert entity in curves, sorted(curves)
    assert_real_png(run_dir / "learning_curve.png")
    out = tmp_path / "replayed.rrd"
    replay = run_cli(
        "replay", str(run_dir), "--episode", train[0].stem.split("-")[1], "--save", str(out)
    )
    assert replay.returncode == 0, replay.stderr
    verify(out)


def test_training_cut_by_sigterm_leaves_valid_recordings(tmp_path: Path) -> None:
    run_dir = tmp_path / "run"
    process = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "drive_rl",
            "train",
            "--scenario",
            "highway",
            "--agent",
            "dqn",
            "--steps",
            "100000",
            "--record-every",
            "1",
            "--eval-every",
            "0",
            "--out",
            str(run_dir),
            "--no-progress",
        ],
        cwd=ROOT,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        deadline = time.monotonic() + 120
        while len(list((run_dir / "episodes").glob("train-*.rrd"))) < 2:
            assert process.poll() is None, process.stderr.read() if process.stderr else ""
            assert time.monotonic() < deadline, "no episode recorded in 120 s"
            time.sleep(0.2)
        process.send_signal(signal.SIGTERM)
        process.wait(timeout=60)
    finally:
        if process.poll() is None:
            process.kill()
    recordings = sorted((run_dir / "episodes").glob("*.rrd"))
    assert len(recordings) >= 2
    for path in recordings:
        verify(path)
    verify(run_dir / "train.rrd")


def test_replay_checkpoint_records_fresh_episodes(trained, tmp_path: Path) -> None:
    run_dir, error = trained
    assert not error, error
    out = tmp_path / "fresh.rrd"
    done = run_cli("replay", "--checkpoint", str(run_dir), "--episodes", "2", "--save", str(out))
    assert done.returncode == 0, done.stderr
    verify(out)
    from rerun.chunk import RrdReader

    assert len(RrdReader(out).recordings()) == 2  # two episodes, two recordings in one file
