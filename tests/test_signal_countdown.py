"""``[observation] signal_countdown``: the signal block's countdown to the next change of the ego's
own link between stop and go (``"link"``, the default: ``SignalAhead.green_in_s`` from a red,
``red_in_s`` from a green) or to the program's next switch (``"next_switch"``), on real libsumo.

The backend runs in this process, so the tests force the signal's phase through libsumo
(``trafficlight.setPhase`` / ``setPhaseDuration``) the way a test bench would.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pytest
from conftest import check_refuses_observation_line, eval_refused_with_observation, main_cli

from drive_rl.env.driving_env import DrivingEnv
from drive_rl.env.observation import observe
from drive_rl.traffic.scenario import load_scenario
from drive_rl.traffic.sumo import _libsumo
from drive_rl.types import Maneuver

DATA = Path(__file__).resolve().parent / "data"
RED_TWICE = DATA / "sumo_signal_countdown"  # the ego's approach red over phases 0, 1 and 2
IDLE = int(Maneuver.IDLE)
_COUNTDOWN = -3  # the signal block's 6th entry (the junction distance and speed limit follow)


@pytest.fixture(autouse=True)
def _cache_in_tmp(tmp_path_factory, monkeypatch):
    monkeypatch.setenv("DRIVE_RL_CACHE", str(tmp_path_factory.getbasetemp() / "drive-rl-cache"))


def _signal_after(phase: int, left_s: float, countdown: str = "link"):
    """Real libsumo on ``sumo_signal_countdown``: the signal forced to ``phase`` with
    ``left_s`` of it left, one IDLE decision (1 s) later: (snapshot, observation)."""
    scenario = load_scenario(RED_TWICE)
    observation = dataclasses.replace(scenario.observation, signal_countdown=countdown)
    env = DrivingEnv(dataclasses.replace(scenario, observation=observation))
    try:
        env.reset(seed=0)
        ls = _libsumo()
        ls.trafficlight.setPhase("j", phase)
        ls.trafficlight.setPhaseDuration("j", left_s)
        obs, _r, _term, _trunc, info = env.step(IDLE)
        return info["snapshot"], obs
    finally:
        env.close()


def test_at_a_red_whose_next_switch_leads_to_red_the_link_countdown_runs_to_green() -> None:
    """Phase 0 (the side street's green, 6 s left) switches to its yellow (3 s) and an all-red
    (2 s): red for the ego all along. The program's next switch is in 6 s; the ego's green
    comes in 6 + 3 + 2 = 11 s, and that is what the "link" countdown shows (/ 60 s)."""
    snapshot, obs = _signal_after(0, 7.0)
    signal = snapshot.signal
    assert signal.state == "red" and signal.red_in_s == 0.0
    assert signal.switch_in_s == pytest.approx(6.0)
    assert signal.green_in_s == pytest.approx(6.0 + 3.0 + 2.0)
    assert obs[_COUNTDOWN] == pytest.approx(11.0 / 60.0)
    # the default is the link's; "next_switch" reads the program's next switch, as before
    default = load_scenario(RED_TWICE).observation
    assert default.signal_countdown == "link"
    switch = dataclasses.replace(default, signal_countdown="next_switch")
    assert observe(snapshot, switch)[_COUNTDOWN] == pytest.approx(6.0 / 60.0)


def test_at_a_green_the_link_countdown_runs_to_red() -> None:
    """Phase 3 (the ego's green, 19 s left) then its yellow (3 s): red in 22 s; green now."""
    snapshot, obs = _signal_after(3, 20.0)
    signal = snapshot.signal
    assert signal.state == "green" and signal.green_in_s == 0.0
    assert signal.red_in_s == pytest.approx(19.0 + 3.0)
    assert obs[_COUNTDOWN] == pytest.approx(22.0 / 60.0)


def test_at_a_yellow_the_link_countdown_runs_past_the_red_to_green() -> None:
    """Phase 4 (the ego's yellow, 2 s left), then the side street's 20 + 3 s and the all-red
    2 s: green in 27 s, beyond nothing the clip hides (27 / 60)."""
    snapshot, obs = _signal_after(4, 3.0)
    signal = snapshot.signal
    assert signal.state == "yellow" and signal.red_in_s == pytest.approx(2.0)
    assert signal.green_in_s == pytest.approx(2.0 + 20.0 + 3.0 + 2.0)
    assert obs[_COUNTDOWN] == pytest.approx(27.0 / 60.0)


def test_a_state_set_from_outside_the_program_reads_unknown() -> None:
    """``setRedYellowGreenState`` leaves no program to count along: inf, the input reads 1."""
    scenario = load_scenario(RED_TWICE)
    observation = dataclasses.replace(scenario.observation, signal_countdown="link")
    env = DrivingEnv(dataclasses.replace(scenario, observation=observation))
    try:
        env.reset(seed=0)
        ls = _libsumo()
        ls.trafficlight.setRedYellowGreenState("j", "rrrr")
        obs, _r, _term, _trunc, info = env.step(IDLE)
    finally:
        env.close()
    assert info["snapshot"].signal.state == "red"
    assert info["snapshot"].signal.green_in_s == np.inf and obs[_COUNTDOWN] == 1.0


def test_a_bad_signal_countdown_is_refused_in_one_line(tmp_path: Path) -> None:
    err = check_refuses_observation_line(tmp_path, 'signal_countdown = "phase"')
    bad = tmp_path / "bad.toml"
    expected = f"{bad}: observation.signal_countdown: 'phase' is not one of next_switch, link"
    assert expected in err, err


def test_eval_refuses_a_scenario_that_differs_in_signal_countdown(
    trained_run: tuple[Path, Path], tmp_path: Path
) -> None:
    """The checkpoint trained with the default countdown (the link's), a scenario with the
    program's next switch: refused in one line naming the key (its sixth signal input would count
    down to something else)."""
    err = eval_refused_with_observation(trained_run, tmp_path, 'signal_countdown = "next_switch"')
    assert f"observation.signal_countdown: 'next_switch' here, 'link' in {trained_run[0]}" in err


def test_a_mix_of_two_signal_countdowns_is_refused_in_one_line(
    trained_run: tuple[Path, Path], tmp_path: Path
) -> None:
    """One policy cannot read both: a mix whose members count down to different things."""
    scenario, _run_dir = trained_run
    text = scenario.read_text()
    switch = text.replace(
        "[highway]", '[observation]\nsignal_countdown = "next_switch"\n\n[highway]'
    )
    (tmp_path / "switch.toml").write_text(switch.replace('name = "', 'name = "switch-', 1))
    (tmp_path / "link.toml").write_text(text)
    mix = tmp_path / "mix.toml"
    mix.write_text('name = "both"\n[mix]\nscenarios = ["link.toml", "switch.toml"]\n')
    done = main_cli("scenario", "check", str(mix))
    assert done.returncode != 0
    assert len(done.stderr.strip().splitlines()) == 1, done.stderr
    assert "observation.signal_countdown: 'next_switch' here, 'link' in " in done.stderr


def test_a_checkpoint_from_before_the_key_is_refused_where_the_default_differs(
    trained_run: tuple[Path, Path], tmp_path: Path
) -> None:
    """A checkpoint that does not record ``signal_countdown`` was trained before the key existed,
    on the program's next switch: judged so, not by today's default (the link's), and refused."""
    import torch

    scenario, run_dir = trained_run
    state = torch.load(run_dir / "checkpoints" / "latest.pt", weights_only=False)
    del state["observation"]["signal_countdown"]
    old = tmp_path / "old.pt"
    torch.save(state, old)
    done = main_cli("eval", str(old), "--scenario", str(scenario), "--episodes", "1")
    assert done.returncode == 2, done.stderr
    assert len(done.stderr.strip().splitlines()) == 1, done.stderr
    assert "observation.signal_countdown: 'link' here, 'next_switch' in " in done.stderr
