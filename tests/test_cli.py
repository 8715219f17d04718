"""The CLI skeleton: fast imports (a process of its own each), help, scenario list, one-line
errors with exit code 2."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest
from conftest import main_cli

HEAVY = ("torch", "highway_env", "libsumo", "rerun", "traci", "sumolib", "matplotlib")


def test_importing_the_cli_imports_no_heavy_dependency() -> None:
    code = (
        "import sys, drive_rl.cli\n"
        "p = drive_rl.cli.build_parser()\n"
        f"print([m for m in {HEAVY!r} if m in sys.modules])\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "[]"


def test_help_lists_the_commands() -> None:
    result = main_cli("--help")
    assert result.returncode == 0
    for command in ("scenario", "train", "eval", "replay", "quickstart"):
        assert command in result.stdout


def test_help_does_not_import_heavy_dependencies() -> None:
    code = (
        "import sys, runpy\n"
        "sys.argv = ['drive-rl', '--help']\n"
        "try:\n    runpy.run_module('drive_rl', run_name='__main__')\n"
        "except SystemExit:\n    pass\n"
        f"print('HEAVY', [m for m in {HEAVY!r} if m in sys.modules])\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert "HEAVY []" in out.stdout


def test_scenario_list_shows_shipped_scenarios() -> None:
    result = main_cli("scenario", "list")
    assert result.returncode == 0, result.stderr
    names = [line.split()[0] for line in result.stdout.splitlines()]
    assert {"highway", "merge", "roundabout"} <= set(names)


def test_unknown_flag_is_one_line_exit_2() -> None:
    result = main_cli("train", "--stepz", "3")
    assert result.returncode == 2
    assert result.stderr.count("\n") == 1 and "--stepz" in result.stderr


@pytest.mark.parametrize(
    ("extra", "needle"),
    [
        ("colour = 'red'\n", "unknown key 'colour'"),
        ("[episode]\nduration_s = 'ten'\n", "episode.duration_s"),
    ],
)
def test_bad_scenario_key_is_one_line_exit_2(tmp_path: Path, extra: str, needle: str) -> None:
    path = tmp_path / "bad.toml"
    path.write_text('name = "bad"\nbackend = "highway"\n' + extra)
    for command in (
        ["scenario", "check", str(path)],
        ["train", "--scenario", str(path), "--steps", "10", "--out", str(tmp_path / "run")],
    ):
        result = main_cli(*command)
        assert result.returncode == 2, (command, result.stderr)
        assert "Traceback" not in result.stderr
        lines = result.stderr.strip().splitlines()
        assert len(lines) == 1 and str(path) in lines[0] and needle in lines[0], lines
        assert not (tmp_path / "run").exists()


def test_ray_takes_the_same_optional_address_in_train_sweep_and_benchmark() -> None:
    from drive_rl.cli import build_parser

    parser = build_parser()
    for command in (["train"], ["sweep"], ["benchmark", "quick"]):
        assert parser.parse_args([*command, "--ray"]).ray == "local"  # a private Ray
        assert parser.parse_args([*command, "--ray", "127.0.0.1:6390"]).ray == "127.0.0.1:6390"
        assert parser.parse_args(command).ray is None


def _into_a_closed_pipe(*args: str, cwd: Path) -> subprocess.CompletedProcess[str]:
    """The CLI in a process whose stdout is a pipe nobody reads any more (``| head -3`` once
    head has its lines), unbuffered (``PYTHONUNBUFFERED=1``, as many containers set it), so
    that the first print meets the closed pipe."""
    import os

    read_end, write_end = os.pipe()
    os.close(read_end)
    try:
        return subprocess.run(
            [sys.executable, "-m", "drive_rl", *args],
            stdout=write_end,
            stderr=subprocess.PIPE,
            text=True,
            cwd=cwd,
            env={**os.environ, "PYTHONUNBUFFERED": "1", "HOME": str(cwd)},
            timeout=120,
            check=False,
        )
    finally:
        os.close(write_end)


def test_output_into_a_closed_pipe_stops_without_a_traceback_and_keeps_the_results(
    tmp_path: Path,
) -> None:
    """``drive-rl scenario list | head -3`` printed a BrokenPipeError traceback; ``eval ... |
    head`` also lost its results file, written after the table. Now: the exit code of a process
    SIGPIPE ended (141), nothing on stderr, the results written first."""
    listed = _into_a_closed_pipe("scenario", "list", cwd=tmp_path)
    assert (listed.returncode, listed.stderr) == (141, "")
    results = tmp_path / "idle.json"
    evaluated = _into_a_closed_pipe(
        "eval", "--policy", "idle", "--episodes", "1", "--json", str(results), cwd=tmp_path
    )
    assert (evaluated.returncode, evaluated.stderr.strip()) == (
        141,
        "evaluating idle on highway: 1 episodes ...",
    ), evaluated.stderr
    assert "idle" in results.read_text()
