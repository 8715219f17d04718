"""``[observation] slot_frame``: the lane slots measured in the ego's heading frame (``"ego"``,
the default) or in its lane's frame (``"lane"``), on real highway-env and real libsumo."""

from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import Any

import numpy as np
from conftest import (
    check_refuses_observation_line,
    eval_refused_with_observation,
    place_in_the_trap,
)

from drive_rl.env.observation import lane_neighbours, observe
from drive_rl.traffic.scenario import load_scenario

_WIDTH_M, _RANGE_M = 4.0, 100.0
_LEFT_LEADER, _OWN_LEADER, _RIGHT_LEADER = 0, 2, 4  # lane_neighbours' slots


def _mid_lane_change(
    frame: str, *, heading_rad: float = 0.034, left_m: float = 1.5, ahead_m: float = 70.0
) -> Any:
    """Real highway-env (highway-teacher's road, ``slot_frame = frame``): the ego in the middle
    lane at 100 m, ``left_m`` to the left of its centre line and heading ``heading_rad`` to the
    left (a lane change to the left under way: highway-env turns the ego by 0.034 rad), a 15 m/s
    leader ``ahead_m`` ahead on the centre line of the ego's lane. The snapshot."""
    from drive_rl.traffic.highway import HighwayBackend

    scenario = load_scenario("highway-teacher")
    scenario = dataclasses.replace(
        scenario, observation=dataclasses.replace(scenario.observation, slot_frame=frame)
    )
    backend = HighwayBackend(scenario)
    try:
        backend.reset(seed=0)
        place_in_the_trap(backend, lambda car: [car(1, 100.0 + ahead_m, 15.0)])
        ego, lane = backend._core.vehicle, backend._core.road.network.get_lane(("0", "1", 1))
        ego.lane_index = ego.target_lane_index = ("0", "1", 1)
        # highway-env's y and heading grow to the right: left is negative there
        ego.lane, ego.position, ego.heading = lane, lane.position(100.0, -left_m), -heading_rad
        return backend._snapshot(lane_changed=False)
    finally:
        backend.close()


def test_the_backend_reads_the_ego_lane_offset_only_for_the_lane_frame() -> None:
    lane = _mid_lane_change("lane")
    assert lane.ego_lane_offset_m == 1.5  # to the left, our sign
    assert abs(lane.lane_heading_rad) < 1e-12 and lane.ego.heading_rad == 0.034
    assert _mid_lane_change("ego").ego_lane_offset_m == 0.0


def test_a_leader_far_ahead_stays_in_the_own_lane_slot_during_a_lane_change() -> None:
    """The defect: in the ego's heading frame the leader 70 m ahead sits 70 sin(0.034) + 1.5 =
    3.9 m to the right, in the right lane's slot, and the ego's own lane reads free."""
    ego = lane_neighbours(_mid_lane_change("ego"), _WIDTH_M, _RANGE_M, "ego")
    assert ego[_OWN_LEADER] is None and ego[_RIGHT_LEADER] is not None
    lane = lane_neighbours(_mid_lane_change("lane"), _WIDTH_M, _RANGE_M, "lane")
    assert lane[_RIGHT_LEADER] is None and lane[_LEFT_LEADER] is None
    leader = lane[_OWN_LEADER]
    assert leader is not None
    assert abs(leader.gap_m - 65.0) < 1e-9 and leader.forward_mps == 15.0  # 5 m long cars
    # without the offset the heading alone (2.4 m) already moves it; without either nothing does
    alone = lane_neighbours(_mid_lane_change("ego", left_m=0.0), _WIDTH_M, _RANGE_M, "ego")
    assert alone[_OWN_LEADER] is None and alone[_RIGHT_LEADER] is not None
    straight = _mid_lane_change("lane", heading_rad=0.0, left_m=0.0)
    assert lane_neighbours(straight, _WIDTH_M, _RANGE_M, "ego") == lane_neighbours(
        straight, _WIDTH_M, _RANGE_M, "lane"
    )


def test_the_observation_and_the_trap_inputs_read_the_leader_in_the_lane_frame() -> None:
    base = load_scenario("highway-teacher").observation
    for frame, own_present, trapped in (("ego", 0.0, 0.0), ("lane", 1.0, 5.0 / 40.0)):
        config = dataclasses.replace(base, slot_frame=frame, trap_inputs=True)
        obs = observe(_mid_lane_change(frame), config)
        slots = obs[5 + 7 * config.vehicles :][: 6 * 4]
        assert slots[_OWN_LEADER * 4] == own_present, frame
        assert obs[-4] == np.float32(trapped), frame  # 5 m/s below the lowest target speed


def test_the_shield_and_the_command_read_the_same_slots() -> None:
    """The trap judge (``trap_horizon_s``) sees the slow leader ahead only in the lane frame,
    and a continuous command's limit brakes for it only there (20 m ahead: 0.7 + 1.5 m to the
    right in the ego's frame, still the right lane's slot)."""
    from drive_rl.config import ActionConfig
    from drive_rl.env.command import acceleration_limit
    from drive_rl.env.safety import safe_mask

    scenario = load_scenario("highway-teacher")
    safety = dataclasses.replace(scenario.safety, trap_horizon_s=20.0)
    masks = {}
    for frame in ("ego", "lane"):
        config = dataclasses.replace(scenario.observation, slot_frame=frame)
        snapshot = _mid_lane_change(frame)
        masks[frame] = safe_mask(snapshot, safety, config).tolist()
        near = _mid_lane_change(frame, ahead_m=20.0)
        limit = acceleration_limit(near, safety, config, ActionConfig(), 1.0)
        assert (limit == ActionConfig().max_accel_mps2) == (frame == "ego"), (frame, limit)
    # the gap closes at 5 m/s from 65 m within 20 s: leave while a lane is open (both are)
    assert masks["lane"] == [True, False, True, False, False]
    assert masks["ego"] == [True, True, True, True, False]  # the own lane free: stay, speed up


def test_a_bad_slot_frame_is_refused_in_one_line(tmp_path: Path) -> None:
    err = check_refuses_observation_line(tmp_path, 'slot_frame = "road"')
    assert "observation.slot_frame: 'road' is not one of ego, lane" in err, err


def test_eval_refuses_a_scenario_that_differs_in_slot_frame(
    trained_run: tuple[Path, Path], tmp_path: Path
) -> None:
    """The checkpoint trained in the ego frame (the default), a scenario in the lane frame:
    refused in one line naming the key (the observation check compares every key)."""
    err = eval_refused_with_observation(trained_run, tmp_path, 'slot_frame = "lane"')
    assert f"observation.slot_frame: 'lane' here, 'ego' in {trained_run[0]}" in err, err


def test_a_car_turning_ahead_on_sumo_reads_as_the_leader_in_the_lane_frame() -> None:
    """Real libsumo (``sumo_turn_leader``): a slow car ahead turns left at the junction, as the
    ego's route does, and the ego drives the fastest maneuver the shield lets through. SUMO's
    lane changes are instantaneous, so the ego's lateral offset reads 0 and on a straight edge
    both frames agree (3 s before, the ego still on its edge and the car 15 m ahead well into
    the turn, both put it 2.1 m to the left: the route leader covers that one); in the junction
    the ego's heading is 0.19 rad off its internal lane's and the ego frame puts the car 3.3 m
    to the left, in the left lane's slot, the lane frame on the own lane's centre line."""
    from drive_rl.env.driving_env import DrivingEnv
    from drive_rl.types import Maneuver

    scenario = load_scenario(Path(__file__).parent / "data" / "sumo_turn_leader")
    observation = dataclasses.replace(scenario.observation, slot_frame="lane")
    env = DrivingEnv(dataclasses.replace(scenario, observation=observation))
    width_m, range_m = observation.lane_width_m, observation.range_m
    beside_in_ego_frame = own_in_lane_frame = 0
    try:
        _obs, info = env.reset(seed=0)
        done = False
        while not done:
            snapshot = info["snapshot"]
            assert snapshot.ego_lane_offset_m == 0.0
            ego = lane_neighbours(snapshot, width_m, range_m, "ego")
            lane = lane_neighbours(snapshot, width_m, range_m, "lane")
            if ego[_OWN_LEADER] is None and ego[_LEFT_LEADER] is not None:
                beside_in_ego_frame += 1
                own_in_lane_frame += lane[_OWN_LEADER] is not None and lane[_LEFT_LEADER] is None
            mask = info["action_mask"]
            action = next(a for a in (Maneuver.FASTER, Maneuver.IDLE, Maneuver.SLOWER) if mask[a])
            _obs, _r, terminated, truncated, info = env.step(int(action))
            done = terminated or truncated
    finally:
        env.close()
    assert info["outcome"] == "route_completed"
    assert (beside_in_ego_frame, own_in_lane_frame) == (2, 1)


def test_the_frames_cos_and_sin_are_numpys() -> None:
    """The ego frame and the reward take numpy's cos and sin of Python floats without numpy's
    call (``ego_frame.cos``, ``ego_frame.sin``: numpy's float64 cos and sin are the C
    library's, as ``math``'s are); should a numpy build compute its own, this says so before
    an episode changes. Infinities give NaN, as numpy's do."""
    import math

    from drive_rl.env import ego_frame

    rng = np.random.default_rng(0)
    xs = np.concatenate(
        [
            rng.uniform(-10.0, 10.0, 20_000),  # headings, differences of headings
            rng.normal(0.0, 0.05, 20_000),  # small relative headings
            [0.0, -0.0, math.pi, -math.pi, math.pi / 2, 1e-300, 1e6],
        ]
    )
    values = xs.tolist()
    assert [ego_frame.cos(x) for x in values] == np.cos(xs).tolist()
    assert [ego_frame.sin(x) for x in values] == np.sin(xs).tolist()
    for odd in (math.inf, -math.inf, math.nan):
        assert math.isnan(ego_frame.cos(odd)) and math.isnan(ego_frame.sin(odd))
