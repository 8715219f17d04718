"""The staggered schedule: two groups of worker envs, one served while the other simulates.

Real highway-env in worker processes, the real DQN; what must hold is that staggering changes
nothing a learner could tell apart from lockstep except the order of its own acting: the
simulators give the same results, and a run stopped anywhere (a group in flight or both)
resumes exactly. (Rollout agents play their rollouts in the workers: tests/test_rollouts.py.)
"""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from conftest import assert_same_run

from drive_rl.agents.dqn import DQNConfig
from drive_rl.traffic.scenario import load_scenario
from drive_rl.training.checkpoint import load_checkpoint
from drive_rl.training.local_pool import LocalPool
from drive_rl.training.train import TrainSettings, train

SMALL = {
    "dqn": DQNConfig(
        hidden=(16,), buffer_size=200, batch_size=8, learning_starts=10, epsilon_decay_steps=40
    ),
}


def _settings(scenario: Path, agent: str, steps: int) -> TrainSettings:
    return TrainSettings(
        scenario=str(scenario),
        agent=agent,
        steps=steps,
        seed=5,
        envs=2,
        checkpoint_every=10**6,
        eval_every=0,
        eval_episodes=0,
        record_every=0,
        log_every=10,
    )


def test_two_groups_step_like_one_vector(short_scenario: Path) -> None:
    scenario = load_scenario(short_scenario)
    actions = np.random.default_rng(0).integers(0, 5, (12, 2))
    results = []
    for groups in (1, 2):
        pool = LocalPool(scenario, 2, groups=groups)
        try:
            obs, _ = pool.reset({0: 11, 1: 12})
            rows = [obs]
            for a in actions:
                if groups == 1:
                    step = pool.step(a)
                else:  # group 1 starts first and is collected last: they are independent
                    pool.step_async(a[1:], 1)
                    pool.step_async(a[:1], 0)
                    first, second = pool.step_wait(0), pool.step_wait(1)
                    step = tuple(
                        np.concatenate([x, y]) for x, y in zip(first[:4], second[:4], strict=True)
                    )
                rows += [step[0], step[1][:, None]]
            results.append(np.concatenate([r.reshape(2, -1) for r in rows], axis=1))
        finally:
            pool.close()
    np.testing.assert_array_equal(results[0], results[1])


def test_staggered_resume_equals_an_unbroken_run(short_scenario: Path, tmp_path: Path) -> None:
    """One split run stopped at 23 (group 0 collected, group 1 in flight), resumed and stopped
    at 24 (both in flight), resumed to the end: the unbroken run (each stop a run of its own
    before: the same checkpoints, twice the trainings)."""
    agent, total = "dqn", 40
    straight, split = tmp_path / "straight", tmp_path / "split"
    straight.mkdir()
    split.mkdir()
    config = SMALL[agent]
    train(_settings(short_scenario, agent, total), config, straight, progress=False)
    middle = None
    for stop in (23, 24):
        train(_settings(short_scenario, agent, stop), config, split, resume=middle, progress=False)
        middle = load_checkpoint(split / "checkpoints" / "latest.pt")
        assert middle["loop"]["decisions"] == stop and "in_flight" in middle["loop"]
    train(_settings(short_scenario, agent, total), config, split, resume=middle, progress=False)
    assert_same_run(straight, split)


def test_a_worker_pool_builds_no_simulator_in_the_parent(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """gymnasium builds one env in the parent only to read its spaces; ours builds the spaces
    alone, and the scenario check reads highway-env's defaults from the cache, so a training
    parent never imports highway-env (nor starts a simulator). An off-policy learner's
    workers run at a lower priority than it (they wait on it)."""
    from drive_rl.traffic.highway_defaults import cached_highway_defaults
    from drive_rl.training.local_pool import LEARNER_FIRST_NICENESS

    monkeypatch.setenv("DRIVE_RL_CACHE", str(tmp_path))
    cached_highway_defaults("highway-fast-v0")  # the entry a first check writes
    code = (
        "import os, sys, numpy as np\n"
        "from drive_rl.traffic.checks import validate_scenario\n"
        "from drive_rl.training.local_pool import training_pool\n"
        "from drive_rl.agents.dqn import DQN\n"
        "if __name__ == '__main__':\n"
        "    pool = training_pool(validate_scenario('highway'), 2, DQN)\n"
        "    pool.reset({0: 1, 1: 2})\n"
        "    pool.step(np.array([1, 1]))\n"
        "    workers = [p.pid for v in pool.vectors for p in v.processes]\n"
        "    print([os.getpriority(os.PRIO_PROCESS, pid) - os.nice(0) for pid in workers])\n"
        "    pool.close()\n"
        "    print('highway_env' in sys.modules)\n"
    )
    result = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, timeout=120, check=False
    )
    assert result.returncode == 0, result.stderr
    niceness, imported = result.stdout.strip().splitlines()
    assert niceness == str([LEARNER_FIRST_NICENESS] * 2)
    assert imported == "False"


def test_an_earlier_lockstep_checkpoint_is_refused_with_one_line(
    short_scenario: Path, tmp_path: Path
) -> None:
    """A checkpoint of DQN on several envs without steps in flight (what an earlier drive-rl's
    lockstep schedule wrote) is refused before anything is written: no branch resumes it."""
    from drive_rl.errors import UserError

    config = SMALL["dqn"]
    train(_settings(short_scenario, "dqn", 10), config, tmp_path, progress=False)
    state = load_checkpoint(tmp_path / "checkpoints" / "latest.pt")
    del state["loop"]["in_flight"], state["loop"]["next_group"], state["schedule"]
    written = {p: p.read_bytes() for p in tmp_path.rglob("*") if p.is_file()}
    with pytest.raises(UserError, match=r"another schedule .* than this run's \(staggered\)"):
        train(_settings(short_scenario, "dqn", 20), config, tmp_path, resume=state, progress=False)
    assert {p: p.read_bytes() for p in tmp_path.rglob("*") if p.is_file()} == written


def _record_planned_and_not(
    settings: TrainSettings, config: DQNConfig, folder: Path, monkeypatch: pytest.MonkeyPatch
) -> tuple[Path, Path, list[bool]]:
    """The run trained with resets planned (the default) and with every reset awaited
    (``PLAN_RESETS`` off), recordings included; whether each prepared reset was served."""
    from drive_rl.commands.recording import recording_outputs
    from drive_rl.training import local_pool

    served: list[bool] = []
    prepared = local_pool.LocalPool._prepared_answer

    def counted(self: LocalPool, g: int, envs: list[int], *args: object) -> object:
        answer = prepared(self, g, envs, *args)  # type: ignore[arg-type]
        served.append(answer is not None)
        return answer

    monkeypatch.setattr(local_pool.LocalPool, "_prepared_answer", counted)
    runs = []
    for planned in (True, False):
        monkeypatch.setattr(local_pool, "PLAN_RESETS", planned)
        run = folder / ("planned" if planned else "awaited")
        run.mkdir()
        train(settings, config, run, progress=False, outputs=recording_outputs())
        runs.append(run)
        if planned:
            served_planned = list(served)
        else:
            assert served == []  # none prepared: none served
        served.clear()
    return runs[0], runs[1], served_planned


def _assert_same_recordings(a: Path, b: Path) -> None:
    from test_viz_recording import read_entities

    names = sorted(p.name for p in (a / "episodes").glob("*.rrd"))
    assert len(names) >= 3
    assert names == sorted(p.name for p in (b / "episodes").glob("*.rrd"))
    for name in names:
        one, other = (read_entities(run / "episodes" / name) for run in (a, b))
        for entities in (one, other):  # when it was written
            entities["/__properties"].pop("static RecordingInfo:start_time")
        assert one == other, name


def test_resets_sent_with_the_steps_change_nothing(
    short_scenario: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """A worker env resets right after the step that ends its episode, with the seed the step
    carried (``PlannedStep``), and the loop's reset is answered from that: the same run, bit
    for bit, as with every reset asked for and awaited, recordings of episodes that began so
    (their step infos' snapshots sent for) included; every training reset after the first two
    is served so."""
    settings = TrainSettings(**{**_settings(short_scenario, "dqn", 40).__dict__, "record_every": 3})
    runs = _record_planned_and_not(settings, SMALL["dqn"], tmp_path, monkeypatch)
    planned, awaited, served = runs
    assert len(served) >= 6 and all(served)  # 5-decision episodes: 40 / 5 - 2 resets
    assert_same_run(planned, awaited)
    _assert_same_recordings(planned, awaited)


@pytest.mark.slow  # the same on a mix: the case above is in the default run
def test_resets_sent_with_the_steps_on_maps_change_nothing(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """The same on a mix (each episode's map drawn from its seed): a kept episode's reset is
    asked for again (its reset info carries the road of a map it changed to), the others are
    served from the step."""
    from test_generated import _write_mix

    mix = _write_mix(tmp_path)
    settings = TrainSettings(**{**_settings(mix, "dqn", 40).__dict__, "record_every": 3})
    runs = _record_planned_and_not(settings, SMALL["dqn"], tmp_path, monkeypatch)
    planned, awaited, served = runs
    assert any(served) and not all(served)
    assert_same_run(planned, awaited)
    _assert_same_recordings(planned, awaited)


def test_the_outputs_warm_up_runs_beside_the_start_and_cannot_fail_a_run(
    short_scenario: Path, tmp_path: Path
) -> None:
    """``RunOutputs.warm_up`` (the recorders' imports) runs in a thread of its own while the
    workers start; one that raises leaves the run as it would be without it."""
    import threading

    from drive_rl.training.hooks import RunOutputs

    threads: list[threading.Thread] = []

    def warm_up() -> None:
        threads.append(threading.current_thread())
        raise RuntimeError("no viewer here")

    plain, warmed = tmp_path / "plain", tmp_path / "warmed"
    for run, outputs in ((plain, RunOutputs()), (warmed, RunOutputs(warm_up=warm_up))):
        run.mkdir()
        train(
            _settings(short_scenario, "dqn", 20), SMALL["dqn"], run, progress=False, outputs=outputs
        )
    assert len(threads) == 1 and threads[0] is not threading.main_thread()
    assert_same_run(plain, warmed)
