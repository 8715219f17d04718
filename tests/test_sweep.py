"""``drive-rl sweep``: the grid and seeds it reads, the interval it reports, which trials it
runs again; one real sweep of 2 settings x 2 seeds (slow: four training processes)."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import pytest

from drive_rl.commands.sweep import bootstrap_interval, parse_grid, parse_seeds, trial_command
from drive_rl.errors import UserError


def test_seeds_and_grid() -> None:
    assert parse_seeds("0-4") == [0, 1, 2, 3, 4]
    assert parse_seeds("3,0-1,3") == [0, 1, 3]
    with pytest.raises(UserError, match="--seeds x"):
        parse_seeds("x")
    grid = parse_grid(["lr=0.001,0.0005", "hidden=[16,16],[32]"])
    assert grid == [
        {"lr": "0.001", "hidden": "[16,16]"},
        {"lr": "0.001", "hidden": "[32]"},
        {"lr": "0.0005", "hidden": "[16,16]"},
        {"lr": "0.0005", "hidden": "[32]"},
    ]
    with pytest.raises(UserError, match="not a TOML value"):
        parse_grid(["lr=fast"])


def test_bootstrap_interval_holds_the_mean() -> None:
    mean, low, high = bootstrap_interval([1.0, 2.0, 3.0, 4.0])
    assert mean == 2.5 and 1.0 <= low < mean < high <= 4.0
    assert bootstrap_interval([7.0]) == (7.0, 7.0, 7.0)


def test_a_trial_is_fresh_resumed_or_skipped(tmp_path: Path, trained_run) -> None:  # type: ignore[no-untyped-def]
    args = argparse.Namespace(scenario="highway", agent="dqn", steps=20, envs=1, eval_episodes=1)
    fresh = trial_command(args, tmp_path / "new", {"lr": "0.001"}, 3)
    assert fresh is not None and fresh[:2] == ["train", "--scenario"] and "lr=0.001" in fresh
    _, run_dir = trained_run  # 20 decisions done
    assert trial_command(args, run_dir, {}, 1) is None
    args.steps = 30
    assert trial_command(args, run_dir, {}, 1)[:3] == ["train", "--resume", str(run_dir)]


@pytest.mark.slow
def test_a_sweep_of_two_settings_and_two_seeds_gives_the_table(
    short_scenario: Path, tmp_path: Path
) -> None:
    from conftest import main_cli

    out = tmp_path / "sweep"
    args = [
        "sweep",
        "--scenario",
        str(short_scenario),
        "--seeds",
        "0-1",
        "--set",
        "lr=0.001,0.0005",
    ]
    args += ["--set", "hidden=[16]", "--steps", "20", "--eval-episodes", "2", "--jobs", "2"]
    done = main_cli(*args, "--out", str(out))
    assert done.returncode == 0, done.stderr
    assert "| lr=0.001_hidden=-16- |" in done.stdout and "bootstrap" in done.stdout
    report = json.loads((out / "sweep.json").read_text())
    assert [s["metrics"]["return"]["seeds"] for s in report["settings"]] == [2, 2]
    assert (out / "sweep.png").is_file()
    again = main_cli(*args, "--out", str(out))
    assert "(4 already done)" in again.stderr
