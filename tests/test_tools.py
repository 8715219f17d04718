"""The benchmarks in tools/ still run (not their timings: those belong in closing notes).

Each runs as its ``__main__`` with the command line a user gives it and the smallest budget it
accepts, in this process (``runpy``: no process start and imports per tool); the SUMO ones,
which compare processes, as subprocesses (tests/test_tools_sumo.py)."""

from __future__ import annotations

import contextlib
import io
import runpy
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

TOOLS = Path(__file__).resolve().parents[1] / "tools"


def _run(script: str, *args: str, timeout: float = 240.0) -> str:
    """``python tools/X.py ARGS``: its standard output; a failure shows its standard error."""
    # these compare fresh processes
    if Path(script).name in ("bench_sumo.py", "bench_sumo_resets.py", "bench_sumo_train.py"):
        done = subprocess.run(
            [sys.executable, script, *args],
            capture_output=True,
            text=True,
            timeout=timeout,
            check=False,
        )
        assert done.returncode == 0, done.stderr[-2000:]
        return done.stdout
    out, err = io.StringIO(), io.StringIO()
    argv = sys.argv
    sys.argv = [script, *args]
    try:
        with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
            runpy.run_path(script, run_name="__main__")
    except SystemExit as exit_:
        assert exit_.code in (0, None), err.getvalue()[-2000:]
    finally:
        sys.argv = argv
    return out.getvalue()


def test_bench_env_runs() -> None:
    out = _run(str(TOOLS / "bench_env.py"), "--decisions", "5", "--runs", "1")
    assert "ratio DrivingEnv / raw" in out


def test_bench_recording_runs() -> None:
    out = _run(str(TOOLS / "bench_recording.py"), "--episodes", "1", "--rounds", "1")
    assert "every=1" in out and "sumo-highway" in out


def test_profile_sumo_names_where_a_decision_goes() -> None:
    out = _run(str(TOOLS / "profile_sumo.py"), "--decisions", "5", "--top", "5")
    assert "ms per decision" in out and "simulation_step" in out and "by cumulative" in out
    parts = _run(str(TOOLS / "profile_sumo.py"), "--parts", "--decisions", "5")
    assert "CPU us a call" in parts and "safe_mask" in parts and "time_to_collision_s" in parts
    cold = _run(
        str(TOOLS / "profile_sumo.py"), "--cold", "--scenario", "sumo-arterial", "--decisions", "5"
    )
    assert "in env.step (cold)" in cold and "safe_maneuvers   cold" in cold and "warm" in cold


def test_profile_highway_names_where_a_decision_goes() -> None:
    out = _run(
        str(TOOLS / "profile_highway.py"), "--decisions", "5", "--repeats", "1", "--top", "5"
    )
    assert "ms CPU a decision" in out and "_simulate" in out and "cumulative" in out


def test_bench_train_counts_the_cpu_of_processes_that_outlive_the_command() -> None:
    """A worker left behind by the timed command (as a forkserver's are) is waited for and its
    CPU seconds counted: the command exits at once, its orphan spins for 0.5 CPU seconds."""
    orphan = "import time\nt = time.process_time()\nwhile time.process_time() - t < 0.5: pass"
    command = [
        sys.executable,
        "-c",
        f"import subprocess, sys; subprocess.Popen([sys.executable, '-c', {orphan!r}])",
    ]
    probe = (  # in a process of its own: a sub-reaper pytest would collect other tests' orphans
        "import runpy, sys; tool = runpy.run_path(sys.argv[1]); "
        f"wall, cpu = tool['timed']({command!r}); print(wall, cpu)"
    )
    done = subprocess.run(
        [sys.executable, "-c", probe, str(TOOLS / "bench_train.py")],
        capture_output=True, text=True, timeout=60, check=True,
    )  # fmt: skip
    wall, cpu = map(float, done.stdout.split())
    # (no bound on the wall time beyond the run's timeout: under load the orphan's 0.5 CPU
    # seconds took 7 s; it cannot take less wall time than CPU on its one thread)
    assert cpu >= 0.5 and wall >= 0.5


@pytest.mark.slow  # two whole training commands, each its own process (about 15 s)
def test_bench_train_times_whole_commands(tmp_path: Path) -> None:
    import json

    figures = tmp_path / "train.json"
    out = _run(
        str(TOOLS / "bench_train.py"),
        "--agents", "dqn", "--peers", "raw", "--repeats", "1", "--steps-dqn", "30",
        "--json", str(figures),
    )  # fmt: skip
    assert "sb3 dqn raw" in out and "per CPU second" in out and "load" in out
    runs = json.loads(figures.read_text())["runs"]
    assert {"drive-rl dqn ours", "sb3 dqn raw"} == set(runs)


def test_bench_dqn_runs_on_the_shielded_scenario_with_both_baseline_sets(tmp_path: Path) -> None:
    import json

    report_path = tmp_path / "report.json"
    _run(
        str(TOOLS / "bench_dqn.py"),
        "--steps", "30",
        "--seeds", "0",
        "--eval-episodes", "1",
        "--envs", "1",
        "--scenario", "highway-shielded",
        "--set", "learning_starts=5",
        "--json", str(report_path),
    )  # fmt: skip
    report = json.loads(report_path.read_text())
    assert report["scenario"] == "highway-shielded"
    assert {"idle", "slower", "idle@highway-shielded", "rule@highway-shielded"} <= set(
        report["baselines"]
    )
    assert "shield_interventions" in report["ours"][0]["metrics"]
    assert "shield_interventions" in report["sb3"][0]["metrics"]


@pytest.mark.slow
def test_bench_ppo_runs_both_sides(tmp_path: Path) -> None:
    out = _run(
        str(TOOLS / "bench_ppo.py"),
        "--steps", "64",
        "--seeds", "0",
        "--eval-episodes", "1",
        "--algorithms", "ppo", "sb3-ppo",
        "--set", "n_steps=32",
        "--out", str(tmp_path / "out"),
    )  # fmt: skip
    assert "| ppo |" in out and "| sb3-ppo |" in out


@pytest.mark.slow
def test_bench_classic_trains_our_agents_on_the_classic_tasks_tiny(tmp_path: Path) -> None:
    out = tmp_path / "classic.jsonl"
    printed = _run(
        str(TOOLS / "bench_classic.py"),
        "--only", "cartpole-dqn", "cartpole-ppo", "pendulum-td3",
        "--steps", "400", "--out", str(out),
    )  # fmt: skip
    import json

    rows = [json.loads(line) for line in out.read_text().splitlines()]
    assert [r["agent"] for r in rows] == ["dqn", "ppo", "td3"]
    assert all(np.isfinite(r["ours"]) and np.isfinite(r["sb3"]) for r in rows)
    assert rows[0]["ours"] >= 9 and rows[2]["ours"] < 0  # CartPole's floor, Pendulum's sign
    assert "| CartPole-v1 | dqn | 400 |" in printed


def test_why_episodes_fail_counts_oncoming_cars_at_greens_that_give_way() -> None:
    """``--yield-greens``: a decision within M metres of a ``g`` counts; a car ahead heading the
    other way is oncoming (one behind, or going the ego's way, is not); a junction foe the ego
    must give way to is what the judge would act on (docs/generalisation-log.md)."""
    from collections import Counter

    from drive_rl.types import JunctionFoe, Maneuver, SignalAhead, TrafficSnapshot, VehicleState

    tool = runpy.run_path(str(TOOLS / "why_episodes_fail.py"))  # its functions, main not run
    ego = VehicleState("ego", 0.0, 0.0, 0.0, 10.0, lane_index=1)
    others = (
        VehicleState("oncoming", 50.0, 3.5, np.pi - 0.1, 12.0, lane_index=0),
        VehicleState("ahead", 30.0, 0.0, 0.0, 10.0, lane_index=1),
        VehicleState("passed", -20.0, 3.5, np.pi, 12.0, lane_index=0),
    )
    foe = JunctionFoe("oncoming", 40.0, 48.0, 30.0, 38.0, 12.0, ego_yields=True, foe_yields=False)

    def counted(
        state: str, distance_m: float, *foes: JunctionFoe, cars: tuple = others
    ) -> Counter[str]:
        signal = SignalAhead(distance_m, state)
        s = TrafficSnapshot(0.0, ego, cars, tuple(Maneuver), signal=signal, junction_foes=foes)
        counts: Counter[str] = Counter()
        tool["_count_yield_green"](s, 60.0, counts)
        return counts

    assert counted("yield", 40.0) == Counter(
        decisions=1, with_oncoming=1, oncoming_but_no_foe_to_yield_to=1
    )
    assert counted("yield", 40.0, foe) == Counter(
        decisions=1, with_oncoming=1, foes_listed=1, foes_to_yield_to=1
    )
    assert counted("yield", 40.0, cars=others[1:]) == Counter(decisions=1)
    assert counted("green", 40.0) == Counter() and counted("yield", 80.0) == Counter()


def test_why_episodes_fail_prints_a_decision_on_a_road_without_junctions() -> None:
    """highway-env has no junctions (``junction_distance_m`` inf): the decision line rounded
    it and raised OverflowError, so the tool could not run on ``highway``."""
    from drive_rl.config import ObservationConfig
    from drive_rl.types import Maneuver, TrafficSnapshot, VehicleState

    tool = runpy.run_path(str(TOOLS / "why_episodes_fail.py"))
    ego = VehicleState("ego", 0.0, 0.0, 0.0, 25.0, lane_index=1)
    snapshot = TrafficSnapshot(0.0, ego, (), tuple(Maneuver))
    info = {"unsafe_mask": np.zeros(len(Maneuver), dtype=bool)}
    line = tool["_decision"](snapshot, info, int(Maneuver.IDLE), ObservationConfig())
    assert line[1] == "ID" and line[9] == 9999
