"""Recording through the one training loop: the shared `drive-rl train` run (every 2nd episode
recorded, conftest's ``trained_run``), and one cut by SIGTERM."""

from __future__ import annotations

import signal
import subprocess
import sys
import time
from pathlib import Path

from conftest import main_cli, write_short_scenario
from test_viz_recording import ROOT, assert_real_png, read_entities, verify


def test_train_run_directory_has_recordings_curves_and_picture(trained_run, tmp_path: Path) -> None:
    _, run_dir = trained_run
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
    replay = main_cli(
        "replay", str(run_dir), "--episode", train[0].stem.split("-")[1], "--save", str(out)
    )
    assert replay.returncode == 0, replay.stderr
    verify(out)


def test_training_cut_by_sigterm_leaves_valid_recordings(tmp_path: Path) -> None:
    """A process of its own: the signal is what is tested (5-decision episodes, so that two
    are recorded soon)."""
    run_dir = tmp_path / "run"
    process = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "drive_rl",
            "train",
            "--scenario",
            str(write_short_scenario(tmp_path)),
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


def test_replay_checkpoint_records_fresh_episodes(trained_run, tmp_path: Path) -> None:
    _, run_dir = trained_run
    out = tmp_path / "fresh.rrd"
    done = main_cli("replay", "--checkpoint", str(run_dir), "--episodes", "2", "--save", str(out))
    assert done.returncode == 0, done.stderr
    verify(out)
    from rerun.chunk import RrdReader

    assert len(RrdReader(out).recordings()) == 2  # two episodes, two recordings in one file
