"""``drive-rl eval``: metrics of checkpoints and baselines side by side; refusals are one line."""

from __future__ import annotations

import json
import os
import runpy
from pathlib import Path

import pytest
import torch
from conftest import main_cli

from drive_rl.env.metrics import METRIC_KEYS

TOOLS = Path(__file__).resolve().parents[1] / "tools"
_cli = main_cli  # in-process: what is tested is what the command prints, writes and returns


def test_eval_of_a_run_and_baselines_writes_every_metric(trained_run, tmp_path: Path) -> None:
    scenario, run_dir = trained_run
    out = tmp_path / "eval.json"
    result = _cli(
        "eval",
        str(run_dir),
        str(run_dir / "checkpoints" / "step-10.pt"),
        "--policy",
        "slower",
        "--policy",
        "rule",
        "--scenario",
        str(scenario),
        "--episodes",
        "2",
        "--json",
        str(out),
    )
    assert result.returncode == 0, result.stderr
    report = json.loads(out.read_text())
    assert set(report["policies"]) == {"dqn:run", "dqn:run/step-10", "slower", "rule"}
    for name, policy in report["policies"].items():
        assert set(METRIC_KEYS) <= set(policy["metrics"]), name
        for key in METRIC_KEYS:
            assert set(policy["metrics"][key]) == {"mean", "std"}
        assert [e["seed"] for e in policy["episodes"]] == [10_000, 10_001]
    header = result.stdout.splitlines()[0]
    assert all(name in header for name in report["policies"])  # side by side, one table
    assert "trained on" not in result.stderr  # evaluated where it was trained
    # the rule baseline is the simulator's driver: it never picks a maneuver of its own
    assert report["policies"]["rule"]["metrics"]["lane_changes_per_km"]["mean"] >= 0.0
    # results are never overwritten
    again = _cli(
        "eval",
        "--policy",
        "idle",
        "--episodes",
        "1",
        "--json",
        str(out),
        "--scenario",
        str(scenario),
    )
    assert again.returncode == 2 and len(again.stderr.strip().splitlines()) == 1


def test_eval_elsewhere_says_where_the_policy_was_trained(trained_run) -> None:
    scenario, run_dir = trained_run
    result = _cli("eval", str(run_dir), "--scenario", "highway", "--episodes", "1")
    assert result.returncode == 0, result.stderr
    assert f"dqn:run (trained on {scenario}) on highway" in result.stderr
    respelled = scenario.parent / ".." / scenario.parent.name / scenario.name  # the same file
    same = _cli("eval", str(run_dir), "--scenario", str(respelled), "--episodes", "1")
    assert same.returncode == 0 and "trained on" not in same.stderr, same.stderr


class _Evil:
    def __reduce__(self):  # type: ignore[no-untyped-def]
        return (os.system, (f"touch {self.marker}",))

    marker = ""


def test_a_checkpoint_holding_pickled_code_is_refused_with_one_line(tmp_path: Path) -> None:
    marker = tmp_path / "pwned"
    evil = _Evil()
    _Evil.marker = str(marker)
    path = tmp_path / "evil.pt"
    torch.save({"format": "drive-rl-checkpoint", "payload": evil}, path)
    result = _cli("eval", str(path), "--episodes", "1")
    assert result.returncode == 2
    assert len(result.stderr.strip().splitlines()) == 1, result.stderr
    assert "not a drive-rl checkpoint" in result.stderr
    assert not marker.exists()
    other = tmp_path / "other.pt"
    torch.save({"weights": torch.zeros(2)}, other)
    result = _cli("train", "--resume", str(other))
    assert result.returncode == 2 and "not a drive-rl checkpoint" in result.stderr


@pytest.mark.parametrize(
    "args, words",
    [
        (["train", "--steps", "-5"], "--steps"),
        (["train", "--agent", "no-such-agent"], "no-such-agent"),
        (["train", "--steps", "ten"], "--steps"),
        (["train", "--set", "learning_rate=0.1", "--steps", "5"], "learning_rate"),
        (["train", "--set", "gamma=2.0", "--steps", "5"], "gamma"),
        (["train", "--set", "hidden=big", "--steps", "5"], "hidden"),
        (["train", "--scenario", "no-such-scenario"], "no-such-scenario"),
        (["train", "--resume", "/nonexistent/run"], "/nonexistent/run"),
        (["train", "--preset", "/nonexistent/p.toml", "--steps", "5"], "p.toml"),
        (["eval"], "nothing to evaluate"),
        (["eval", "--policy", "fastest"], "fastest"),
        (["eval", "--policy", "idle", "--episodes", "0"], "--episodes"),
        (["eval", "--policy", "idle", "--seed", "-1"], "--seed"),
        (["train", "--bogus"], "unrecognized arguments: --bogus"),
    ],
)
def test_bad_arguments_are_one_line_and_exit_2(args: list[str], words: str, tmp_path: Path) -> None:
    result = main_cli(*args, cwd=tmp_path)
    assert result.returncode == 2, result.stderr
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1 and words in lines[0], result.stderr
    assert lines[0].startswith("drive-rl: error: ") and lines[0].count("drive-rl") == 1
    assert not (tmp_path / "runs").exists()  # nothing half-made left behind


def test_a_preset_with_an_unknown_key_names_the_file_and_the_key(tmp_path: Path) -> None:
    preset = tmp_path / "mine.toml"
    preset.write_text("gamma = 0.9\ngama = 0.95\n")
    result = main_cli("train", "--preset", str(preset), "--steps", "5", cwd=tmp_path)
    assert result.returncode == 2
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1 and str(preset) in lines[0] and "'gama'" in lines[0], result.stderr


def _target_net_policy(*args: str) -> int:
    """``python tools/target_net_policy.py ARGS`` in this process: its exit status."""
    tool = runpy.run_path(str(TOOLS / "target_net_policy.py"))
    return int(tool["main"](list(args)))


def test_a_checkpoint_acting_with_its_target_network_evaluates(
    trained_run, tmp_path: Path, capsys
) -> None:
    scenario, run_dir = trained_run
    source = run_dir / "checkpoints" / "step-20.pt"
    out = tmp_path / "target.pt"
    assert _target_net_policy(str(source), str(out)) == 0
    before = torch.load(source, weights_only=True)["agent_state"]
    after = torch.load(out, weights_only=True)["agent_state"]
    # 20 decisions, learning from the 5th, target copied every 50: the two networks differ
    assert any(not torch.equal(before["q"][k], before["q_target"][k]) for k in before["q"])
    assert all(torch.equal(after["q"][k], before["q_target"][k]) for k in before["q"])
    assert all(torch.equal(after["q_target"][k], before["q_target"][k]) for k in before["q"])
    done = _cli("eval", str(out), "--scenario", str(scenario), "--episodes", "1")
    assert done.returncode == 0, done.stderr
    not_dqn = tmp_path / "not-a-checkpoint.pt"
    not_dqn.write_text("x")
    capsys.readouterr()
    assert _target_net_policy(str(not_dqn), str(out)) == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and str(not_dqn) in err[0], err


def test_why_highway_crashes_counts_the_collisions_eval_counts(
    trained_run, tmp_path: Path, capsys
) -> None:
    scenario, run_dir = trained_run
    checkpoint = str(run_dir / "checkpoints" / "step-10.pt")
    out = tmp_path / "eval.json"
    episodes = ("--episodes", "6", "--seed", "10000")
    done = _cli("eval", checkpoint, "--scenario", str(scenario), *episodes, "--json", str(out))
    assert done.returncode == 0, done.stderr
    (result,) = json.loads(out.read_text())["policies"].values()
    collisions = round(result["metrics"]["collision"]["mean"] * 6)
    tool = runpy.run_path(str(TOOLS / "why_highway_crashes.py"))
    capsys.readouterr()
    assert tool["main"]([checkpoint, "--scenario", str(scenario), *episodes]) == 0
    lines = capsys.readouterr().out.strip().splitlines()
    (total,) = [line for line in lines if line.startswith("all ")]
    counted, kinds = total.removeprefix("all ").split(" collisions: ")
    # the approach rows count some of the same collisions again (those the judge failed earlier)
    kinds_of_each = {k: n for k, n in json.loads(kinds).items() if "one of the last" not in k}
    assert int(counted) == collisions == sum(kinds_of_each.values())
    assert len([line for line in lines if " seed " in line]) == collisions
    marked = json.loads(lines[-2].split(" picks: ")[1])  # the approach (--approach 10)
    assert sum(marked.values()) <= collisions and lines[-3].endswith(" decisions")


def test_why_highway_crashes_tells_a_car_from_the_lane_beyond() -> None:
    """The car the ego hit was two lanes over, on the far side of its lane change, at the
    pick: it changed into the same lane (the judge's ``watch_lane_beyond``); one lane over, or
    on the other side, is another lane change."""
    from drive_rl.types import Maneuver, TrafficSnapshot, VehicleState

    beyond = runpy.run_path(str(TOOLS / "why_highway_crashes.py"))["_from_the_lane_beyond"]
    ego = VehicleState("ego", 0.0, 0.0, 0.0, 25.0, lane_index=1)
    hit = VehicleState("v3", 2.0, -1.0, 0.0, 17.0, lane_index=1)
    far = VehicleState("v4", 60.0, 0.0, 0.0, 25.0, lane_index=1)
    crash = TrafficSnapshot(10.0, ego, (far, hit), tuple(Maneuver), lane_count=3)
    right = [(int(Maneuver.IDLE), False, 25.0), (int(Maneuver.LANE_RIGHT), False, 25.0)]
    assert beyond(crash, right, [{"v3": 1, "v4": 0}, {"v3": 2, "v4": 0}])
    assert not beyond(crash, right, [{"v3": 2, "v4": 0}, {"v3": 1, "v4": 0}])  # at the IDLE
    assert not beyond(crash, right, [{"v3": 1}, {"v3": -2}])  # the wrong side
    left = [(int(Maneuver.LANE_LEFT), False, 25.0)]
    assert beyond(crash, left, [{"v3": -2}])
