"""DrivingEnv on the real highway-env: gymnasium's checker, determinism, spaces, maneuvers."""

from __future__ import annotations

import warnings

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import drive_rl  # noqa: F401  (registers drive_rl/Driving-v0)
from drive_rl.env.driving_env import DrivingEnv
from drive_rl.traffic.scenario import load_scenario, scenario_paths
from drive_rl.types import Maneuver

HIGHWAY_SCENARIOS = [
    name
    for name in scenario_paths()
    if load_scenario(name).backend == "highway" and name != "highway-dense"
]


@pytest.fixture
def env():
    env = gym.make("drive_rl/Driving-v0", scenario="highway")
    yield env
    env.close()


@pytest.mark.parametrize("name", HIGHWAY_SCENARIOS)
def test_check_env_passes_with_warnings_as_errors(name: str) -> None:
    env = DrivingEnv(name)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        check_env(env, skip_render_check=True)
    env.close()


def rollout(env: gym.Env, seed: int, steps: int = 50) -> list:
    """50 decisions with a seeded random policy, resetting (unseeded) when an episode ends."""
    actions = np.random.default_rng(seed)
    obs, info = env.reset(seed=seed)
    trace = [(obs, info)]
    for _ in range(steps):
        obs, reward, terminated, truncated, info = env.step(int(actions.integers(5)))
        trace.append((obs, reward, terminated, truncated, info))
        if terminated or truncated:
            obs, info = env.reset()
            trace.append((obs, info))
    return trace


def assert_same(a: object, b: object) -> None:
    if isinstance(a, np.ndarray):
        np.testing.assert_array_equal(a, b)
    elif isinstance(a, dict):
        assert isinstance(b, dict) and a.keys() == b.keys()
        for key in a:
            assert_same(a[key], b[key])
    elif isinstance(a, tuple):
        assert isinstance(b, tuple) and len(a) == len(b)
        for x, y in zip(a, b, strict=False):
            assert_same(x, y)
    else:
        assert a == b


def test_same_seed_gives_identical_rollouts(env: gym.Env) -> None:
    first = rollout(env, seed=3)
    again = rollout(env, seed=3)
    assert len(first) == len(again)
    for a, b in zip(first, again, strict=False):
        assert_same(a, b)


def test_other_seed_differs(env: gym.Env) -> None:
    a = rollout(env, seed=3, steps=5)
    b = rollout(env, seed=4, steps=5)
    assert not np.array_equal(a[0][0], b[0][0])


def test_separate_envs_with_one_seed_agree() -> None:
    a, b = (gym.make("drive_rl/Driving-v0", scenario="highway") for _ in range(2))
    for x, y in zip(rollout(a, seed=9, steps=10), rollout(b, seed=9, steps=10), strict=False):
        assert_same(x, y)


@pytest.mark.parametrize("name", HIGHWAY_SCENARIOS)
def test_observation_stays_in_space_for_whole_episodes(name: str) -> None:
    env = gym.make("drive_rl/Driving-v0", scenario=name)
    env.action_space.seed(0)
    for episode in range(2):
        obs, info = env.reset(seed=episode)
        done = False
        while not done:
            assert env.observation_space.contains(obs)
            assert np.all(np.isfinite(obs))
            obs, reward, terminated, truncated, info = env.step(env.action_space.sample())
            assert set(info["rewards"]) == {
                "collision",
                "high_speed",
                "right_lane",
                "lane_change",
                "progress",
                "infraction",
                "overspeed",
                "short_headway",
                "discomfort",
                "standing",
            }
            assert np.isfinite(reward)
            done = terminated or truncated
        assert env.observation_space.contains(obs)
    env.close()


def _reset_in_lane(env: gym.Env, lane: int) -> dict:
    for seed in range(50):
        _, info = env.reset(seed=seed)
        if info["lane_index"] == lane:
            return info
    raise AssertionError(f"no seed put the ego in lane {lane}")


def test_lane_left_and_right_move_one_lane_in_a_decision_period(env: gym.Env) -> None:
    info = _reset_in_lane(env, 1)
    _, _, _, _, info = env.step(Maneuver.LANE_LEFT)
    assert info["lane_index"] == 0
    assert info["lane_changed"]
    # World frame is right-handed: lane 0 (leftmost) has the largest y.
    info = _reset_in_lane(env, 1)
    y_before = info["snapshot"].ego.y_m
    _, _, _, _, info = env.step(Maneuver.LANE_RIGHT)
    assert info["lane_index"] == 2
    assert info["snapshot"].ego.y_m < y_before


def test_faster_raises_speed_and_slower_lowers_it(env: gym.Env) -> None:
    info = _reset_in_lane(env, 0)
    speed = info["speed_mps"]
    _, _, _, _, info = env.step(Maneuver.FASTER)
    assert info["speed_mps"] > speed
    assert info["snapshot"].target_speed_mps > speed
    faster = info["speed_mps"]
    env.step(Maneuver.SLOWER)
    _, _, _, _, info = env.step(Maneuver.SLOWER)
    assert info["speed_mps"] < faster


def test_unavailable_maneuvers_are_masked(env: gym.Env) -> None:
    info = _reset_in_lane(env, 0)
    mask = info["action_mask"]
    assert mask.dtype == bool and mask.shape == (5,)
    assert not mask[Maneuver.LANE_LEFT] and mask[Maneuver.LANE_RIGHT] and mask[Maneuver.IDLE]
    info = _reset_in_lane(env, 2)
    assert not info["action_mask"][Maneuver.LANE_RIGHT] and info["action_mask"][Maneuver.LANE_LEFT]
    # At the top target speed (30 m/s) FASTER is unavailable.
    for _ in range(3):
        _, _, terminated, _, info = env.step(Maneuver.FASTER)
        if terminated:
            pytest.skip("crashed before reaching the top speed")
    assert not info["action_mask"][Maneuver.FASTER]


def test_reward_matches_highway_env_rule(env: gym.Env) -> None:
    """Same terms and normalisation as highway-env, so returns compare with its literature."""
    env.reset(seed=0)
    _, reward, _, _, info = env.step(Maneuver.IDLE)
    terms = info["rewards"]
    expected = (
        0.4 * terms["high_speed"] + 0.1 * terms["right_lane"] - 1.0 * terms["collision"] + 1.0
    ) / 1.5
    assert reward == pytest.approx(expected)


def test_rule_driver_lets_idm_mobil_drive() -> None:
    env = gym.make("drive_rl/Driving-v0", scenario="highway", ego_driver="simulator")
    _, info = env.reset(seed=1)
    assert info["action_mask"].tolist() == [False, True, False, False, False]
    speeds = []
    for _ in range(10):
        # The maneuver is ignored: IDM + MOBIL drive the ego.
        _, _, terminated, _, info = env.step(Maneuver.LANE_LEFT)
        speeds.append(info["speed_mps"])
        if terminated:
            break
    assert not info["crashed"]
    assert env.unwrapped.road().lanes


def test_road_geometry_is_lane_polylines(env: gym.Env) -> None:
    env.reset(seed=0)
    road = env.unwrapped.road()
    assert len(road.lanes) == 3
    assert all(len(lane.points_m) >= 2 for lane in road.lanes)


def test_lane_slots_hold_leader_and_follower_of_each_lane() -> None:
    from drive_rl.config import ObservationConfig
    from drive_rl.env.observation import EGO_FEATURES, VEHICLE_FEATURES, observe
    from drive_rl.types import TrafficSnapshot, VehicleState

    config = ObservationConfig(vehicles=2)
    ego = VehicleState("ego", 0.0, 0.0, 0.0, 25.0, lane_index=1)
    others = (
        VehicleState("leader", 30.0, 0.2, 0.0, 20.0, lane_index=1),  # own lane, 5 m/s slower
        VehicleState("far", 60.0, 0.0, 0.0, 20.0, lane_index=1),  # behind the leader: not seen
        VehicleState("left", -20.0, 4.0, 0.0, 30.0, lane_index=0),  # left lane, coming up
        VehicleState("beyond", 150.0, -4.0, 0.0, 30.0, lane_index=2),  # right lane, out of range
    )
    snapshot = TrafficSnapshot(0.0, ego, others, (Maneuver.IDLE,), lane_count=3)
    slots = observe(snapshot, config)[EGO_FEATURES + VEHICLE_FEATURES * 2 :][:24].reshape(6, 4)
    free = [0.0, 1.0, 0.0, 0.0]
    np.testing.assert_allclose(slots[0], free)  # left, ahead
    np.testing.assert_allclose(slots[1], [1.0, 15.0 / 100.0, 5.0 / 40.0, 5.0 / 15.0], rtol=1e-6)
    np.testing.assert_allclose(slots[2], [1.0, 25.0 / 100.0, -5.0 / 40.0, 5.0 / 25.0], rtol=1e-6)
    np.testing.assert_allclose(slots[3], free)  # own lane, behind
    np.testing.assert_allclose(slots[4], free)  # right lane, ahead: 150 m is beyond range_m
    np.testing.assert_allclose(slots[5], free)
    bare = {"route_lanes": False, "traffic_signal": False, "junction": False, "speed_limit": False}
    without = ObservationConfig(vehicles=2, lane_slots=False, **bare)
    assert observe(snapshot, without).shape == (EGO_FEATURES + VEHICLE_FEATURES * 2,)


@pytest.mark.parametrize("name", ["highway", "highway-dense"])
def test_vectorised_neighbour_search_returns_what_highway_env_returns(name: str) -> None:
    """The backend's numpy ``neighbour_vehicles`` against highway-env's own loop: the same
    leader and follower for every vehicle in every lane, at every decision of a rollout."""
    env = DrivingEnv(name)
    rng = np.random.default_rng(0)
    _, info = env.reset(seed=3)
    compared = 0
    for _ in range(6 if name == "highway-dense" else 15):
        road = env.backend._core.road
        ours = road.neighbour_vehicles
        theirs = type(road).neighbour_vehicles.__get__(road)
        assert not hasattr(ours, "__self__")  # the backend's function, not highway-env's method
        for vehicle in road.vehicles:
            start, end, _ = vehicle.lane_index
            for index in range(len(road.network.graph[start][end])):
                lane = (start, end, index)
                assert ours(vehicle, lane) == theirs(vehicle, lane)
                compared += 1
        action = rng.choice(np.flatnonzero(info["action_mask"]))
        _, _, terminated, truncated, info = env.step(action)
        if terminated or truncated:
            _, info = env.reset(seed=4)
    env.close()
    assert compared > 100


@pytest.mark.parametrize(
    "name, driver",
    [
        ("highway", "policy"),
        pytest.param("highway-dense", "policy", marks=pytest.mark.slow),  # 13 s
        pytest.param("highway", "simulator", marks=pytest.mark.slow),  # 7 s
        ("merge", "policy"),
        ("roundabout", "policy"),
    ],
)
def test_speedups_keep_every_vehicle_bit_identical(monkeypatch, name: str, driver: str) -> None:
    """The backend's speed-ups (numpy neighbour search, remembered lane coordinates, inlined
    closest-lane search, scalar np.clip in the controllers) against highway-env as it is: every
    vehicle's position, heading, speed, lanes and crash flag after every decision of whole
    episodes, compared as float64, on each highway-env scenario (merge and roundabout have curved
    lanes, where the lane search stays highway-env's), for the policy's ego and for the ``rule``
    baseline's ego."""
    import drive_rl.traffic.highway as highway
    from drive_rl.traffic.highway import HighwayBackend

    scenario = load_scenario(name)
    episodes = 2 if name == "highway-dense" else 6

    def states() -> list:
        backend = HighwayBackend(scenario, ego_driver=driver)
        rng = np.random.default_rng(7)
        out = []
        for seed in range(episodes):
            snapshot = backend.reset(seed=seed)
            for _ in range(30):
                snapshot = backend.step(Maneuver(int(rng.integers(len(Maneuver)))))
                vehicles = backend._core.road.vehicles
                out.append(
                    [(*v.position, v.heading, v.speed, v.lane_index, v.crashed) for v in vehicles]
                )
                out.append([v.target_lane_index for v in vehicles])
                if snapshot.crashed:
                    break
        backend.close()
        return out

    fast = states()
    monkeypatch.setattr(highway, "speed_up", lambda road: None)
    plain = states()
    assert len(fast) == len(plain) > 50
    assert fast == plain


def test_speedups_touch_only_their_own_road() -> None:
    """A raw highway-env env in the same process keeps highway-env's own methods."""
    env = DrivingEnv("highway")
    env.reset(seed=0)
    ours = env.unwrapped.backend._core.road
    raw = gym.make("highway-fast-v0").unwrapped
    raw.reset(seed=0)
    assert "neighbour_vehicles" in vars(ours) and "act" in vars(ours.vehicles[1])
    assert "get_closest_lane_index" in vars(ours.network)
    assert "neighbour_vehicles" not in vars(raw.road)
    assert "get_closest_lane_index" not in vars(raw.road.network)
    assert all("act" not in vars(v) for v in raw.road.vehicles)
    env.close()
    raw.close()


def _two_segment_network() -> object:
    """Three straight lanes from "a" to "b", three more from "b" to "c", tilted by 0.3 rad (so
    the coordinates are rounded floats), as highway-env builds them."""
    from highway_env.road.road import RoadNetwork

    net = RoadNetwork.straight_road_network(3, length=100.0, angle=0.3, nodes_str=("a", "b"))
    return RoadNetwork.straight_road_network(
        3, start=100.0, length=100.0, angle=0.3, nodes_str=("b", "c"), net=net
    )


def test_float_frame_keeps_idm_traffic_bit_identical_on_a_tilted_road() -> None:
    """The frame in Python floats (highway_speedups) against highway-env's numpy: IDM and MOBIL
    traffic on tilted lanes (so every np.dot rounds), close enough to change lanes, collide
    and cross onto the next road; every vehicle's state after every frame, as float64."""
    from highway_env.road.road import Road
    from highway_env.vehicle.behavior import IDMVehicle

    from drive_rl.traffic.highway_speedups import _floats_match_numpy, speed_up

    def states(fast: bool) -> list:
        road = Road(_two_segment_network(), np_random=np.random.default_rng(0))
        for i in range(9):
            lane = road.network.get_lane(("a", "b", i % 3))
            position = lane.position(9.0 * i + 40.0, 0.3 * (i % 2))
            speed = 18.0 + 1.5 * (i % 4)
            road.vehicles.append(IDMVehicle(road, position, lane.heading + 0.02 * (i % 3), speed))
        lane = road.network.get_lane(("a", "b", 2))
        for s_m, speed in ((20.0, 30.0), (26.0, 2.0)):  # too close to brake: a crash
            road.vehicles.append(IDMVehicle(road, lane.position(s_m, 0.0), lane.heading, speed))
        if fast:
            speed_up(road)
            installed = all("step" in vars(v) and "act" in vars(v) for v in road.vehicles)
            assert installed == _floats_match_numpy()
        out = []
        for _ in range(100):
            road.act()
            road.step(1 / 15)
            out.append(
                [
                    (*v.position, v.heading, v.speed, v.lane_index, v.target_lane_index, v.crashed)
                    for v in road.vehicles
                ]
            )
        assert any(v.crashed for v in road.vehicles)
        assert any(v.lane_index[0] == "b" for v in road.vehicles)
        return out

    assert states(fast=True) == states(fast=False)


def _lane_search_cases(network: object) -> list:
    """Positions and headings for the closest-lane search: random ones (on the lanes, beside
    them, before and beyond their ends, any heading), points exactly between two lanes and
    exactly at a lane's ends (ties), and headings at the edges of ``wrap_to_pi``."""
    rng = np.random.default_rng(0)
    lanes = [lane for ends in network.graph.values() for row in ends.values() for lane in row]
    cases = []
    for _ in range(2000):
        lane = lanes[rng.integers(len(lanes))]
        s = rng.uniform(-60.0, lane.length + 60.0)
        r = rng.uniform(-8.0, 8.0)
        cases.append((lane.position(s, r), float(rng.uniform(-7.0, 7.0))))
    for lane in lanes:
        for s in (-30.0, 0.0, lane.length / 2, lane.length, lane.length + 30.0):
            for r in (-lane.width / 2, 0.0, lane.width / 2):  # ±width/2: halfway to a neighbour
                for heading in (0.0, -0.0, lane.heading_at(s), np.pi, -np.pi, 3 * np.pi, 1e9):
                    cases.append((lane.position(s, r), heading))
    cases += [(lanes[0].position(5.0, 0.0), np.float64(0.25)), (lanes[1].start, 1)]
    return cases


def _highway_network() -> object:
    env = DrivingEnv("highway")
    env.reset(seed=0)
    network = env.backend._core.road.network
    env.close()
    return network


@pytest.mark.parametrize("make", [_highway_network, _two_segment_network])
def test_inlined_closest_lane_search_returns_what_highway_env_returns(make) -> None:
    """The inlined ``get_closest_lane_index`` against highway-env's own (a distance per lane,
    ``np.argmin``): the same lane for every position and heading, ties included (the first of
    equal distances), and highway-env's answer where its distances are NaN."""
    from highway_env.road.road import Road, RoadNetwork

    from drive_rl.traffic.highway_speedups import speed_up

    network = make()
    if "get_closest_lane_index" not in vars(network):  # the network built here
        speed_up(Road(network))
    ours = vars(network)["get_closest_lane_index"]
    theirs = RoadNetwork.get_closest_lane_index.__get__(network)
    cases = _lane_search_cases(network)
    cases += [(np.array([np.nan, 1.0]), 0.5), (np.array([3.0, 1.0]), np.nan), (cases[0][0], None)]
    ties = 0
    for position, heading in cases:
        assert ours(position, heading) == theirs(position, heading), (position, heading)
        if heading is not None:
            distances = [
                lane.distance_with_heading(position, heading)
                for ends in network.graph.values()
                for row in ends.values()
                for lane in row
            ]
            ties += distances.count(min(distances)) > 1
    assert ties > 20  # the exact ties were ties, and were broken as np.argmin breaks them


def test_inlined_closest_lane_search_only_on_straight_lanes() -> None:
    """A network with a curved lane (``SineLane`` is a subclass of ``StraightLane``) keeps
    highway-env's search, and a curved lane added after the install sends it there too."""
    from highway_env.road.lane import CircularLane, SineLane, StraightLane
    from highway_env.road.road import Road

    from drive_rl.traffic.highway_speedups import speed_up

    curved = _two_segment_network()
    curved.add_lane("c", "d", SineLane([200.0, 0.0], [300.0, 0.0], 2.0, 0.1, 0.0))
    speed_up(Road(curved))
    assert "get_closest_lane_index" not in vars(curved)
    for name in ("merge", "roundabout"):
        env = DrivingEnv(name)
        env.reset(seed=0)
        assert "get_closest_lane_index" not in vars(env.backend._core.road.network)
        env.close()

    network = _two_segment_network()
    speed_up(Road(network))
    search = vars(network)["get_closest_lane_index"]
    position = np.array([250.0, 30.0])
    network.add_lane("c", "d", StraightLane([200.0, 30.0], [300.0, 30.0]))
    assert search(position, 0.0) == ("c", "d", 0)  # the graph is read at every call
    # np.argmin's NaN rule: the first NaN wins, here the horizontal lane's (inf * -0.0 in its
    # lateral coordinate) after the tilted lanes' infinite distances
    with np.errstate(invalid="ignore"):
        assert search(np.array([np.inf, 30.0]), 0.0) == ("c", "d", 0)
    network.add_lane("c", "e", CircularLane([250.0, 60.0], 30.0, np.pi / 2, np.pi))
    plain = type(network).get_closest_lane_index
    cases = _lane_search_cases(network)[:300]
    assert [search(p, h) for p, h in cases] == [plain(network, p, h) for p, h in cases]


def test_speedups_install_once() -> None:
    """A second ``speed_up`` on the same road (or network) wraps nothing twice."""
    from drive_rl.traffic.highway_speedups import speed_up

    env = DrivingEnv("highway")
    env.reset(seed=0)
    road = env.backend._core.road
    lane = road.network.graph["0"]["1"][0]
    before = (
        road.neighbour_vehicles,
        road.step,
        road.network.get_closest_lane_index,
        lane.local_coordinates,
    )
    speed_up(road)
    after = (
        road.neighbour_vehicles,
        road.step,
        road.network.get_closest_lane_index,
        lane.local_coordinates,
    )
    assert all(a is b for a, b in zip(before, after, strict=True))
    env.close()
