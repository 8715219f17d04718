"""The continuous action (``[action] kind = "continuous"``, env/command.py) on both backends: an
acceleration command reaches the speed it should within the bounds, an intent held past the
threshold changes lane once, no change into a missing lane; the shield's clip of the command."""

from __future__ import annotations

import dataclasses
import shutil
from pathlib import Path

import numpy as np
import pytest
from conftest import REPO

from drive_rl.config import ActionConfig, ObservationConfig, SafetyConfig
from drive_rl.env.command import acceleration_limit
from drive_rl.env.driving_env import DrivingEnv
from drive_rl.errors import ScenarioError
from drive_rl.traffic.scenario import load_scenario
from drive_rl.types import JunctionFoe, Maneuver, SignalAhead, TrafficSnapshot, VehicleState

CONTINUOUS = '\n[action]\nkind = "continuous"\nmax_accel_mps2 = 2.0\nmax_decel_mps2 = 4.0\n'


@pytest.fixture(scope="module", params=["highway", "sumo"])
def env(request: pytest.FixtureRequest, tmp_path_factory: pytest.TempPathFactory) -> DrivingEnv:
    """A continuous-action env on each backend: the shipped highway-continuous scenario, and a
    copy of sumo-highway with the continuous action."""
    if request.param == "highway":
        scenario = load_scenario("highway-continuous")
    else:
        folder = tmp_path_factory.mktemp("sumo") / "sumo-highway"
        shutil.copytree(REPO / "scenarios" / "sumo-highway", folder)
        path = folder / "scenario.toml"
        path.write_text(path.read_text() + CONTINUOUS)
        scenario = load_scenario(path)
    made = DrivingEnv(scenario)
    yield made
    made.close()


def _command(acceleration: float, intent: float = 0.0) -> np.ndarray:
    """The command asking for ``acceleration`` [m/s2]: a fraction of the bounds (2 and 4)."""
    return np.array([acceleration / (2.0 if acceleration >= 0 else 4.0), intent], np.float32)


def test_an_acceleration_command_reaches_the_speed_it_asks_for_within_the_bounds(
    env: DrivingEnv,
) -> None:
    _, info = env.reset(seed=3)
    speed = info["speed_mps"]
    for asked, held in ((2.0, 2.0), (10.0, 2.0), (-4.0, -4.0), (-9.0, -4.0)):  # m/s2, 1 s each
        _, _, terminated, _, info = env.step(_command(asked))
        assert not terminated
        speed += held
        assert info["speed_mps"] == pytest.approx(speed, abs=1e-3)
        assert info["acceleration_mps2"] == pytest.approx(held, abs=1e-3)
        assert info["command"][0] == held  # what was carried out, clipped to the bounds


def _lanes(env: DrivingEnv, intents: list[float]) -> list[int]:
    lanes = []
    for intent in intents:
        _, _, terminated, _, info = env.step(_command(0.0, intent))
        assert not terminated
        lanes.append(info["lane_index"])
    return lanes


def test_an_intent_past_the_threshold_changes_lane_once_and_never_into_a_missing_lane(
    env: DrivingEnv,
) -> None:
    _, info = env.reset(seed=3)
    start = info["lane_index"]
    mask = info["maneuver_mask"]
    # towards a side with a lane: held for 3 decisions, one change; then released and again
    side, other = (1.0, -1.0) if mask[Maneuver.LANE_RIGHT] else (-1.0, 1.0)
    step = 1 if side > 0 else -1
    lanes = _lanes(env, [side, side, 0.9 * side, 0.3 * side, 0.1 * side])
    assert lanes == [start + step] * 5  # 0.3 is below the threshold, 0.1 re-arms
    _, info = env.reset(seed=3)
    # towards the side with no lane (the start is an edge lane on these seeds): the lane stays
    assert not info["maneuver_mask"][Maneuver.LANE_LEFT if other < 0 else Maneuver.LANE_RIGHT]
    assert _lanes(env, [other, other, 0.0, other]) == [start] * 4


def test_a_bad_action_kind_names_the_file_and_the_key(tmp_path: Path) -> None:
    path = tmp_path / "bad.toml"
    text = (REPO / "scenarios" / "highway.toml").read_text()
    path.write_text(text + '\n[action]\nkind = "steering"\n')
    with pytest.raises(ScenarioError, match=r"bad.toml: action.kind: 'steering' is not one of"):
        load_scenario(path)
    path.write_text(text + "\n[action]\nlane_change_threshold = 0.2\n")
    with pytest.raises(ScenarioError, match=r"bad.toml: action.lane_change_release"):
        load_scenario(path)


def _snapshot(leader_gap_m: float | None, signal: SignalAhead | None = None) -> TrafficSnapshot:
    ego = VehicleState("ego", 0.0, 0.0, 0.0, 25.0, 1)
    others = ()
    if leader_gap_m is not None:  # bumper to bumper: centres a car length further apart
        others = (VehicleState("v1", leader_gap_m + 5.0, 0.0, 0.0, 20.0, 1),)
    return TrafficSnapshot(0.0, ego, others, tuple(Maneuver), signal=signal)


def test_the_shield_clips_the_acceleration_to_what_keeps_the_gap_and_the_stop_line() -> None:
    safety = SafetyConfig(shield=True, min_gap_m=2.0, headway_s=0.8, signal_decel_mps2=3.0)
    obs, action = ObservationConfig(), ActionConfig(kind="continuous")

    def limit(snapshot: TrafficSnapshot) -> float:
        return acceleration_limit(snapshot, safety, obs, action, 1.0)

    assert limit(_snapshot(None)) == 2.0  # an open road: the full acceleration
    assert limit(_snapshot(40.0)) == 2.0  # far enough: 35 - a/2 >= 2 + 0.8 (25 + a) holds
    # 25 m ahead at 20 m/s, the ego at 25: after 1 s at a, gap 20 - a/2 >= 2 + 0.8 (25 + a)
    assert limit(_snapshot(25.0)) == pytest.approx(-2.0 / 1.3, abs=1e-6)
    assert limit(_snapshot(12.0)) == -4.0  # too close to keep: the hardest braking
    red = SignalAhead(distance_m=120.0, state="red")
    # travel 25 + a/2, then braking (25 + a)^2 / 6, plus the 2 m margin, within 120 m
    a = limit(_snapshot(None, red))
    assert a < 0 and 25 + a / 2 + (25 + a) ** 2 / 6 + 2 == pytest.approx(120.0, abs=1e-4)
    assert limit(_snapshot(None, SignalAhead(distance_m=150.0, state="green"))) == 2.0


def test_the_limit_judges_a_give_way_green_and_junction_traffic_as_the_maneuver_shield() -> None:
    obs, action = ObservationConfig(), ActionConfig(kind="continuous")
    give_way = SignalAhead(distance_m=60.0, state="yield", red_in_s=30.0)
    stop = SafetyConfig(shield=True, signal_decel_mps2=3.0, junction_gap_s=1.0)
    judged = dataclasses.replace(stop, yield_green="give_way")
    # "stop": a give-way green is a red; 60 m at 25 m/s is too near to stop: the hardest braking
    assert acceleration_limit(_snapshot(None, give_way), stop, obs, action, 1.0) == -4.0
    # "give_way" and nobody to give way to: a green, the full acceleration
    assert acceleration_limit(_snapshot(None, give_way), judged, obs, action, 1.0) == 2.0
    # an oncoming car with the right of way reaches the conflict area (70-80 m ahead) 2.8 s from
    # now: no acceleration lets the ego pass 1 s before it, come 1 s after it, or stop before it
    ego = VehicleState("ego", 0.0, 0.0, 0.0, 25.0, 1)

    def at(foe_distance_m: float) -> TrafficSnapshot:
        foe = JunctionFoe(
            "v9", 70.0, 80.0, foe_distance_m, foe_distance_m + 10.0, 30.0, True, False
        )
        return TrafficSnapshot(0.0, ego, (), tuple(Maneuver), signal=give_way, junction_foes=(foe,))

    assert acceleration_limit(at(84.0), judged, obs, action, 1.0) == -4.0
    assert acceleration_limit(at(84.0), stop, obs, action, 1.0) == -4.0
    # the same car 300 m away (10 s): the ego is through 6 s before it, at full acceleration
    assert acceleration_limit(at(300.0), judged, obs, action, 1.0) == 2.0


def test_a_recording_shows_the_command_over_time(env: DrivingEnv, tmp_path: Path) -> None:
    from test_viz_recording import read_entities

    from drive_rl.env.metrics import EpisodeMetrics
    from drive_rl.viz.recording import EpisodeRecorder

    recorder = EpisodeRecorder(tmp_path, every=1, scenario_name="continuous", prefix="test")
    _, info = env.reset(seed=5)
    recorder.episode_start(0, 0, env.road(), info)
    metrics = EpisodeMetrics(1.0)
    commands = [(1.0, 0.0), (-2.0, 0.8), (0.5, -0.1)]
    for acceleration, intent in commands:
        action = _command(acceleration, intent)
        _, reward, terminated, truncated, info = env.step(action)
        recorder.step(0, [float(v) for v in action], reward, info, {"command": action[None]})
        metrics.add(reward, info, terminated=terminated, truncated=truncated)
    recorder.episode_end(0, 0, metrics.summary())
    entities = read_entities(recorder.written[0])
    logged = [row[0] for row in entities["/agent/command/acceleration_mps2"]["Scalars:scalars"]]
    np.testing.assert_allclose(logged, [a for a, _ in commands], rtol=1e-6)
    intents = [row[0] for row in entities["/agent/command/lane_change_intent"]["Scalars:scalars"]]
    np.testing.assert_allclose(intents, [i for _, i in commands], rtol=1e-6)
    assert "/agent/maneuvers" not in entities  # no maneuver bars for a command


def test_a_maneuver_sent_to_a_continuous_scenario_is_one_line_from_the_cli() -> None:
    from conftest import main_cli

    done = main_cli("eval", "--policy", "idle", "--scenario", "highway-continuous",
                    "--episodes", "1")  # fmt: skip
    assert done.returncode != 0
    assert "takes a continuous command (acceleration, lane-change intent), got 1" in done.stderr
    assert "Traceback" not in done.stderr


@pytest.mark.parametrize("agent", ["ppo", "dqn"])
def test_a_maneuver_agent_on_a_continuous_scenario_is_one_line(agent: str, tmp_path: Path) -> None:
    from conftest import main_cli

    done = main_cli("train", "--agent", agent, "--scenario", "highway-continuous", "--steps", "5",
                    "--out", str(tmp_path / "run"), "--no-progress")  # fmt: skip
    assert done.returncode != 0
    assert f"{agent} needs a discrete action space" in done.stderr
    assert "Traceback" not in done.stderr
