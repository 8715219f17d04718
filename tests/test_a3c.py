"""A3C: worker processes apply their gradients to shared parameters, and the run resumes.

Real highway-env, two real worker processes (spawned), a tiny network and a short budget. The
results themselves are not compared across runs: A3C is not bit-reproducible (agents/a3c.py).
"""

from __future__ import annotations

import json
from pathlib import Path

import pytest
import torch
from conftest import write_short_scenario

from drive_rl.agents.a3c import A3C, A3CConfig
from drive_rl.env.driving_env import env_spaces
from drive_rl.traffic.scenario import load_scenario
from drive_rl.training.checkpoint import load_checkpoint
from drive_rl.training.train import TrainSettings, train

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
    train(_settings(scenario, 96), SMALL_A3C, run, progress=False)
    return scenario, run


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
    train(_settings(scenario, 160), SMALL_A3C, run, resume=first, progress=False)
    second = load_checkpoint(run / "checkpoints" / "latest.pt")
    assert second["loop"]["generation"] == 1  # the workers' episodes went on with new seeds
    assert second["loop"]["decisions"] >= 160
    assert sum(second["loop"]["worker_updates"]) > updates_before
    after = min(float(s["step"]) for s in second["agent_state"]["optimizer"]["state"].values())
    assert after > before  # Adam's moments were carried over, not restarted
