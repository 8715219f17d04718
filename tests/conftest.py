"""Shared test setup: no display, no rerun analytics prompt, one torch thread; the CLI run
in-process (``cli``) or as a user runs it (``run_cli``, where the process boundary is what a
test checks); one trained run shared by every eval and replay test."""

from __future__ import annotations

import contextlib
import io
import os
import subprocess
import sys
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import pytest

os.environ.setdefault("SDL_VIDEODRIVER", "dummy")
os.environ.setdefault("PYGAME_HIDE_SUPPORT_PROMPT", "1")
os.environ.setdefault("OMP_NUM_THREADS", "1")

REPO = Path(__file__).resolve().parents[1]

SHORT_SCENARIO = """  # highway-fast-v0 with 5-decision episodes, for fast tests
name = "short-highway"
backend = "highway"
description = "5-decision episodes for tests"

[episode]
decision_period_s = 1.0
duration_s = 5.0

[highway]
env_id = "highway-fast-v0"

[highway.config]
lanes_count = 3
vehicles_count = 10
"""


def write_short_scenario(folder: Path) -> Path:
    path = folder / "short.toml"
    path.write_text(SHORT_SCENARIO)
    return path


def run_cli(
    *args: str, cwd: Path | None = None, timeout: float = 300.0, env: dict[str, str] | None = None
) -> subprocess.CompletedProcess[str]:
    """The real CLI as a user runs it, in a subprocess."""
    return subprocess.run(
        [sys.executable, "-m", "drive_rl", *args],
        capture_output=True,
        text=True,
        cwd=cwd or REPO,
        timeout=timeout,
        env={**os.environ, **(env or {})},
    )


@contextlib.contextmanager
def _environment(env: dict[str, str] | None) -> Iterator[None]:
    saved = dict(os.environ)
    os.environ.update(env or {})
    try:
        yield
    finally:
        os.environ.clear()
        os.environ.update(saved)


def main_cli(
    *args: str, cwd: Path | None = None, env: dict[str, str] | None = None
) -> subprocess.CompletedProcess[str]:
    """``drive-rl ARGS`` in this process (``drive_rl.cli.main``), its output captured: what the
    command prints and returns, without a process start and its imports. (Use :func:`run_cli`
    where the process boundary is what a test checks: signals, imports, exit codes of a crash.)"""
    from drive_rl.cli import main

    out, err = io.StringIO(), io.StringIO()
    redirected = contextlib.redirect_stdout(out), contextlib.redirect_stderr(err)
    with contextlib.chdir(cwd or REPO), _environment(env), redirected[0], redirected[1]:
        try:
            code = main(list(args))
        except SystemExit as exit_:  # argparse's --help and --version
            code = exit_.code if isinstance(exit_.code, int) else 0
    return subprocess.CompletedProcess(["drive-rl", *args], code, out.getvalue(), err.getvalue())


# About the seconds each file's tests take (default run, slow run; from the CPU seconds and wall
# times of 2026-12-21's runs), for the order below: only the order matters. Under ``--dist
# loadfile`` (with ``--no-loadscope-reorder``, pyproject.toml) a worker takes the next file in
# the collection's order when it is done with one: the longest files first leave the short ones
# to fill the end, where pytest-xdist's own order (by number of tests) left the longest for last.
# A file not listed runs after these, in its usual order.
FILE_SECONDS = {
    "test_ray.py": (35, 50), "test_training.py": (35, 27), "test_viz_screenshot.py": (29, 0),
    "test_highway_env.py": (29, 33), "test_a3c.py": (29, 0), "test_bad_inputs.py": (20, 0),
    "test_sumo_cli.py": (17, 0), "test_actor_critic.py": (17, 0), "test_faults.py": (16, 15),
    "test_stagger.py": (15, 5), "test_sumo.py": (15, 0), "test_benchmark.py": (13, 0),
    "test_rollouts.py": (13, 5), "test_tools.py": (12, 60), "test_generated.py": (11, 0),
    "test_stop_during_eval.py": (11, 20), "test_safety.py": (10, 0), "test_viz_train.py": (8, 0),
    "test_viz_recording.py": (7, 0), "test_dqn.py": (7, 0), "test_ddpg.py": (6, 6),
    "test_tools_sumo.py": (0, 50), "test_score.py": (0, 69), "test_sweep.py": (1, 36),
}  # fmt: skip


@pytest.hookimpl(trylast=True)  # after ``-m`` has deselected
def pytest_collection_modifyitems(items: list[pytest.Item]) -> None:
    """The selected tests' files, longest first (:data:`FILE_SECONDS`); a file's own order kept."""
    slow: dict[str, set[bool]] = {}
    for item in items:
        slow.setdefault(item.path.name, set()).add(item.get_closest_marker("slow") is not None)

    def seconds(item: pytest.Item) -> float:
        default_s, slow_s = FILE_SECONDS.get(item.path.name, (0, 0))
        kinds = slow[item.path.name]
        return default_s * (False in kinds) + slow_s * (True in kinds)

    items.sort(key=lambda item: -seconds(item))


@pytest.fixture
def cli():
    """The CLI in a subprocess (:func:`run_cli`)."""
    return run_cli


def eval_refused_with_observation(
    trained_run: tuple[Path, Path], tmp_path: Path, setting: str
) -> str:
    """``drive-rl eval`` of :func:`trained_run`'s checkpoint on a copy of its scenario with the
    ``[observation]`` line ``setting`` added: refused (exit 2) in one line; that line."""
    scenario, run_dir = trained_run
    other = tmp_path / "other.toml"
    other.write_text(
        scenario.read_text().replace("[highway]", f"[observation]\n{setting}\n\n[highway]")
    )
    done = main_cli("eval", str(run_dir), "--scenario", str(other), "--episodes", "1")
    assert done.returncode == 2, done.stderr
    assert len(done.stderr.strip().splitlines()) == 1, done.stderr
    return done.stderr


def check_refuses_observation_line(tmp_path: Path, line: str) -> str:
    """``drive-rl scenario check`` of ``highway-teacher`` with the ``[observation]`` line
    ``line`` added: refused (non-zero exit) in one line; that line."""
    from drive_rl.traffic.scenario import load_scenario

    bad = tmp_path / "bad.toml"
    text = load_scenario("highway-teacher").path.read_text()
    bad.write_text(text.replace("range_m = 100.0", f"range_m = 100.0\n{line}"))
    done = main_cli("scenario", "check", str(bad))
    assert done.returncode != 0
    assert len(done.stderr.strip().splitlines()) == 1, done.stderr
    return done.stderr


@pytest.fixture(scope="session")
def trained_run(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path]:
    """One small DQN run on the short scenario, shared by every eval and replay test (they
    only add evaluations to it): checkpoints at 10 and 20 decisions, every 2nd training episode
    recorded, one evaluation at the end (recorded too), ``train.rrd``, the learning curve."""
    root = tmp_path_factory.mktemp("trained")
    scenario = write_short_scenario(root)
    run_dir = root / "run"
    done = main_cli(
        "train", "--scenario", str(scenario), "--agent", "dqn", "--steps", "20", "--seed", "1",
        "--checkpoint-every", "10", "--eval-every", "0", "--eval-episodes", "1",
        "--record-every", "2", "--out", str(run_dir), "--no-progress",
        "--set", "hidden=[16]", "--set", "buffer_size=100", "--set", "batch_size=8",
        "--set", "learning_starts=5",
    )  # fmt: skip
    assert done.returncode == 0, done.stderr
    return scenario, run_dir


@pytest.fixture
def short_scenario(tmp_path: Path) -> Path:
    """A 5-decision highway-env scenario file in the test's folder."""
    return write_short_scenario(tmp_path)


def plain(x):  # type: ignore[no-untyped-def]
    """Checkpoint state as JSON-able lists and dicts, to compare two runs' states exactly."""
    import numpy as np
    import torch

    if isinstance(x, dict):
        return {str(k): plain(v) for k, v in x.items()}
    if isinstance(x, list | tuple):
        return [plain(v) for v in x]
    if isinstance(x, torch.Tensor | np.ndarray):
        return x.tolist()
    return x


def assert_same_run(straight: Path, split: Path) -> None:
    """Two run directories hold the same final agent, loop state and episode lines."""
    import json

    from drive_rl.training.checkpoint import load_checkpoint

    a = load_checkpoint(straight / "checkpoints" / "latest.pt")
    b = load_checkpoint(split / "checkpoints" / "latest.pt")
    for key in ("agent_state", "loop"):
        assert json.dumps(plain(a[key])) == json.dumps(plain(b[key])), key
    lines = [(straight / "metrics.jsonl").read_text(), (split / "metrics.jsonl").read_text()]
    episodes = [[x for x in t.splitlines() if '"episode"' in x] for t in lines]
    assert episodes[0] == episodes[1]


def place_in_the_trap(backend: Any, others: Callable[[Callable[..., Any]], list[Any]]) -> None:
    """On a reset real highway-env backend (highway-teacher's road): the ego at its lowest
    target speed (20 m/s) in the right lane at 100 m, and the vehicles ``others(car)`` builds
    with ``car(lane, s_m, speed)`` (IDM, keeping their lane), then highway-env's own speed-ups.
    The scene of the slow-leader trap tests (test_safety, test_trap_inputs)."""
    from highway_env.vehicle.behavior import IDMVehicle

    from drive_rl.traffic.highway_speedups import speed_up

    road, ego = backend._core.road, backend._core.vehicle

    def lane(i: int) -> Any:  # highway-env's lane
        return road.network.get_lane(("0", "1", i))

    def car(i: int, s_m: float, speed: float) -> Any:
        return IDMVehicle(
            road, lane(i).position(s_m, 0.0), lane(i).heading_at(s_m), speed,
            target_lane_index=("0", "1", i), target_speed=speed, enable_lane_change=False,
        )  # fmt: skip

    ego.lane_index = ego.target_lane_index = ("0", "1", 2)
    ego.lane, ego.position, ego.heading = lane(2), lane(2).position(100.0, 0.0), 0.0
    ego.speed, ego.speed_index, ego.target_speed = 20.0, 0, float(ego.target_speeds[0])
    road.vehicles[:] = [ego, *others(car)]
    speed_up(road)
