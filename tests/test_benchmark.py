"""``drive-rl benchmark``: a tiny suite trained, evaluated, tabulated, drawn, and resumed; and
``drive-rl eval`` of several seeds' runs: means over seeds with intervals."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from conftest import main_cli, write_short_scenario

from drive_rl.commands import benchmark
from drive_rl.errors import UserError

SUITE = """
[tiny]
description = "two DQN seeds and SB3's DQN on 5-decision episodes"
scenario = "{scenario}"
seeds = [0, 1]
eval_episodes = 2
eval_seed = 20000
baselines = ["slower"]

[[tiny.agents]]
agent = "dqn"
steps = {steps}
set = ["hidden=[16]", "buffer_size=100", "batch_size=8", "learning_starts=5"]

[[tiny.agents]]
agent = "sb3-dqn"
steps = 10
"""


def _suite(tmp_path: Path, monkeypatch: pytest.MonkeyPatch, steps: int) -> None:
    scenario = write_short_scenario(tmp_path)
    path = tmp_path / "benchmarks.toml"
    path.write_text(SUITE.format(scenario=scenario, steps=steps))
    monkeypatch.setattr(benchmark, "BENCHMARKS", path)


def test_benchmark_trains_evaluates_and_resumes(tmp_path: Path, monkeypatch) -> None:
    out = tmp_path / "bench"
    _suite(tmp_path, monkeypatch, steps=10)
    first = main_cli("benchmark", "tiny", "--out", str(out), "--envs", "1")
    assert first.returncode == 0, first.stderr
    # the suite grows its budget: the same runs continue from their checkpoints
    _suite(tmp_path, monkeypatch, steps=20)
    done = main_cli("benchmark", "tiny", "--out", str(out), "--envs", "1")
    assert done.returncode == 0, done.stderr
    runs = out / "runs"
    assert sorted(p.name for p in runs.iterdir()) == [
        "dqn-s0",
        "dqn-s1",
        "sb3-dqn-s0",
        "sb3-dqn-s1",
    ]
    assert (runs / "dqn-s0" / "checkpoints" / "step-10.pt").is_file()  # from the first call
    assert (runs / "dqn-s0" / "checkpoints" / "step-20.pt").is_file()  # resumed to 20
    assert (runs / "sb3-dqn-s1" / "model.zip").is_file()
    results = json.loads((out / "results.json").read_text())
    assert list(results["settings"]) == ["dqn", "sb3-dqn", "slower"]
    score = results["settings"]["dqn"]["metrics"]["score"]
    assert len(score["per_seed"]) == 2
    assert score["low"] <= score["mean"] <= score["high"]
    table = (out / "results.md").read_text()
    for name in ("| dqn |", "| sb3-dqn |", "| slower |", "driving score", "collision rate"):
        assert name in table
    assert "| dqn | 20 | 2 x 2 |" in table
    for picture in ("learning_curves.png", "scores.png"):
        assert (out / picture).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    # nothing new: a rerun trains and evaluates nothing and prints the same table
    again = main_cli("benchmark", "tiny", "--out", str(out), "--envs", "1")
    assert again.returncode == 0, again.stderr
    assert again.stdout.split("\n\nresults:")[0] == done.stdout.split("\n\nresults:")[0]

    # drive-rl eval of the two seeds' runs: one setting, its mean over seeds with an interval
    report = tmp_path / "eval.json"
    evaluated = main_cli(
        "eval", str(runs / "dqn-s0"), str(runs / "dqn-s1"), "--episodes", "2", "--json", str(report)
    )
    assert evaluated.returncode == 0, evaluated.stderr
    settings = json.loads(report.read_text())["settings"]
    assert list(settings) == ["dqn (2 seeds)"]
    assert settings["dqn (2 seeds)"]["seeds"] == [0, 1]
    assert len(settings["dqn (2 seeds)"]["metrics"]["return"]["per_seed"]) == 2
    assert "95 % bootstrap interval" in evaluated.stdout


ONE_RUN = """
[one]
description = "one DQN seed on 5-decision episodes"
scenario = "{scenario}"
seeds = [0]
eval_episodes = 1
eval_seed = 20000

[[one.agents]]
agent = "dqn"
steps = {steps}
set = ["hidden={hidden}", "buffer_size=100", "batch_size=8", "learning_starts=5"]
"""


def test_a_run_of_other_settings_in_the_suites_folder_is_refused(
    tmp_path: Path, monkeypatch
) -> None:
    """A suite whose file changed a hyperparameter, or lowered a budget, since its runs were
    trained into the same --out: before, the runs were kept (or resumed) as they were and
    reported under the suite's new settings."""
    scenario = write_short_scenario(tmp_path)
    path = tmp_path / "benchmarks.toml"
    monkeypatch.setattr(benchmark, "BENCHMARKS", path)
    out = tmp_path / "bench"
    run = out / "runs" / "dqn-s0"
    for steps, hidden, named in [
        (10, "[16]", None),
        (10, "[32]", "trained with hidden = (16,), the suite's run has hidden = (32,)"),
        (5, "[16]", "trained 10 decisions, beyond the suite's 5"),
    ]:
        path.write_text(ONE_RUN.format(scenario=scenario, steps=steps, hidden=hidden))
        done = main_cli("benchmark", "one", "--out", str(out), "--envs", "1")
        if named is None:
            assert done.returncode == 0, done.stderr
            continue
        lines = [line for line in done.stderr.splitlines() if line.startswith("drive-rl:")]
        assert done.returncode == 2 and lines == [
            f"drive-rl: error: {run}: {named}; give the benchmark another --out"
        ], done.stderr


def test_shipped_suites_load_and_bad_keys_name_the_file(tmp_path: Path) -> None:
    suites = benchmark.load_suites()
    assert {"quick", "highway"} <= set(suites)
    assert {e.agent for e in suites["quick"].agents} >= {"dqn", "sb3-dqn"}
    bad = tmp_path / "bad.toml"
    bad.write_text('[x]\nscenario = "highway"\nseeds = [0]\neval_episodes = 1\neval_seed = 0\n'
                   '[[x.agents]]\nagent = "dqn"\nsteps = 10\nstep = 3\n')  # fmt: skip
    with pytest.raises(UserError, match=r"bad.toml: \[\[x.agents\]\] #1: unknown key 'step'"):
        benchmark.load_suites(bad)


def test_a_suite_judges_on_other_scenarios_with_the_shield_off(tmp_path: Path, monkeypatch) -> None:
    """``eval_scenarios`` and ``eval_shield`` (the urban suite's keys): the trained policy is
    judged on every scenario listed without the shield, the baselines as the scenario says."""
    scenario = write_short_scenario(tmp_path)
    shielded = tmp_path / "shielded.toml"
    shielded.write_text(
        scenario.read_text().replace("[highway]", "[safety]\nshield = true\n\n[highway]")
    )
    suite = f"""
[judged]
description = "trained on one, judged on two"
scenario = "{scenario}"
eval_scenarios = ["{scenario}", "{shielded}"]
eval_shield = "off"
seeds = [0]
eval_episodes = 2
eval_seed = 20000
baselines = ["random"]

[[judged.agents]]
agent = "dqn"
steps = 10
set = ["hidden=[16]", "buffer_size=100", "batch_size=8", "learning_starts=5"]
"""
    path = tmp_path / "benchmarks.toml"
    path.write_text(suite)
    monkeypatch.setattr(benchmark, "BENCHMARKS", path)
    out = tmp_path / "bench"
    done = main_cli("benchmark", "judged", "--out", str(out), "--envs", "1")
    assert done.returncode == 0, done.stderr
    results = json.loads((out / "results.json").read_text())
    assert list(results["targets"]) == [str(scenario), str(shielded)]
    assert results["eval_shield"] == "off"
    for settings in results["targets"].values():
        assert list(settings) == ["dqn", "random"]
    evaluations = sorted(p.name for p in (out / "runs" / "dqn-s0" / "eval").iterdir())
    assert len(evaluations) == 2 and all("shield-off" in name for name in evaluations)
    table = (out / "results.md").read_text()
    assert f"## On `{shielded}`" in table and "the shield off" in table
    assert (out / "scores-2.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
