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
    scenario, run_dir = trained_run  # 20 decisions done
    args = argparse.Namespace(
        scenario=str(scenario), agent="dqn", steps=20, envs=1, eval_episodes=1
    )
    fresh = trial_command(args, tmp_path / "new", {"lr": "0.001"}, 3)
    assert fresh is not None and fresh[:2] == ["train", "--scenario"] and "lr=0.001" in fresh
    assert trial_command(args, run_dir, {}, 1) is None
    args.steps = 30
    assert trial_command(args, run_dir, {}, 1)[:3] == ["train", "--resume", str(run_dir)]


@pytest.mark.parametrize(
    "given, named",
    [
        (["--agent", "ppo"], "trained with agent = 'dqn', this sweep's trial has agent = 'ppo'"),
        (["--scenario", "merge"], "this sweep's trial has scenario = 'merge'"),
        (["--envs", "2"], "trained with envs = 1, this sweep's trial has envs = 2"),
    ],
)
def test_a_sweep_into_a_folder_of_other_trials_is_refused(
    trained_run, tmp_path: Path, given: list[str], named: str
) -> None:
    """A second sweep of another agent, scenario or env count into the same --out: before, it
    took the first sweep's finished runs for its own trials ("1 already done") and tabulated
    their results as its own."""
    import shutil

    from conftest import main_cli

    scenario, run_dir = trained_run
    out = tmp_path / "sweep"
    shutil.copytree(run_dir, out / "default" / "s1")
    argv = ["sweep", "--scenario", str(scenario), "--seeds", "1", "--steps", "20"]
    assert main_cli(*argv, "--out", str(out)).returncode == 0  # the same trial: done, kept
    done = main_cli(*argv, *given, "--out", str(out))
    lines = done.stderr.strip().splitlines()
    assert done.returncode == 2 and len(lines) == 1, done.stderr
    assert lines[0].startswith(f"drive-rl: error: {out / 'default' / 's1'}: ") and named in lines[0]
    assert lines[0].endswith("give the sweep another --out")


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
