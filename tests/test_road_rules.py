"""Road rules on SUMO against real libsumo: signals, stopping, contact against minGap, outcomes,
the begin time of a .sumocfg, and resets from saved warm-ups.

The backend runs in this process, so the tests reach into libsumo to force a signal's state
(``trafficlight.setRedYellowGreenState``) the way a test bench would.
"""

from __future__ import annotations

import dataclasses
import itertools
from pathlib import Path

import numpy as np
import pytest

from drive_rl.config import OutcomesConfig
from drive_rl.env.driving_env import DrivingEnv
from drive_rl.env.metrics import EpisodeMetrics
from drive_rl.traffic.scenario import load_scenario
from drive_rl.traffic.sumo import SumoBackend, _libsumo
from drive_rl.traffic.sumo_files import EGO_ID
from drive_rl.types import Maneuver

DATA = Path(__file__).resolve().parent / "data"
SIGNAL = DATA / "sumo_signal"
IDLE, FASTER, SLOWER = int(Maneuver.IDLE), int(Maneuver.FASTER), int(Maneuver.SLOWER)


@pytest.fixture(autouse=True)
def _cache_in_tmp(tmp_path_factory, monkeypatch):
    monkeypatch.setenv("DRIVE_RL_CACHE", str(tmp_path_factory.getbasetemp() / "drive-rl-cache"))


@pytest.fixture
def make_env():
    made: list[DrivingEnv] = []

    def make(scenario, **kwargs) -> DrivingEnv:
        env = DrivingEnv(scenario, **kwargs)
        made.append(env)
        return env

    yield make
    for env in made:
        env.close()


def _force_signal(char: str) -> None:
    ls = _libsumo()
    links = len(ls.trafficlight.getRedYellowGreenState("j"))
    ls.trafficlight.setRedYellowGreenState("j", char * links)


def _signal_scenario(**outcomes):
    scenario = load_scenario(SIGNAL)
    return dataclasses.replace(
        scenario, outcomes=dataclasses.replace(scenario.outcomes, **outcomes)
    )


def test_running_a_forced_red_is_a_red_light_outcome(make_env):
    env = make_env(str(SIGNAL))
    env.reset(seed=0)
    _force_signal("r")
    seen = []
    for _ in range(40):
        _obs, _reward, terminated, truncated, info = env.step(IDLE)
        if terminated or truncated:
            break
        seen.append(info["snapshot"].signal)
    assert terminated and info["outcome"] == "red_light" and not info["success"]
    assert info["ran_red_light"] and info["infractions"] == ["red_light"]
    assert info["rewards"]["infraction"] == 1.0
    # The observation showed it coming: red, and nearer every decision.
    assert all(s is not None and s.state == "red" for s in seen)
    assert [s.distance_m for s in seen] == sorted((s.distance_m for s in seen), reverse=True)


def _stop_before_the_red(env: DrivingEnv) -> list[dict]:
    """From the reset: SLOWER (10 -> 5 m/s), IDLE to 8 m before the stop line, then SLOWER six
    times (the stop target: 0 m/s, within max_decel_mps2); each step's info, none ending the
    episode from the IDLE on."""
    _obs, _r, _te, _tr, info = env.step(SLOWER)
    infos = [info]
    while info["snapshot"].signal.distance_m > 8.0:
        _obs, _r, terminated, _tr, info = env.step(IDLE)
        assert not terminated
        infos.append(info)
    for _ in range(6):
        _obs, _r, terminated, _tr, info = env.step(SLOWER)
        assert not terminated
        infos.append(info)
    return infos


def test_stopping_before_a_red_is_no_infraction_and_the_ego_pulls_away_on_green(make_env):
    env = make_env(str(SIGNAL))
    _obs, info = env.reset(seed=0)
    _force_signal("r")
    decel_bound = env.scenario.sumo.max_decel_mps2 * env.scenario.episode.decision_period_s
    infos = _stop_before_the_red(env)
    speeds = [info["speed_mps"]] + [i["speed_mps"] for i in infos]
    assert all(i["infractions"] == [] for i in infos[-6:])
    info = infos[-1]
    assert info["speed_mps"] == 0.0 and info["snapshot"].target_speed_mps == 0.0
    assert 0.0 < info["snapshot"].signal.distance_m < 8.0  # before the stop line
    drops = [a - b for a, b in itertools.pairwise(speeds)]
    assert max(drops) <= decel_bound + 1e-6
    _force_signal("G")
    for _ in range(40):
        _obs, _r, terminated, truncated, info = env.step(FASTER)
        if terminated or truncated:
            break
    assert terminated and info["outcome"] == "route_completed" and info["success"]
    assert not info["emergency_brake"]


def test_a_lane_change_standing_at_a_red_stop_line_is_not_running_it(make_env):
    """Two lanes up to a red: the ego stopped just before the stop line changes lanes. Its
    front never crosses the line (it stays on the approach), so no red light is run; the next
    signal's link index changes with the lane, which alone counted as crossing the line (two of
    the shipped SUMO policy's three red lights on sumo-grid)."""
    env = make_env(str(DATA / "sumo_signal_two"))
    _obs, info = env.reset(seed=0)
    _force_signal("r")
    _stop_before_the_red(env)
    # the last few decimetres, where the policy's ego stood (SUMO's speed mode lets the ego run
    # a red, so no command of the policy's stops it that close): moved up, still standing
    ls = _libsumo()
    lane = ls.vehicle.getLaneID(EGO_ID)
    ls.vehicle.moveTo(EGO_ID, lane, ls.lane.getLength(lane) - 0.3)
    _obs, _r, terminated, _tr, info = env.step(IDLE)
    snapshot = info["snapshot"]
    assert not terminated and snapshot.ego.speed_mps == 0.0
    assert 0.0 < snapshot.signal.distance_m < 0.5, snapshot.signal
    change = Maneuver.LANE_LEFT if Maneuver.LANE_LEFT in snapshot.available else Maneuver.LANE_RIGHT
    _obs, _r, terminated, _tr, info = env.step(int(change))
    assert info["lane_changed"] and info["snapshot"].ego.lane_index != snapshot.ego.lane_index
    assert not terminated and not info["ran_red_light"] and info["infractions"] == []
    _force_signal("G")
    for _ in range(40):
        _obs, _r, terminated, truncated, info = env.step(FASTER)
        if terminated or truncated:
            break
    assert terminated and info["outcome"] == "route_completed"


def test_a_red_light_set_to_penalty_is_counted_and_the_episode_goes_on(make_env):
    env = make_env(_signal_scenario(red_light="penalty"))
    _obs, info = env.reset(seed=0)
    _force_signal("r")
    metrics = EpisodeMetrics(env.scenario.episode.decision_period_s)
    rewards = []
    for _ in range(60):
        _obs, reward, terminated, truncated, info = env.step(IDLE)
        metrics.add(reward, info, terminated=terminated, truncated=truncated)
        rewards.append((reward, info["infractions"]))
        if terminated or truncated:
            break
    assert terminated and info["outcome"] == "route_completed"
    assert not info["success"]  # a completed route with a red light run is no success
    crossing = [r for r, found in rewards if found == ["red_light"]]
    assert len(crossing) == 1 and crossing[0] < min(r for r, found in rewards if not found)
    summary = metrics.summary()
    assert summary["red_lights"] == 1.0 and summary["infractions"] == 1.0
    assert summary["outcome_route_completed"] == 1.0 and summary["success"] == 0.0
    assert summary["route_completion"] == pytest.approx(1.0)


def test_waiting_longer_than_stall_s_is_stalled(make_env):
    env = make_env(str(SIGNAL))
    env.reset(seed=0)
    _force_signal("r")
    for _ in range(60):
        _obs, _r, terminated, truncated, info = env.step(SLOWER)
        if terminated or truncated:
            break
    assert terminated and info["outcome"] == "stalled" and not info["success"]
    assert info["time_s"] == pytest.approx(env.scenario.outcomes.stall_s + 2.0, abs=2.0)


def test_a_gap_below_min_gap_is_no_collision_but_contact_is(make_env):
    env = make_env(str(DATA / "sumo_mingap"))
    env.reset(seed=0)
    ls = _libsumo()

    def gap_m() -> float:  # bumper to bumper, from SUMO's own positions
        back = ls.vehicle.getLanePosition("blocker") - ls.vehicle.getLength("blocker")
        return back - ls.vehicle.getLanePosition(EGO_ID)

    min_gap = ls.vehicle.getMinGap(EGO_ID)
    assert min_gap == pytest.approx(2.5)
    while gap_m() > 1.2:
        _obs, _r, terminated, _tr, info = env.step(IDLE)
        assert not terminated
    for _ in range(10):  # stop, then stand 1.6 s well inside the minGap
        _obs, _r, terminated, _tr, info = env.step(SLOWER)
        assert not terminated and not info["crashed"]
    assert info["speed_mps"] == 0.0 and 0.0 < gap_m() < min_gap
    for _ in range(20):
        _obs, _r, terminated, _tr, info = env.step(FASTER)
        if terminated:
            break
    assert terminated and info["crashed"] and info["outcome"] == "collision"
    assert gap_m() <= 0.05


def test_the_begin_time_of_a_sumocfg_is_honoured(make_env):
    env = make_env(str(DATA / "sumo_late_begin"))
    _obs, info = env.reset(seed=0)
    # SUMO started at the .sumocfg's <begin> (23,500 s) and warmed up from there, so the morning
    # demand (from 23,512 s) is on the road when the ego enters.
    assert _libsumo().simulation.getTime() >= 23500.0 + env.scenario.sumo.warmup_s
    assert _libsumo().vehicle.getIDCount() >= 10 and info["snapshot"].others
    assert info["time_s"] == 0.0  # episode time counts from the ego's entry


def test_a_reset_loads_a_saved_warmup_and_the_same_seed_gives_the_same_episode(make_env):
    scenario = load_scenario("sumo-arterial")
    slots = scenario.sumo.warmup_states

    def episode(backend: SumoBackend, seed: int) -> list[tuple[float, float]]:
        first = backend.reset(seed)
        trace = [(first.distance_m, first.ego.speed_mps)]
        for _ in range(15):
            snap = backend.step(Maneuver.IDLE)
            trace.append((round(snap.distance_m, 6), round(snap.ego.speed_mps, 6)))
        return trace

    backend = SumoBackend(scenario, ego_driver="simulator")
    try:
        first = episode(backend, 3)
        assert backend.warmups_simulated == 1
        episode(backend, 3 + slots)  # the same saved warm-up, 1 s more traffic, another seed
        assert backend.warmups_simulated == 1
        episode(backend, 4)
        assert backend.warmups_simulated == 2
        assert episode(backend, 3) == first  # after other episodes in this simulation
    finally:
        backend.close()
    again = SumoBackend(scenario, ego_driver="simulator")
    try:
        assert episode(again, 3) == first  # a new backend after another in this process
    finally:
        again.close()


def test_outcome_names_are_one_enumeration_everywhere():
    from drive_rl.env.metrics import METRIC_KEYS, OUTCOME_KEYS, TABLE_ROWS
    from drive_rl.env.outcomes import OUTCOMES

    assert {f"outcome_{o.value}" for o in OUTCOMES} == set(OUTCOME_KEYS)
    assert set(OUTCOME_KEYS) <= set(METRIC_KEYS)
    assert set(OUTCOME_KEYS) <= {key for key, _title, _fmt in TABLE_ROWS}
    assert OutcomesConfig().red_light == "terminate"


def test_the_shield_keeps_stop_lines_and_lanes_that_end():
    from drive_rl.config import ObservationConfig, SafetyConfig
    from drive_rl.env.safety import safe_mask
    from drive_rl.types import LaneAhead, SignalAhead, TrafficSnapshot, VehicleState

    config = SafetyConfig(shield=True, faster_gain_mps=5.0, signal_decel_mps2=3.5, lane_end_m=200)
    every = tuple(Maneuver)

    def mask(speed: float, state: str, distance: float, **kwargs) -> set[Maneuver]:
        snapshot = TrafficSnapshot(
            0.0,
            VehicleState("ego", 0.0, 0.0, 0.0, speed, lane_index=1),
            (),
            every,
            lane_count=3,
            target_speed_mps=speed,
            signal=kwargs.pop("signal_override", None) or SignalAhead(distance, state),
            **kwargs,
        )
        return {
            Maneuver(i) for i in np.flatnonzero(safe_mask(snapshot, config, ObservationConfig()))
        }

    # 14 m/s needs 14 (a second) + 28 (braking at 3.5) + 2 m: at 60 m it may go on, at 40 m not.
    assert mask(14.0, "red", 60.0) >= {Maneuver.IDLE, Maneuver.LANE_LEFT}
    assert Maneuver.FASTER not in mask(14.0, "red", 60.0)  # 19 m/s would need 90 m
    assert mask(14.0, "red", 40.0) == {Maneuver.SLOWER}
    assert mask(14.0, "green", 40.0) == set(every)
    assert mask(14.0, "yield", 40.0) == {Maneuver.SLOWER}  # no view into the junction: wait
    assert mask(14.0, "yellow", 40.0) == {Maneuver.SLOWER}  # it can still stop (28 + 2 m)
    assert mask(14.0, "yellow", 20.0) == set(every)  # too late to stop: drive on
    standing = {Maneuver.IDLE, Maneuver.SLOWER, Maneuver.LANE_LEFT, Maneuver.LANE_RIGHT}
    assert mask(0.0, "red", 5.0) == standing  # it may wait, but not pull away (FASTER)
    # standing 1.7 m before the line (inside the 2 m margin), green with red in 1.5 s: it may
    # stay (the old margin test then forced FASTER into the junction as the green ended)
    ending = SignalAhead(1.7, "green", switch_in_s=0.0, red_in_s=1.5)
    assert Maneuver.IDLE in mask(0.0, "green", 1.7, signal_override=ending)
    ends = LaneAhead(True, False, 150.0)
    lanes = (ends, LaneAhead(True), LaneAhead(True, False, 400.0))
    found = mask(10.0, "green", 500.0, lanes_ahead=lanes)
    assert Maneuver.LANE_LEFT not in found and Maneuver.LANE_RIGHT in found


def test_a_recording_shows_signals_the_route_and_how_the_episode_ended(make_env, tmp_path):
    from test_viz_recording import read_entities, verify

    from drive_rl.viz.recording import EpisodeRecorder

    env = make_env(str(SIGNAL))
    recorder = EpisodeRecorder(tmp_path, every=1, scenario_name="sumo-signal", prefix="test")
    _obs, info = env.reset(seed=0)
    recorder.episode_start(0, 0, env.road(), info)
    _force_signal("r")
    metrics = EpisodeMetrics(env.scenario.episode.decision_period_s)
    while True:
        _obs, reward, terminated, truncated, info = env.step(IDLE)
        recorder.step(0, IDLE, float(reward), info, {})
        metrics.add(reward, info, terminated=terminated, truncated=truncated)
        if terminated or truncated:
            break
    recorder.episode_end(0, 0, metrics.summary())
    (path,) = recorder.written
    verify(path)
    entities = read_entities(path)
    assert len(entities["/world/route"]["static LineStrips3D:strips"]) == 1
    signals = entities["/world/signals"]
    red = [230, 30, 30]
    last_colors = signals["Points3D:colors"][-1]
    assert last_colors and all(_rgb(c) == red for c in last_colors)
    events = entities["/episode/events"]
    assert events["step"] == [metrics.summary()["length"]]  # one line, at the last decision
    assert events["TextLog:text"][-1] == ["red light; episode ended: red light (no success)"]


def test_signal_heads_are_looked_up_only_for_steps_that_may_be_drawn(make_env):
    """A step's signal heads are for drawing only: an episode whose step infos carry no
    snapshot leaves them out, and drives the very same (observations, rewards, infos); its
    reset snapshot, which every reset info carries, keeps them, as a pool asking for the
    snapshots mid-episode gets them from the next step on."""
    runs = {}
    for drawn in (True, False):
        env = make_env(str(SIGNAL))
        obs, info = env.reset(seed=0, options={"info_snapshot": drawn})
        heads = [len(info["snapshot"].signals)]
        trace = [obs.tobytes()]
        for _ in range(6):
            obs, reward, terminated, truncated, info = env.step(IDLE)
            heads.append(len(env.unwrapped._snapshot.signals))
            info.pop("snapshot", None)
            trace.append(repr((obs.tobytes(), reward, terminated, truncated, sorted(info.items()))))
        if not drawn:
            env._info_snapshot = True  # as a pool sets it on a restarted worker's env
            env.step(IDLE)
            heads.append(len(env.unwrapped._snapshot.signals))
        env.close()
        runs[drawn] = (trace, heads)
    assert runs[True][0] == runs[False][0]
    assert all(n > 0 for n in runs[True][1])
    assert runs[False][1][0] > 0 and runs[False][1][1:-1] == [0] * 6 and runs[False][1][-1] > 0


def _rgb(packed: int) -> list[int]:
    """Rerun stores a colour as one 0xRRGGBBAA integer."""
    return [(packed >> 24) & 255, (packed >> 16) & 255, (packed >> 8) & 255]


def test_the_ego_enters_at_most_at_the_speed_limit_of_its_first_edge(make_env):
    # SUMO refuses a departure above the limit (seen on SUMO's own grid6 with the default 20 m/s)
    scenario = load_scenario(SIGNAL)
    fast = dataclasses.replace(scenario.sumo, ego_depart_speed_mps=30.0)
    env = make_env(dataclasses.replace(scenario, sumo=fast))
    _obs, info = env.reset(seed=0)
    assert 0.0 < info["speed_mps"] <= 13.89  # (and at most the top target speed, 10)
    assert info["snapshot"].target_speed_mps == 10.0  # the nearest target speed


def test_highway_env_fills_the_lane_that_ends_on_merge(make_env):
    """The same fields on the other backend: merge-v1's acceleration lane ends beside the ego."""
    env = make_env("merge")
    _obs, info = env.reset(seed=0)
    left, own, right = info["snapshot"].lanes_ahead
    assert left.continues and own.continues and not right.present  # before the merge
    for _ in range(30):
        _obs, _r, terminated, _tr, info = env.step(SLOWER)
        assert not terminated
        if info["snapshot"].lanes_ahead[2].present:
            break
    right = info["snapshot"].lanes_ahead[2]
    assert right.present and not right.continues and 0.0 < right.distance_m < 100.0
    assert info["snapshot"].signal is None and info["snapshot"].route_length_m == 0.0


def test_the_shield_does_not_drive_into_the_yellows_dilemma(make_env):
    """Green with 0.3 s left at 36 m at 14 m/s, and a 2 s yellow: keeping on, the ego could no
    longer stop comfortably once the yellow shows (30 m at 3.5 m/s^2) nor reach the line before
    red (2.6 s). The old shield let IDLE through the green and ran the red; now it brakes while
    it still can, because the signal says when red comes (the switch and the yellow's length)."""
    env = make_env(str(DATA / "sumo_yellow"))
    _obs, info = env.reset(seed=0)
    ls = _libsumo()
    ls.trafficlight.setPhase("j", 0)  # green for the ego (the program "short" of the scenario)
    while info["snapshot"].signal.distance_m > 50.0:
        _obs, _r, _term, _trunc, info = env.step(IDLE)
    ls.trafficlight.setPhaseDuration("j", 1.3)  # 1.3 s of green left at 49.7 m
    _obs, _r, _term, _trunc, info = env.step(IDLE)
    signal = info["snapshot"].signal
    assert signal.state == "green" and signal.distance_m == pytest.approx(35.7, abs=0.1)
    assert signal.switch_in_s == pytest.approx(0.3) and signal.red_in_s == pytest.approx(2.3)
    assert not info["action_mask"][IDLE]  # 44 m to stop from 14 m/s after a second: brake now
    for _ in range(12):  # always IDLE: the shield replaces it where it fails
        _obs, _r, terminated, _trunc, info = env.step(IDLE)
        assert not terminated and not info["ran_red_light"]
    assert info["speed_mps"] == 0.0 and info["snapshot"].signal.state == "red"
    assert 0.0 < info["snapshot"].signal.distance_m < 5.0


def test_no_lane_change_inside_a_junction_into_a_lane_that_ends(make_env):
    """Inside a junction getBestLanes lists only the lane the connection leads to, so the lane
    beside it read "absent, continues" and a lane change there into a left-turn-only lane
    passed the lane-end check (the ego then ran out of lane at the next junction). Now the
    lanes beyond the junction come from the network: that one ends, and the change is refused.
    The policy changes left whenever it is offered."""
    env = make_env(str(DATA / "sumo_junction_lanes"))
    _obs, info = env.reset(seed=0)
    inside = 0
    for _ in range(80):
        snapshot = info["snapshot"]
        if _libsumo().vehicle.getRoadID(EGO_ID).startswith(":j_"):  # in junction j
            inside += 1
            left, own, _right = snapshot.lanes_ahead
            assert left.present and not left.continues and own.continues
            assert not info["action_mask"][Maneuver.LANE_LEFT]
        offered = info["action_mask"][Maneuver.LANE_LEFT]
        _obs, _r, terminated, truncated, info = env.step(
            int(Maneuver.LANE_LEFT) if offered else IDLE
        )
        if terminated or truncated:
            break
    assert inside >= 2 and info["outcome"] == "route_completed", info["snapshot"].events


def _contact_at_a_junction(env: DrivingEnv, ego_link: str) -> tuple[dict, EpisodeMetrics]:
    """The ego (IDLE) and a car on the crossing road reach junction j together; the crossing
    car's links hold priority green, the ego's are ``ego_link``."""
    _obs, info = env.reset(seed=0)
    metrics = EpisodeMetrics(env.scenario.episode.decision_period_s)
    ls = _libsumo()
    links = ls.trafficlight.getControlledLinks("j")
    state = "".join(ego_link if link[0][0] == "a_j_0" else "G" for link in links)
    ls.vehicle.add("cross", "cross", departPos="0", departSpeed="13.89")
    for _ in range(30):
        ls.trafficlight.setRedYellowGreenState("j", state)
        _obs, reward, terminated, _tr, info = env.step(IDLE)
        metrics.add(reward, info, terminated=terminated, truncated=_tr)
        if terminated:
            break
    assert terminated and ls.vehicle.getLaneID(EGO_ID).startswith(":j")
    return info, metrics


def test_a_contact_between_two_links_with_priority_is_a_junction_contact_not_a_collision(
    make_env,
):
    # Both links priority green: SUMO's right of way orders no conflict between them (as for
    # the overlapping internal lanes of a cluster junction). Before: a collision.
    env = make_env(str(DATA / "sumo_junction_contact"))
    info, metrics = _contact_at_a_junction(env, "G")
    assert info["outcome"] == "junction_contact" and not info["crashed"]
    assert info["infractions"] == ["junction_contact"] and info["rewards"]["infraction"] == 0.0
    assert "junction_contact with cross" in info["snapshot"].events and not info["success"]
    summary = metrics.summary()
    assert summary["outcome_junction_contact"] == 1.0 and summary["collision"] == 0.0
    assert summary["outcome_collision"] == 0.0 and summary["infractions"] == 0.0
    # The ego's link had to give way (a minor green): the driver's collision, as before.
    info, metrics = _contact_at_a_junction(env, "g")
    assert info["outcome"] == "collision" and info["crashed"]
    assert metrics.summary()["outcome_junction_contact"] == 0.0


def test_the_judge_sees_the_oncoming_traffic_a_green_that_gives_way_yields_to(make_env, tmp_path):
    """``yield_green = "give_way"`` leaves a green that gives way (``g``) to the junction check,
    but at ``sumo-arterial``'s left turn ``vehicle.getJunctionFoes`` lists no oncoming car (the
    connection has an internal waiting position): the teacher let the ego turn into the
    oncoming stream (4 of the 7 arterial collisions classified, docs/generalisation-log.md). Now
    the cars on and entering the internal lanes that cross the turn are foes the ego gives way
    to, and the shielded ego, as fast as the shield lets it, completes its route."""
    import math
    import shutil

    folder = tmp_path / "arterial-give-way"
    shutil.copytree(Path(__file__).resolve().parents[1] / "scenarios" / "sumo-arterial", folder)
    toml = folder / "scenario.toml"
    # (at the scenario's 2.39 m/s^2: seed 10000 also needs the route's leader in the turn,
    # test_the_shield_keeps_behind_a_car_that_turns_ahead_of_the_ego)
    text = toml.read_text()
    toml.write_text(
        text.replace("\njunction_gap_s = 2.0", '\nyield_green = "give_way"\njunction_gap_s = 2.0')
    )
    env = make_env(str(folder))
    assert env.scenario.safety.yield_green == "give_way"
    assert env.scenario.sumo is not None and env.scenario.sumo.max_accel_mps2 == 2.39
    oncoming_seen = 0
    for seed in (10000, 10001):
        _obs, info = env.reset(seed=seed)
        terminated = truncated = False
        while not (terminated or truncated):
            snapshot = info["snapshot"]
            signal, ego = snapshot.signal, snapshot.ego
            if signal is not None and signal.state == "yield" and signal.distance_m < 60.0:
                heading = (math.cos(ego.heading_rad), math.sin(ego.heading_rad))
                oncoming = [
                    v
                    for v in snapshot.others
                    if math.cos(v.heading_rad - ego.heading_rad) < -0.85
                    and 0
                    < (v.x_m - ego.x_m) * heading[0]
                    + (v.y_m - ego.y_m) * heading[1]
                    - signal.distance_m
                    < 60.0  # beyond the stop line: not through the junction yet
                ]
                if oncoming:
                    oncoming_seen += 1
                    yields_to = {f.vehicle_id for f in snapshot.junction_foes if f.ego_yields}
                    assert {v.vehicle_id for v in oncoming} & yields_to, (seed, snapshot.time_s)
            mask = info["action_mask"]  # the fastest maneuver the shield lets through
            action = next(a for a in (FASTER, IDLE, SLOWER) if mask[a])
            _obs, _r, terminated, truncated, info = env.step(action)
        assert info["outcome"] == "route_completed", (seed, info["snapshot"].events)
    assert oncoming_seen >= 3


def test_the_shield_keeps_behind_a_car_that_turns_ahead_of_the_ego(make_env):
    """A slow car ahead turns left at a junction, as the ego's route does. The lane slots tell
    lanes apart in the ego's heading frame, so a car some 25 degrees into the turn sits beside
    the ego there, and the fastest driver the shield let through ran into it (at
    ``sumo-arterial``'s left turn too, seed 10000 of the give-way test). The backend now reports
    the leader along the ego's route lanes (``vehicle.getLeader``), and the shield keeps its
    distance to it where the slots miss it: the same driver follows the car round the turn."""
    from drive_rl.env.observation import lane_neighbours

    env = make_env(str(DATA / "sumo_turn_leader"))
    observation = env.scenario.observation
    _obs, info = env.reset(seed=0)
    missed_by_the_slots = 0
    terminated = truncated = False
    while not (terminated or truncated):
        snapshot = info["snapshot"]
        leader = snapshot.route_leader
        slots = lane_neighbours(snapshot, observation.lane_width_m, observation.range_m)
        if leader is not None and slots[2] is None:  # the own lane's leader slot is empty
            missed_by_the_slots += 1
            assert leader.vehicle_id == "turner" and leader.gap_m > 0.0
        mask = info["action_mask"]  # the fastest maneuver the shield lets through
        action = next(a for a in (FASTER, IDLE, SLOWER) if mask[a])
        _obs, _r, terminated, truncated, info = env.step(action)
    assert info["outcome"] == "route_completed", info["snapshot"].events
    assert missed_by_the_slots >= 1


def _turn_right_at_j(make_env, depart_lane: int, *, net: str = "sumo_turn", **sumo: object):
    """``tests/data/sumo_turn`` (or ``net``: ``sumo_turn_four``) with the ego in lane
    ``depart_lane`` of three (four; 0 the left), its route turning right at j, which only the
    right lane does; the shield on, judging lane ends within 200 m; success is the route
    completed."""
    scenario = load_scenario(DATA / net)
    assert scenario.sumo is not None
    return make_env(
        dataclasses.replace(
            scenario,
            sumo=dataclasses.replace(scenario.sumo, ego_depart_lane=depart_lane, **sumo),
            safety=dataclasses.replace(scenario.safety, shield=True, lane_end_m=200.0),
            outcomes=dataclasses.replace(scenario.outcomes, success="route"),
        )
    )


def _changes_right_keeping_when_allowed(env, keeps=lambda snapshot: (FASTER, IDLE, SLOWER)):
    """Drive an episode keeping the lane whenever the shield lets it (the first of ``keeps``
    that passes, else the first maneuver it allows): the snapshots at which it changed right.
    The episode must end with the route completed."""
    _obs, info = env.reset(seed=0)
    changed = []
    terminated = truncated = False
    while not (terminated or truncated):
        mask, snapshot = info["action_mask"], info["snapshot"]
        choices = keeps(snapshot)
        action = next((a for a in choices if mask[a]), int(np.flatnonzero(mask)[0]))
        if action == Maneuver.LANE_RIGHT:
            changed.append(snapshot)
        _obs, _r, terminated, truncated, info = env.step(action)
    assert info["outcome"] == "route_completed", info["snapshot"].events
    return changed


def test_the_shield_changes_out_of_a_lane_that_ends_at_the_last_chance(make_env):
    """The ego starts in the middle of three lanes; its route turns right at j, which only the
    right lane does (``tests/data/sumo_turn``). A driver that keeps its lane whenever the shield
    lets it (the fastest keep first) ran out of lane at j: the lane-end check only refused lane
    changes into a lane that ends, and passed IDLE to the lane's end (seed 1 of the shipped
    setting missed its lane change so before the left turn at ``sumo-arterial``'s j3). Now a
    keep fails once the lane left is too short to change after one more period: the same driver
    changes right near j (not before), and completes its route."""
    changed = _changes_right_keeping_when_allowed(_turn_right_at_j(make_env, 1))
    left_m = [snapshot.lanes_ahead[1].distance_m for snapshot in changed]
    assert len(left_m) == 1 and 0.0 < left_m[0] < 40.0


def test_the_shield_changes_a_standing_ego_out_of_a_lane_that_ends(make_env):
    """The ego in the middle of three lanes, its route turning right at j (only the right lane
    does, ``tests/data/sumo_turn``), the right lane free, a target speed of 0 m/s. A driver that
    keeps its lane, braking to a stand once 40 m are left, stood 27 m before the lane's end to
    the time limit: standing, the last chance at its own speed needs only ``min_gap_m`` (seed 1
    retrained with that judge stood 16 m before the end of a lane beside a free one, then ran
    out of lane once it filled). Now, while the change into the lane that continues passes, a
    keep fails within the last chance at the speed limit (2 + 2 x 13.89 m): the driver changes
    right there as it comes to a stand (1 m/s, 27 m left) and completes its route."""
    env = _turn_right_at_j(make_env, 1, target_speeds_mps=(0.0, 5.0, 10.0))

    def brake_near_the_end(snapshot):
        near = snapshot.lanes_ahead[1].distance_m < 40.0
        return (SLOWER, IDLE, FASTER) if near else (FASTER, IDLE, SLOWER)

    changed = _changes_right_keeping_when_allowed(env, brake_near_the_end)
    assert len(changed) == 1 and changed[0].ego.speed_mps < 2.0
    assert 2.0 < changed[0].lanes_ahead[1].distance_m < 2.0 + 2 * 13.89


def test_the_shield_changes_twice_out_of_the_outer_lane_of_three(make_env):
    """The ego in the left lane of three, its route turning right at j, which only the right
    lane does (``tests/data/sumo_turn``): two changes are needed. A driver that keeps its lane
    whenever the shield lets it ran out of lane at j: the lane-end check refused the change into
    the middle lane (it ends at j too), so neither change came. Now a change into a lane that
    ends passes where the own lane ends no later and no lane lies on the other side (the lanes
    that continue lie beyond it), and the last chance for the first of two changes comes a
    period earlier: the same driver changes right twice near j and completes its route."""
    changed = _changes_right_keeping_when_allowed(_turn_right_at_j(make_env, 0))
    left_m = [snapshot.lanes_ahead[1].distance_m for snapshot in changed]
    assert len(left_m) == 2 and 0.0 < left_m[1] < left_m[0] < 60.0


def test_a_lane_change_is_offered_only_into_a_lane_the_ego_may_use(make_env):
    """A road with a sidewalk as SUMO's lane 0, a bus lane as 1, three car lanes, and a marking
    that lets only buses change right out of the leftmost (``tests/data/sumo_restricted_lanes``).
    LANE_RIGHT was offered wherever a lane lay to the right: into the bus lane and across the
    marking SUMO refused the change without a word (the decision wasted, the policy taught that
    a change happened), and the lane index and count (the observation's lane feature, the
    right-lane reward) counted five lanes. Now the ego sees the three it may drive on, and a
    change is available only into a lane it may enter where the lane it leaves lets it change
    that way: each one offered and taken happens."""
    ls = _libsumo()
    env = make_env(str(DATA / "sumo_restricted_lanes"))
    _obs, info = env.reset(seed=0)
    left, right = int(Maneuver.LANE_LEFT), int(Maneuver.LANE_RIGHT)
    seen = []
    for action in (right, right, left, left, left, right, IDLE):
        snapshot = info["snapshot"]
        changes = {m.name for m in snapshot.available} & {"LANE_LEFT", "LANE_RIGHT"}
        seen.append((ls.vehicle.getLaneIndex(EGO_ID), snapshot.ego.lane_index, sorted(changes)))
        assert snapshot.lane_count == 3  # the bus lane beside is no lane of the ego's
        assert snapshot.lanes_ahead[2].present == (snapshot.ego.lane_index < 2)
        if ls.vehicle.getLaneIndex(EGO_ID) == 2:  # the rightmost car lane is the right lane
            assert info["rewards"]["right_lane"] == 1.0
        _obs, _r, terminated, truncated, info = env.step(action)
        assert not (terminated or truncated)
        offered = Maneuver(action) in snapshot.available and action != IDLE
        assert info["snapshot"].lane_changed == offered
    assert seen == [
        (3, 1, ["LANE_LEFT", "LANE_RIGHT"]),  # the middle car lane
        (2, 2, ["LANE_LEFT"]),  # the bus lane to the right: no change there
        (2, 2, ["LANE_LEFT"]),
        (3, 1, ["LANE_LEFT", "LANE_RIGHT"]),
        (4, 0, []),  # the leftmost: only buses may change right
        (4, 0, []),
        (4, 0, []),
    ]


@pytest.mark.parametrize(("depart_lane", "changes"), [(0, 3), (1, 2)])
def test_the_shield_changes_as_often_as_needed_out_of_an_inner_lane_of_four(
    make_env, depart_lane, changes
):
    """Four lanes, the route turning right at j, which only the right lane does
    (``tests/data/sumo_turn_four``): from the left lane three changes are needed, from the
    second two. The lane-end judge knew only the outer lane of three ("no lane lies on the other
    side"): in the second lane, beside a lane on each side, the change right into a lane that
    ends was refused and no keep was; a driver that keeps its lane whenever the shield lets it ran
    out of lane at j (from the left lane after one change). Now the backend counts the changes
    from each lane beside to the nearest lane that continues beyond it (``getBestLanes``), a
    change toward it passes the lane-end check, and the last chance comes one ``lane_keep_s``
    earlier per change: the driver changes right as often as needed near j and completes its
    route."""
    env = _turn_right_at_j(make_env, depart_lane, net="sumo_turn_four")
    changed = _changes_right_keeping_when_allowed(env)
    left_m = [snapshot.lanes_ahead[1].distance_m for snapshot in changed]
    assert len(left_m) == changes
    assert left_m[-1] > 0.0 and left_m == sorted(left_m, reverse=True)
    # near j, at its last chance (at the speed limit: 13.89 m a period), not a period before
    assert 2.0 + changes * 13.89 < left_m[0] < 2.0 + (1 + changes) * 13.89


def test_two_changes_out_of_an_inner_lane_of_four_never_go_into_an_unsafe_gap():
    """The judge of the test above from a snapshot: the second lane of four ends in 20 m at
    10 m/s, the lanes on both sides end too, and the one beyond the right lane continues
    (``changes_beyond`` 1). With the right lane free only the change right passes; with a car
    beside the ego there, the change fails its gap check and the keeps stay refused, so the
    fallback brakes (never a change into the gap)."""
    from drive_rl.config import ObservationConfig, SafetyConfig
    from drive_rl.env.safety import safe_mask
    from drive_rl.types import LaneAhead, TrafficSnapshot, VehicleState

    config = SafetyConfig(shield=True, lane_end_m=200.0)
    lanes = (
        LaneAhead(True, False, 20.0),
        LaneAhead(True, False, 20.0),
        LaneAhead(True, False, 20.0, 1),
    )

    def mask(*others: VehicleState) -> set[Maneuver]:
        snapshot = TrafficSnapshot(
            0.0,
            VehicleState("ego", 0.0, 0.0, 0.0, 10.0, lane_index=1),
            others,
            tuple(Maneuver),
            lane_count=4,
            target_speed_mps=10.0,
            lanes_ahead=lanes,
        )
        found = safe_mask(snapshot, config, ObservationConfig())
        return {Maneuver(i) for i in np.flatnonzero(found)}

    assert mask() == {Maneuver.LANE_RIGHT}
    beside = VehicleState("car", 1.0, -ObservationConfig().lane_width_m, 0.0, 10.0, lane_index=2)
    assert mask(beside) == {Maneuver.SLOWER}


def test_a_lane_change_asked_for_inside_a_junction_before_a_sidewalk_happens(make_env):
    """Two roads with a sidewalk as SUMO's lane 0 and two car lanes, through a wide junction
    (``tests/data/sumo_sidewalk_junction``); the ego in the left car lane asks for LANE_RIGHT
    once inside the junction. The junction's car lanes are its 0 and 1 (no connection leads to
    the sidewalk), the next edge's 1 and 2: the backend asked SUMO for the next edge's index,
    which inside the junction named the ego's own lane, and the change never came (on SUMO's own
    OpenStreetMap import, 59 of 61 changes asked for inside a junction). Now it asks for the
    junction's lane beside the ego: the change happens, and the ego leaves the junction in the
    right car lane."""
    ls = _libsumo()
    env = make_env(str(DATA / "sumo_sidewalk_junction"))
    _obs, info = env.reset(seed=0)
    asked = None
    terminated = truncated = False
    while not (terminated or truncated):
        in_junction = ls.vehicle.getLaneID(EGO_ID).startswith(":")
        action = int(Maneuver.LANE_RIGHT) if in_junction and asked is None else IDLE
        if action != IDLE:
            assert Maneuver.LANE_RIGHT in info["snapshot"].available
        _obs, _r, terminated, truncated, info = env.step(action)
        if action != IDLE:
            asked = info["snapshot"].lane_changed
            assert ls.vehicle.getLaneID(EGO_ID) == ":j_0_0"  # the junction's right car lane
    assert asked is True
    assert info["outcome"] == "route_completed" and info["snapshot"].ego.lane_index == 1
