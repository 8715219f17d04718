"""A3C: worker processes apply their gradients to shared parameters, and the run resumes; the
run around it is every agent's (``training/run.py``): checkpoints by wall time, a signal stops
it with a checkpoint, the curves survive a resume.

Real highway-env, two real worker processes (forkserver), a tiny network and a short budget. The
results themselves are not compared across runs: A3C is not bit-reproducible (agents/a3c.py).
"""

from __future__ import annotations

import json
import os
import signal
import threading
from pathlib import Path

import pytest
import torch
from conftest import write_short_scenario
from test_viz_recording import read_entities

import drive_rl.training.checkpoint as checkpoint_module
from drive_rl.agents.a3c import A3C, A3CConfig
from drive_rl.commands.recording import recording_outputs
from drive_rl.env.driving_env import env_spaces
from drive_rl.traffic.scenario import load_scenario
from drive_rl.training.checkpoint import load_checkpoint
from drive_rl.training.train import Interrupted, TrainSettings, train

SMALL_A3C = A3CConfig(hidden=(16,), n_steps=8, workers=2)


def _settings(scenario: Path, steps: int) -> TrainSettings:
    return TrainSettings(
        scenario=str(scenario),
        agent="a3c",
        steps=steps,
        seed=3,
        checkpoint_every=10**6,
        eval_every=0,
        eval_episodes=1,
        record_every=0,
        log_every=16,
    )


@pytest.fixture(scope="module")
def two_worker_run(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path]:
    folder = tmp_path_factory.mktemp("a3c")
    scenario = write_short_scenario(folder)
    run = folder / "run"
    run.mkdir()
    train(_settings(scenario, 96), SMALL_A3C, run, progress=False, outputs=recording_outputs())
    return scenario, run


def _curve_steps(run: Path) -> list[int]:
    return read_entities(run / "train.rrd")["/train/return"]["step"]


def test_two_workers_update_the_shared_parameters(two_worker_run: tuple[Path, Path]) -> None:
    scenario, run = two_worker_run
    state = load_checkpoint(run / "checkpoints" / "latest.pt")
    per_worker = state["loop"]["worker_updates"]
    assert len(per_worker) == 2 and min(per_worker) >= 1  # both workers applied gradients
    assert state["loop"]["decisions"] >= 96
    # the shared Adam moved once per applied rollout (Hogwild: a racing increment may be lost)
    steps = {float(s["step"]) for s in state["agent_state"]["optimizer"]["state"].values()}
    assert all(0 < s <= sum(per_worker) for s in steps)
    untrained = A3C(*env_spaces(load_scenario(str(scenario))), SMALL_A3C, seed=3)
    trained = state["agent_state"]["net"]
    assert any(not torch.equal(trained[k], v) for k, v in untrained.net.state_dict().items())
    records = [json.loads(line) for line in (run / "metrics.jsonl").open()]
    assert {r["worker"] for r in records if r["kind"] == "episode"} == {0, 1}
    assert any(r["kind"] == "update" for r in records)
    assert any(r["kind"] == "eval" for r in records)


def test_a3c_resumes_from_its_shared_parameters_and_moments(
    two_worker_run: tuple[Path, Path],
) -> None:
    scenario, run = two_worker_run
    first = load_checkpoint(run / "checkpoints" / "latest.pt")
    # (read now: a resume moves Adam's step counters of the state it is given, in place)
    before = max(float(s["step"]) for s in first["agent_state"]["optimizer"]["state"].values())
    updates_before = sum(first["loop"]["worker_updates"])
    curves_before = _curve_steps(run)
    train(
        _settings(scenario, 160), SMALL_A3C, run, resume=first, progress=False,
        outputs=recording_outputs(),
    )  # fmt: skip
    second = load_checkpoint(run / "checkpoints" / "latest.pt")
    curves_after = _curve_steps(run)  # train.rrd rewritten with the curves from before it too
    assert curves_after[: len(curves_before)] == curves_before
    assert max(curves_after) > max(curves_before)
    assert second["loop"]["generation"] == 1  # the workers' episodes went on with new seeds
    assert second["loop"]["decisions"] >= 160
    assert sum(second["loop"]["worker_updates"]) > updates_before
    after = min(float(s["step"]) for s in second["agent_state"]["optimizer"]["state"].values())
    assert after > before  # Adam's moments were carried over, not restarted


def test_a3c_checkpoints_by_wall_time_and_stops_on_a_signal_with_a_checkpoint(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    scenario = write_short_scenario(tmp_path)
    run = tmp_path / "run"
    run.mkdir()
    monkeypatch.setattr(checkpoint_module, "CHECKPOINT_WALL_S", 0.0)  # always "minutes later"
    steps = 10**6  # checkpoint_every too: a step file is a wall-clock checkpoint

    def stop_after_a_wall_clock_checkpoint() -> None:
        for _ in range(6000):
            if any((run / "checkpoints").glob("step-*.pt")):
                break
            threading.Event().wait(0.05)
        os.kill(os.getpid(), signal.SIGTERM)

    stopper = threading.Thread(target=stop_after_a_wall_clock_checkpoint, daemon=True)
    stopper.start()
    with pytest.raises(Interrupted) as stopped:
        train(_settings(scenario, steps), SMALL_A3C, run, progress=False)
    stopper.join()
    assert stopped.value.signal_name == "SIGTERM"
    assert stopped.value.checkpoint == run / "checkpoints" / "latest.pt"
    state = load_checkpoint(stopped.value.checkpoint)
    assert state["agent"] == "a3c" and 0 < state["loop"]["decisions"] < steps
    assert any((run / "checkpoints").glob("step-*.pt"))
