"""The SUMO backend against real libsumo and real SUMO files.

libsumo has one simulation per process, so every test closes its env before the next one starts
(the ``sumo_env`` fixture); the "second live env" test shows what happens otherwise.
"""

from __future__ import annotations

import math
import re
import warnings
from pathlib import Path

import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

from drive_rl.config import Scenario
from drive_rl.env.driving_env import DrivingEnv
from drive_rl.types import Maneuver

DATA = Path(__file__).resolve().parent / "data"
SHIPPED = ("sumo-highway", "sumo-onramp", "sumo-workzone")


@pytest.fixture(autouse=True)
def _cache_in_tmp(tmp_path_factory, monkeypatch):
    """netconvert output and generated flows go to a throwaway cache, never the user's."""
    monkeypatch.setenv("DRIVE_RL_CACHE", str(tmp_path_factory.getbasetemp() / "drive-rl-cache"))


@pytest.fixture
def sumo_env():
    """Make SUMO DrivingEnvs; each one is closed at the end of the test."""
    made: list[DrivingEnv] = []

    def make(scenario: str | Path | Scenario, **kwargs) -> DrivingEnv:
        env = DrivingEnv(scenario if isinstance(scenario, Scenario) else str(scenario), **kwargs)
        made.append(env)
        return env

    yield make
    for env in made:
        env.close()


def _rollout(env: DrivingEnv, seed: int, actions: list[int]) -> list[tuple]:
    obs, info = env.reset(seed=seed)
    trace = [(obs.tobytes(), info["lane_index"], info["speed_mps"])]
    for action in actions:
        obs, reward, terminated, truncated, info = env.step(action)
        trace.append(
            (
                obs.tobytes(),
                reward,
                terminated,
                truncated,
                info["lane_index"],
                info["speed_mps"],
                info["crashed"],
            )
        )
        if terminated or truncated:
            break
    return trace


@pytest.mark.parametrize("name", SHIPPED)
def test_check_env_passes_with_warnings_as_errors(name, sumo_env):
    env = sumo_env(name)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        check_env(env, skip_render_check=True)


def test_same_seed_gives_the_same_rollout(sumo_env):
    actions = [3, 0, 1, 2, 4, 1, 0, 3, 1, 1, 2, 1]
    env = sumo_env("sumo-highway")
    first = _rollout(env, 7, actions)
    again = _rollout(env, 7, actions)  # libsumo's load() with the same seed
    env.close()
    env = sumo_env("sumo-highway")
    fresh = _rollout(env, 7, actions)  # a fresh start() after close()
    other = _rollout(env, 8, actions)
    assert first == again == fresh
    assert other != first


def test_lane_change_changes_lane_index_within_the_period(sumo_env):
    env = sumo_env(_crash_road(routes=()))  # an empty 2-lane road: nothing to collide with
    _obs, info = env.reset(seed=1)
    assert (info["lane_index"], info["snapshot"].lane_count) == (1, 2)  # the right lane
    assert list(np.flatnonzero(info["action_mask"])) == [0, 1, 3, 4]  # no lane to the right
    _obs, _r, terminated, _t, info = env.step(int(Maneuver.LANE_LEFT))
    assert not terminated and info["lane_changed"]
    assert info["lane_index"] == 0  # lane 0 is the leftmost
    assert not info["action_mask"][Maneuver.LANE_LEFT]
    _obs, _r, terminated, _t, info = env.step(int(Maneuver.LANE_RIGHT))
    assert not terminated and info["lane_changed"] and info["lane_index"] == 1
    _obs, _r, _te, _tr, info = env.step(int(Maneuver.IDLE))
    assert not info["lane_changed"] and info["lane_index"] == 1


def test_lane_change_in_dense_traffic(sumo_env):
    env = sumo_env("sumo-highway")
    _obs, info = env.reset(seed=1)
    assert info["snapshot"].lane_count == 3
    side = Maneuver.LANE_LEFT if info["action_mask"][Maneuver.LANE_LEFT] else Maneuver.LANE_RIGHT
    before = info["lane_index"]
    _obs, _r, _terminated, _t, info = env.step(int(side))
    # The change happens even where it is unsafe (then the ego may crash: the policy's doing).
    assert info["lane_index"] == before + (-1 if side == Maneuver.LANE_LEFT else 1)
    assert info["lane_changed"]


def test_snapshot_conventions(sumo_env):
    env = sumo_env("sumo-highway")
    _obs, info = env.reset(seed=3)
    for _ in range(5):
        _obs, _r, _te, _tr, info = env.step(int(Maneuver.IDLE))
    snapshot = info["snapshot"]
    ego = snapshot.ego
    assert abs(ego.heading_rad) < 0.05 and abs(snapshot.lane_heading_rad) < 1e-6  # along +x
    assert snapshot.others, "a dense highway has neighbours"
    # Lane 0 is the leftmost: with x forward, left is +y.
    by_lane: dict[int, list[float]] = {}
    for other in snapshot.others:
        assert math.hypot(other.x_m - ego.x_m, other.y_m - ego.y_m) <= 150.0 + 1e-6
        by_lane.setdefault(other.lane_index, []).append(other.y_m)
    ys = [np.mean(by_lane[k]) for k in sorted(by_lane)]
    assert ys == sorted(ys, reverse=True)
    mask = info["action_mask"]
    assert mask[Maneuver.LANE_LEFT] == (ego.lane_index > 0)
    assert mask[Maneuver.LANE_RIGHT] == (ego.lane_index < 2)
    assert snapshot.distance_m > 0.0 and snapshot.time_s == pytest.approx(5.0)


def test_target_speeds_step_and_mask_at_the_ends(sumo_env):
    env = sumo_env("sumo-highway")
    _obs, info = env.reset(seed=2)
    assert info["snapshot"].target_speed_mps == 25.0
    _obs, _r, _te, _tr, info = env.step(int(Maneuver.FASTER))
    assert info["snapshot"].target_speed_mps == 30.0
    assert not info["action_mask"][Maneuver.FASTER]
    _obs, _r, _te, _tr, info = env.step(int(Maneuver.SLOWER))
    _obs, _r, _te, _tr, info = env.step(int(Maneuver.SLOWER))
    assert info["snapshot"].target_speed_mps == 20.0
    assert info["action_mask"][Maneuver.SLOWER]  # can_stop: a target of 0 below the others
    _obs, _r, _te, _tr, info = env.step(int(Maneuver.SLOWER))
    assert info["snapshot"].target_speed_mps == 0.0
    assert not info["action_mask"][Maneuver.SLOWER]


def test_forced_rear_end_collision_ends_with_crashed(sumo_env):
    env = sumo_env(DATA / "sumo_crash")
    _obs, info = env.reset(seed=0)
    for _ in range(30):
        _obs, _reward, terminated, truncated, info = env.step(int(Maneuver.IDLE))
        if terminated or truncated:
            break
    snapshot = info["snapshot"]
    assert terminated and info["crashed"]
    assert "collision with blocker" in snapshot.events
    assert "teleported" not in snapshot.events
    assert info["rewards"]["collision"] == 1.0
    # The ego ran into the blocker at 300 m: it did not get teleported past it.
    assert snapshot.distance_m < 300.0
    assert snapshot.time_s < 13.0


def test_unfinished_lane_drop_is_reported_before_and_at_its_end(sumo_env):
    env = sumo_env("sumo-workzone")  # the ego starts in the lane that ends
    _obs, info = env.reset(seed=0)
    own = info["snapshot"].lanes_ahead[1]
    assert own.present and not own.continues and 0 < own.distance_m < 1000
    assert info["snapshot"].lanes_ahead[0].continues  # the lane to the left goes on
    distances = [own.distance_m]
    for _ in range(60):
        _obs, _r, terminated, truncated, info = env.step(int(Maneuver.IDLE))
        if terminated or truncated:
            break
        distances.append(info["snapshot"].lanes_ahead[1].distance_m)
    assert terminated and info["outcome"] == "lane_ended" and not info["crashed"]
    assert not info["success"] and "lane_ended" in info["infractions"]
    assert "lane_ended" in info["snapshot"].events
    assert distances == sorted(distances, reverse=True) and distances[-1] < 30.0
    # SUMO stops a vehicle at a lane's end whatever its speed: that is an emergency brake.
    assert info["emergency_brake"] and info["speed_mps"] < 1.0


def test_simulator_driver_ignores_maneuvers(sumo_env):
    env = sumo_env("sumo-onramp", ego_driver="simulator")
    _obs, info = env.reset(seed=0)
    assert list(np.flatnonzero(info["action_mask"])) == [Maneuver.IDLE]
    lanes_seen = set()
    for _ in range(40):
        _obs, _r, terminated, truncated, info = env.step(int(Maneuver.LANE_LEFT))
        lanes_seen.add((info["snapshot"].lane_count, info["lane_index"]))
        if terminated or truncated:
            break
    # SUMO's own lane-change model merges from the ramp; nothing ends the episode early.
    assert truncated and not info["crashed"] and not info["off_road"]
    assert info["distance_m"] > 500.0


def test_road_geometry_is_read_with_sumolib(sumo_env):
    env = sumo_env("sumo-onramp")
    env.reset(seed=0)
    road = env.road()
    ids = {lane.lane_id for lane in road.lanes}
    assert {"ramp_0", "acceleration_0", "acceleration_2", "main_out_1"} <= ids
    curve = next(lane for lane in road.lanes if lane.lane_id == "main_out_0")
    assert len(curve.points_m) > 2 and curve.width_m > 2.0


def test_a_second_live_sumo_env_in_one_process_is_an_error(sumo_env):
    first = sumo_env("sumo-highway")
    first.reset(seed=0)
    second = sumo_env("sumo-onramp")  # constructing starts nothing (AsyncVectorEnv does this)
    with pytest.raises(RuntimeError, match="already live in this process"):
        second.reset(seed=0)
    _obs, _r, _te, _tr, info = first.step(int(Maneuver.IDLE))  # the first one is untouched
    assert info["time_s"] == pytest.approx(1.0)
    first.close()
    _obs, info = second.reset(seed=0)
    assert info["snapshot"].lane_count == 1  # the on-ramp's own simulation now


def test_sumocfg_output_options_are_dropped(sumo_env, tmp_path):
    env = sumo_env(DATA / "sumo_outputs")
    env.reset(seed=0)
    for _ in range(3):
        env.step(int(Maneuver.IDLE))
    env.close()
    assert not (DATA.parent / "leaked-tripinfo.xml").exists()
    assert not (DATA.parent / "leaked.log").exists()
    assert not Path("/tmp/drive-rl-leaked-fcd.xml").exists()


def test_scaffolded_scenario_checks_and_runs_an_episode(cli, tmp_path, sumo_env):
    cache = {"DRIVE_RL_CACHE": str(tmp_path / "cache")}
    made = cli(
        "scenario",
        "new",
        "my-road",
        "--dir",
        str(tmp_path),
        "--lanes",
        "2",
        "--length-m",
        "1500",
        "--traffic-vph-per-lane",
        "900",
        env=cache,
    )
    assert made.returncode == 0, made.stderr
    folder = tmp_path / "my-road"
    checked = cli("scenario", "check", str(folder), env=cache)
    assert checked.returncode == 0, checked.stderr
    assert checked.stdout.startswith("ok: my-road")
    env = sumo_env(folder)
    _obs, info = env.reset(seed=0)
    assert info["snapshot"].lane_count == 2
    steps = 0
    terminated = truncated = False
    while not (terminated or truncated):
        action = int(Maneuver.SLOWER) if info["action_mask"][Maneuver.SLOWER] else 1
        _obs, _r, terminated, truncated, info = env.step(action)
        steps += 1
    assert steps == env.scenario.episode.max_decisions or terminated
    assert sorted(p.name for p in folder.iterdir()) == [
        "road.edg.xml",
        "road.nod.xml",
        "scenario.toml",
    ]


def _crash_road(**sumo_changes):
    """The crash fixture's road, changed (no blocker, other speeds, extra SUMO options)."""
    import dataclasses

    from drive_rl.config import EpisodeConfig
    from drive_rl.traffic.scenario import load_scenario

    scenario = load_scenario(DATA / "sumo_crash")
    assert scenario.sumo is not None
    return dataclasses.replace(
        scenario,
        episode=EpisodeConfig(duration_s=60.0),
        sumo=dataclasses.replace(scenario.sumo, **sumo_changes),
    )


def _drive(env: DrivingEnv, maneuver: Maneuver, limit: int = 60) -> dict:
    env.reset(seed=0)
    for _ in range(limit):
        _obs, _r, terminated, truncated, info = env.step(int(maneuver))
        if terminated or truncated:
            return {"terminated": terminated, **info}
    raise AssertionError("the episode did not end")


def test_reaching_the_route_end_is_route_finished(sumo_env):
    env = sumo_env(_crash_road(routes=()))  # the empty 1 km road
    info = _drive(env, Maneuver.FASTER)
    assert info["terminated"] and info["route_finished"]
    assert not info["crashed"] and not info["off_road"]
    assert info["snapshot"].events == ("arrived",)
    assert 950.0 < info["distance_m"] <= 1000.0


def test_an_ego_teleport_is_off_road_never_progress(sumo_env):
    # The ego stops (target speed 0) and SUMO's jam teleport takes it after 3 s.
    env = sumo_env(
        _crash_road(
            routes=(), target_speeds_mps=(0.0, 25.0), extra_args=("--time-to-teleport", "3")
        )
    )
    info = _drive(env, Maneuver.SLOWER)
    assert info["terminated"] and info["off_road"] and not info["route_finished"]
    assert info["snapshot"].events == ("teleported",)
    assert info["distance_m"] < 100.0


def test_an_ego_removed_from_outside_is_off_road(sumo_env):
    import libsumo

    from drive_rl.traffic.sumo_files import EGO_ID

    env = sumo_env(_crash_road(routes=()))
    env.reset(seed=0)
    env.step(int(Maneuver.IDLE))
    libsumo.vehicle.remove(EGO_ID)
    _obs, _r, terminated, _t, info = env.step(int(Maneuver.IDLE))
    assert terminated and info["off_road"] and not info["route_finished"]
    assert info["snapshot"].events == ("removed",)


def _make_highway_env() -> DrivingEnv:
    return DrivingEnv("sumo-highway")


def test_parallel_sumo_envs_live_in_worker_processes(sumo_env):
    import gymnasium as gym

    # A live env in this process (say, an evaluation env) does not stop forked workers, and
    # their copies of it do not touch its simulation.
    here = sumo_env("sumo-onramp")
    here.reset(seed=0)
    envs = gym.vector.AsyncVectorEnv([_make_highway_env, _make_highway_env], context="fork")
    try:
        obs, _infos = envs.reset(seed=[1, 2])
        assert obs.shape == (2, envs.single_observation_space.shape[0])
        assert not np.array_equal(obs[0], obs[1])  # two simulations, two seeds
        for _ in range(3):
            obs, _r, _te, _tr, _infos = envs.step(np.array([1, 1]))
        assert np.all(np.isfinite(obs))
    finally:
        envs.close()
    _obs, _r, _te, _tr, info = here.step(int(Maneuver.IDLE))
    assert info["time_s"] == pytest.approx(1.0)
    assert info["snapshot"].lane_count == 1  # still the on-ramp, not a worker's highway


def test_a_file_broken_after_the_check_gives_sumos_message_at_reset(sumo_env, tmp_path):
    import shutil

    from drive_rl.errors import ScenarioError

    folder = tmp_path / "crash"
    shutil.copytree(DATA / "sumo_crash", folder)
    env = sumo_env(folder)
    env.reset(seed=0)
    (folder / "blocker.rou.xml").write_text("<routes><vehicle id='x' depart='soon'/></routes>")
    with pytest.raises(ScenarioError, match="Invalid departure time for vehicle 'x'"):
        env.reset(seed=1)  # libsumo itself says only "Process Error"
    other = sumo_env(DATA / "sumo_crash")  # the process is free again
    _obs, info = other.reset(seed=0)
    assert info["time_s"] == 0.0


@pytest.mark.parametrize("name", SHIPPED)
def test_no_sentinel_reaches_the_snapshot_or_observation(name, sumo_env):
    env = sumo_env(name)
    rng = np.random.default_rng(0)
    obs, info = env.reset(seed=4)
    for _ in range(80):
        assert np.all(np.isfinite(obs)) and np.all(np.abs(obs) <= 1.0)
        snapshot = info["snapshot"]
        for vehicle in (snapshot.ego, *snapshot.others):
            values = (
                vehicle.x_m,
                vehicle.y_m,
                vehicle.heading_rad,
                vehicle.speed_mps,
                vehicle.length_m,
                vehicle.width_m,
                vehicle.acceleration_mps2,
            )
            assert all(math.isfinite(v) and abs(v) < 1e6 for v in values), vehicle
            assert vehicle.lane_index >= 0
        assert 0 <= snapshot.ego.lane_index < snapshot.lane_count
        action = rng.choice(np.flatnonzero(info["action_mask"]))
        obs, _r, terminated, truncated, info = env.step(int(action))
        if terminated or truncated:
            obs, info = env.reset()


_ADDED_SINCE = {"lowest_speed_mps": 0.0, "ego_lane_offset_m": 0.0}
"""Snapshot fields added after the digests were recorded, and the value a SUMO backend gives
them: at that value a field says nothing the recorded episodes lacked, so it is left out of
the repr hashed (any other value changes the digest)."""


_READ_SINCE = re.compile(r", route_leader=(?:None|RouteLeader\([^)]*\))")
"""A snapshot field added since that the backend fills where it reads it (the leader along the
route's lanes, for the shield), left out of the repr hashed whatever it holds: what the shield
made of it shows in every later snapshot, hashed all the same."""


_LANE_ADDED_SINCE = ", changes_beyond=0)"
"""A ``LaneAhead`` field added since, at the value that says nothing the recorded episodes lacked
(no lane beyond a lane beside is known to continue): left out of every lane's repr hashed; any
other value is hashed (the recorded episodes meet none)."""


_SIGNAL_READ_SINCE = re.compile(r", green_in_s=[^,)]*")
"""A ``SignalAhead`` field added since (until the ego's link shows green, along the program),
read from the same program as ``red_in_s``: left out of the repr hashed whatever it holds; what
a policy made of it (``signal_countdown = "link"``) shows in every later snapshot."""


def _as_recorded(snapshot) -> str:
    """The snapshot's repr as it was when the digests were recorded (floats to the last bit)."""
    text = repr(snapshot).replace(_LANE_ADDED_SINCE, ")")
    for name, value in _ADDED_SINCE.items():
        text = text.replace(f", {name}={value!r}", "", 1)
    return _SIGNAL_READ_SINCE.sub("", _READ_SINCE.sub("", text, count=1), count=1)


def _episode_digest(env: DrivingEnv, seed: int, decisions: int) -> str:
    """sha256 of every snapshot (its repr: floats to the last bit), reward and observation of
    ``decisions`` seeded random picks, episodes reset as they end."""
    import hashlib

    digest = hashlib.sha256()
    rng = np.random.default_rng(seed)
    obs, info = env.reset(seed=seed)
    digest.update(_as_recorded(info["snapshot"]).encode() + obs.tobytes())
    for _ in range(decisions):
        obs, reward, terminated, truncated, info = env.step(int(rng.integers(0, 5)))
        parts = [_as_recorded(info["snapshot"]), *map(repr, (reward, terminated, truncated))]
        digest.update(f"({', '.join(parts)})".encode())  # as the tuple's repr was
        digest.update(obs.tobytes())
        if terminated or truncated:
            obs, info = env.reset()
            digest.update(_as_recorded(info["snapshot"]).encode() + obs.tobytes())
    return digest.hexdigest()[:16]


# Recorded on main before the backend read SUMO through subscriptions (eclipse-sumo 1.28,
# this machine): a faster backend must drive the very same episodes.
_DIGESTS = {
    "sumo-arterial": "8baef31ba9b807f4",
    "sumo-grid": "f412963a7caa3835",
    "sumo-highway": "386af5e1471c99f8",
}


_RECORDED_ACCEL_MPS2 = 2.6
"""The ego's ``max_accel_mps2`` when the digests were recorded: ``sumo-arterial`` and
``sumo-grid`` have accelerated within the driving score's comfort bound since (2.39), so the
digest drives them at the recorded value, a guard of the backend, not of the scenario's value."""
_RECORDED_COUNTDOWN = "next_switch"
"""The observation's ``signal_countdown`` when the digests were recorded."""
_RECORDED_ROAD_RANGE_M = 200.0
"""The observation's ``road_range_m`` when the digests were recorded (the city scenarios read
50 m since issue 27's H90 retraining)."""


@pytest.mark.parametrize("name", sorted(_DIGESTS))
def test_episodes_are_the_recorded_ones_bit_for_bit(name, sumo_env):
    from dataclasses import replace

    from drive_rl.traffic.checks import validate_scenario

    scenario = validate_scenario(name)
    assert scenario.sumo is not None
    if scenario.sumo.max_accel_mps2 != _RECORDED_ACCEL_MPS2:
        sumo = replace(scenario.sumo, max_accel_mps2=_RECORDED_ACCEL_MPS2)
        scenario = replace(scenario, sumo=sumo)
    # the observation's countdown and road range as recorded (the program's next switch and 200 m;
    # the ego link's and 50 m on the city scenarios since issue 27's retrainings): a guard of the
    # backend, as the accel above
    observation = replace(
        scenario.observation,
        signal_countdown=_RECORDED_COUNTDOWN,
        road_range_m=_RECORDED_ROAD_RANGE_M,
    )
    scenario = replace(scenario, observation=observation)
    assert _episode_digest(sumo_env(scenario), 3, 120) == _DIGESTS[name]


_URBAN = ("sumo-arterial", "sumo-grid", "sumo-generated-teacher", "sumo-generated-grid")


@pytest.mark.parametrize("name", [*_URBAN, "sumo-generated-urban"])
def test_the_urban_ego_accelerates_within_the_scores_comfort_bound(name):
    """A full acceleration is not a discomfort the score charges: the controller of every urban
    scenario pulls away at most at the score's bound (nuPlan's 2.40 m/s^2), for every policy."""
    from drive_rl.env.score import DEFAULT_SCORE
    from drive_rl.traffic.scenario import load_scenario

    sumo = load_scenario(name).sumo
    assert sumo is not None
    assert sumo.max_accel_mps2 <= DEFAULT_SCORE.max_accel_mps2, name


@pytest.mark.parametrize("name", ["sumo-arterial", "sumo-grid"])
def test_pulling_away_is_comfortable_on_the_reported_networks(name, sumo_env):
    """Real libsumo: FASTER to the top target and SLOWER to a stop, twice: every decision's
    acceleration within the score's upper bound (with 2.6 m/s^2, a third of them were not)."""
    from drive_rl.env.score import DEFAULT_SCORE

    env = sumo_env(name)
    env.reset(seed=3)
    accelerations = []
    for k in range(24):
        maneuver = Maneuver.FASTER if k % 12 < 6 else Maneuver.SLOWER
        _obs, _r, terminated, truncated, info = env.step(int(maneuver))
        accelerations.append(info["snapshot"].ego.acceleration_mps2)
        assert not (terminated or truncated)
    assert max(accelerations) > 2.0  # it did pull away at full acceleration
    assert max(accelerations) <= DEFAULT_SCORE.max_accel_mps2


_KILLED_WORKER = """
import sys, time
from drive_rl.env.driving_env import DrivingEnv
env = DrivingEnv(sys.argv[1])
env.reset(seed=0)  # saves its warm-up in a folder of its own
print(env.backend._state_dir, flush=True)
time.sleep(60)
"""


def test_a_killed_workers_saved_warmups_go_with_the_next_backend(sumo_env, tmp_path, monkeypatch):
    """A SUMO worker killed with SIGKILL never closes its backend: its folder of saved warm-ups
    names its pid, and the next backend to make one removes it (not a live process's, not one
    of the older name without a pid)."""
    import os
    import signal
    import subprocess
    import sys
    import tempfile

    scenario = str(DATA / "sumo_lanechange")
    env = {**os.environ, "TMPDIR": str(tmp_path)}
    worker = subprocess.Popen(
        [sys.executable, "-c", _KILLED_WORKER, scenario], stdout=subprocess.PIPE, text=True, env=env
    )
    assert worker.stdout is not None
    killed = Path(worker.stdout.readline().strip())
    os.kill(worker.pid, signal.SIGKILL)
    worker.wait()
    assert killed.parent == tmp_path and killed.name.startswith(f"drive-rl-warmups-{worker.pid}-")
    assert any(killed.iterdir())
    live = tmp_path / f"drive-rl-warmups-{os.getpid()}-keep"
    legacy = tmp_path / "drive-rl-warmups-k3x9q2ab"
    for folder in (live, legacy):
        folder.mkdir()
    monkeypatch.setattr(tempfile, "tempdir", str(tmp_path))
    backend = sumo_env(scenario)
    backend.reset(seed=0)
    own = Path(backend.backend._state_dir)
    assert not killed.exists() and live.is_dir() and legacy.is_dir()
    assert own.parent == tmp_path and own.name.startswith(f"drive-rl-warmups-{os.getpid()}-")
    backend.close()
    assert not own.exists()
