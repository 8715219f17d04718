"""The safety shield: which maneuvers pass, what replaces a failing one, on the real highway-env."""

from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from conftest import main_cli, place_in_the_trap

from drive_rl.config import ObservationConfig, SafetyConfig
from drive_rl.env.safety import fallback, safe_mask
from drive_rl.errors import ScenarioError
from drive_rl.traffic.scenario import load_scenario
from drive_rl.types import Maneuver, TrafficSnapshot, VehicleState

ALL = tuple(Maneuver)
SAFETY = SafetyConfig(shield=True, min_gap_m=5.0, ttc_s=3.0, headway_s=1.0)
OBSERVATION = ObservationConfig()
DATA = Path(__file__).resolve().parent / "data"


def snapshot(*others: VehicleState, speed: float = 25.0, available=ALL) -> TrafficSnapshot:
    ego = VehicleState("ego", 0.0, 0.0, 0.0, speed, lane_index=1)
    return TrafficSnapshot(0.0, ego, tuple(others), tuple(available), lane_count=3)


def passing(s: TrafficSnapshot, config: SafetyConfig = SAFETY) -> set[Maneuver]:
    return {Maneuver(int(i)) for i in np.flatnonzero(safe_mask(s, config, OBSERVATION))}


def test_free_road_passes_every_available_maneuver() -> None:
    assert passing(snapshot()) == set(ALL)
    no_left = tuple(m for m in ALL if m != Maneuver.LANE_LEFT)
    assert passing(snapshot(available=no_left)) == set(no_left)


def test_close_leader_leaves_only_braking_and_free_lanes() -> None:
    # 20 m bumper to bumper at 25 m/s: headway 0.8 s < 1 s, so IDLE and FASTER fail.
    leader = VehicleState("lead", 25.0, 0.0, 0.0, 25.0, lane_index=1)
    assert passing(snapshot(leader)) == {Maneuver.SLOWER, Maneuver.LANE_LEFT, Maneuver.LANE_RIGHT}
    # 40 m ahead but closing at 15 m/s: TTC 2.7 s < 3 s.
    slow = VehicleState("slow", 45.0, 0.0, 0.0, 10.0, lane_index=1)
    assert Maneuver.IDLE not in passing(snapshot(slow))
    # The same leader pulling away at the same distance passes.
    fast = VehicleState("fast", 45.0, 0.0, 0.0, 35.0, lane_index=1)
    assert passing(snapshot(fast)) == set(ALL)


def test_lane_change_needs_room_ahead_and_behind_in_the_target_lane() -> None:
    alongside_left = VehicleState("beside", -1.0, 4.0, 0.0, 25.0, lane_index=0)
    assert passing(snapshot(alongside_left)) == set(ALL) - {Maneuver.LANE_LEFT}
    # Right lane: a follower 30 m back coming up 12 m/s faster (TTC 2.1 s) blocks the change.
    coming_up = VehicleState("rear", -35.0, -4.0, 0.0, 37.0, lane_index=2)
    assert passing(snapshot(coming_up)) == set(ALL) - {Maneuver.LANE_RIGHT}
    # The same follower at our speed, 30 m back, leaves room.
    steady = VehicleState("rear", -35.0, -4.0, 0.0, 25.0, lane_index=2)
    assert passing(snapshot(steady)) == set(ALL)
    # Two lanes to the right, alongside: only a judge watching the lane beyond refuses.
    beyond = VehicleState("beyond", 3.0, -8.0, 0.0, 25.0, lane_index=3)
    watching = dataclasses.replace(SAFETY, watch_lane_beyond=True)
    assert passing(snapshot(beyond)) == set(ALL)
    assert passing(snapshot(beyond), watching) == set(ALL) - {Maneuver.LANE_RIGHT}
    assert passing(snapshot(beyond._replace(x_m=60.0)), watching) == set(ALL)


def test_nothing_passing_keeps_the_longitudinal_fallback() -> None:
    blocked = (
        VehicleState("lead", 8.0, 0.0, 0.0, 20.0, lane_index=1),
        VehicleState("left", 0.5, 4.0, 0.0, 25.0, lane_index=0),
        VehicleState("right", -0.5, -4.0, 0.0, 25.0, lane_index=2),
    )
    assert passing(snapshot(*blocked)) == {Maneuver.SLOWER}
    # At the lowest target speed SLOWER is not available: IDLE stays, never an empty mask.
    low = tuple(m for m in ALL if m != Maneuver.SLOWER)
    assert passing(snapshot(*blocked, available=low)) == {Maneuver.IDLE}
    mask = np.zeros(5, bool)
    mask[[Maneuver.LANE_RIGHT, Maneuver.IDLE]] = True
    assert fallback(mask) == Maneuver.IDLE


def test_the_slow_leader_trap_leaves_only_the_open_lane() -> None:
    """At the lowest target speed (20 m/s) behind a 17 m/s leader 25 m ahead: the old judge
    passes keeping the lane until nothing else is left; with ``trap_horizon_s`` (the gap closes
    in 7.7 s at 20 m/s) only the open lane passes, and a lane holding such a leader is none; an
    ego still faster meets it sooner."""
    lead = VehicleState("lead", 30.0, 0.0, 0.0, 17.0, lane_index=1)
    trapped = dataclasses.replace(snapshot(lead, speed=20.0), lowest_speed_mps=20.0)
    assert passing(trapped) == set(ALL)
    horizon = dataclasses.replace(SAFETY, trap_horizon_s=10.0)
    assert passing(trapped, horizon) == {Maneuver.LANE_LEFT, Maneuver.LANE_RIGHT}
    left_slow = VehicleState("left", 40.0, 4.0, 0.0, 16.0, lane_index=0)
    both = dataclasses.replace(trapped, others=(lead, left_slow))
    assert passing(both, horizon) == {Maneuver.LANE_RIGHT}
    # Nothing open (a car alongside each side): the checks as before; far or no faster: none.
    beside = (VehicleState("l", 0.5, 4.0, 0.0, 20.0, 0), VehicleState("r", 0.5, -4.0, 0.0, 20.0, 2))
    boxed = dataclasses.replace(trapped, others=(lead, *beside))
    assert passing(boxed, horizon) == passing(boxed) == set(ALL) - {0, 2}
    far = dataclasses.replace(trapped, others=(lead._replace(x_m=40.0),))
    assert passing(far, horizon) == set(ALL)
    # Still at 30 m/s, 60 m behind it (4.6 s at 30 m/s; 20 s at 20 m/s): already the trap.
    approach = lead._replace(x_m=65.0)
    fast = dataclasses.replace(trapped, ego=trapped.ego._replace(speed_mps=30.0))
    fast = dataclasses.replace(fast, others=(approach,))
    assert passing(fast, horizon) == {Maneuver.LANE_LEFT, Maneuver.LANE_RIGHT}
    assert passing(dataclasses.replace(trapped, lowest_speed_mps=0.0), horizon) == set(ALL)


def _drive_into_the_trap(trap_horizon_s: float) -> tuple[bool, list[Maneuver]]:
    """Real highway-env (highway-teacher's road and judge): the ego at its lowest target speed
    (20 m/s) in the right lane, a 17 m/s leader 30 m ahead, the middle lane open now but a
    column at 23 m/s coming up in it from 30 m back. A driver keeping to the judge (IDLE where
    it passes, else the shield's fallback) for 20 decisions: crashed, and its picks."""
    from drive_rl.traffic.highway import HighwayBackend

    scenario = load_scenario("highway-teacher")
    safety = dataclasses.replace(scenario.safety, trap_horizon_s=trap_horizon_s)
    backend = HighwayBackend(scenario)
    try:
        backend.reset(seed=0)
        place_in_the_trap(
            backend,
            lambda car: [car(2, 135.0, 17.0), *(car(1, 70.0 - 12.0 * k, 23.0) for k in range(8))],
        )
        return _keep_to_the_judge(backend, safety, scenario.observation, [Maneuver.IDLE] * 20)
    finally:
        backend.close()


def _keep_to_the_judge(
    backend: Any, safety: SafetyConfig, observation: ObservationConfig, wishes: list[Maneuver]
) -> tuple[bool, list[Maneuver]]:
    """Drive a scene placed on a real backend: at each decision the wished maneuver where the
    judge passes it, else the shield's fallback, until a collision. Crashed, and the picks."""
    snapshot, picks = backend._snapshot(lane_changed=False), []
    for wished in wishes:
        mask = safe_mask(snapshot, safety, observation)
        picks.append(wished if mask[wished] else fallback(mask))
        snapshot = backend.step(picks[-1])
        if snapshot.crashed:
            break
    return snapshot.crashed, picks


def test_the_trap_judge_leaves_the_lane_before_it_closes_on_highway_env() -> None:
    before, picks = _drive_into_the_trap(0.0)
    assert before and set(picks) == {Maneuver.IDLE}  # the old judge passes IDLE into the crash
    after, picks = _drive_into_the_trap(10.0)
    assert not after and picks[0] == Maneuver.LANE_LEFT and len(picks) == 20


def _change_lanes_beside_a_merging_car(watch_lane_beyond: bool) -> tuple[bool, list[Maneuver]]:
    """Real highway-env (highway-teacher's road and judge): the ego at 30 m/s in the left lane,
    the middle lane free; in the right lane a car 12 m ahead at 17 m/s changing into the middle
    lane now (the weave the trap inputs' held-out collisions showed). The driver asks for
    LANE_RIGHT where the judge passes it, then IDLE where it passes, else the shield's fallback,
    for 6 decisions: crashed, and its picks."""
    from drive_rl.traffic.highway import HighwayBackend

    scenario = load_scenario("highway-teacher")
    safety = dataclasses.replace(scenario.safety, watch_lane_beyond=watch_lane_beyond)
    backend = HighwayBackend(scenario)
    try:
        backend.reset(seed=0)

        def merging(car):  # conftest.place_in_the_trap's car(lane, s_m, speed)
            other = car(2, 112.0, 17.0)
            other.target_lane_index = ("0", "1", 1)
            return [other]

        place_in_the_trap(backend, merging)
        ego, left = backend._core.vehicle, backend._core.road.network.get_lane(("0", "1", 0))
        ego.lane_index = ego.target_lane_index = ("0", "1", 0)
        ego.lane, ego.position = left, left.position(100.0, 0.0)
        ego.speed, ego.speed_index, ego.target_speed = 30.0, 2, float(ego.target_speeds[2])
        wishes = [Maneuver.LANE_RIGHT] + [Maneuver.IDLE] * 5
        return _keep_to_the_judge(backend, safety, scenario.observation, wishes)
    finally:
        backend.close()


def test_a_lane_change_watches_the_lane_beyond_for_a_car_changing_into_it_on_highway_env() -> None:
    before, picks = _change_lanes_beside_a_merging_car(False)
    assert before and picks == [Maneuver.LANE_RIGHT]  # the old judge passes it into the crash
    after, picks = _change_lanes_beside_a_merging_car(True)
    assert not after and Maneuver.LANE_RIGHT not in picks and len(picks) == 6


def test_shield_replaces_what_an_unmasked_policy_picks_on_highway_env() -> None:
    """Always FASTER, ignoring the mask: the shield brakes instead where FASTER fails, the info
    says what was carried out, and the episode's metrics count the overrides."""
    from drive_rl.env.driving_env import DrivingEnv
    from drive_rl.env.metrics import EpisodeMetrics

    env = DrivingEnv("highway-shielded")
    overrides, total = 0, 0
    for seed in range(3):
        _, info = env.reset(seed=seed)
        metrics = EpisodeMetrics(1.0)
        for _ in range(30):
            offered = info["action_mask"]
            assert not (offered & ~info["snapshot"].action_mask()).any()  # only narrows
            _, reward, terminated, truncated, info = env.step(Maneuver.FASTER)
            metrics.add(reward, info, terminated=terminated, truncated=truncated)
            if offered[Maneuver.FASTER]:
                assert info["maneuver"] == Maneuver.FASTER and not info["shield_intervened"]
            else:
                assert info["maneuver"] == int(fallback(offered)) and info["shield_intervened"]
                overrides += 1
            if terminated or truncated:
                break
        total += int(metrics.summary()["shield_interventions"])
    env.close()
    assert overrides > 0 and total == overrides


def test_an_intervening_shield_offers_everything_and_charges_for_what_it_replaces() -> None:
    """``mask = false``: the offered mask is the simulator's; a pick the masking shield would
    have left out is replaced all the same, and its reward is the fallback's minus the penalty
    (the same seed played with the masking shield gives the unpenalised reward)."""
    from drive_rl.env.driving_env import DrivingEnv

    masking, intervening = DrivingEnv("highway-shielded"), DrivingEnv("highway-intervene")
    assert not intervening.scenario.safety.mask
    penalty = intervening.scenario.safety.intervention_penalty
    assert penalty > 0
    charged = 0
    for seed in range(3):
        _, safe_info = masking.reset(seed=seed)
        _, info = intervening.reset(seed=seed)
        for _ in range(30):
            assert info["action_mask"].tolist() == info["snapshot"].action_mask().tolist()
            _, safe_reward, safe_end, safe_cut, safe_info = masking.step(Maneuver.FASTER)
            _, reward, terminated, truncated, info = intervening.step(Maneuver.FASTER)
            assert info["maneuver"] == safe_info["maneuver"]  # the same maneuver carried out
            # what it judged unsafe reaches the learner: available and outside the safe mask
            unsafe = info["action_mask"] & ~safe_info["action_mask"]
            assert info["unsafe_mask"].tolist() == safe_info["unsafe_mask"].tolist()
            assert info["unsafe_mask"].tolist() == unsafe.tolist()
            assert info["shield_intervened"] == safe_info["shield_intervened"]
            expected = safe_reward - penalty if info["shield_intervened"] else safe_reward
            assert reward == expected
            charged += info["shield_intervened"]
            assert (terminated, truncated) == (safe_end, safe_cut)
            if terminated or truncated:
                break
    masking.close()
    intervening.close()
    assert charged > 0


def test_intervening_scenario_is_the_shielded_one_without_the_mask() -> None:
    shielded, intervening = load_scenario("highway-shielded"), load_scenario("highway-intervene")
    same = ("episode", "observation", "reward", "highway")
    assert all(getattr(shielded, f) == getattr(intervening, f) for f in same)
    unmasked = dataclasses.replace(shielded.safety, mask=False, intervention_penalty=3.0)
    assert intervening.safety == unmasked


def test_loose_scenario_is_the_shielded_one_with_looser_thresholds() -> None:
    shielded, loose = load_scenario("highway-shielded"), load_scenario("highway-shielded-loose")
    same = ("episode", "observation", "reward", "highway")
    assert all(getattr(shielded, f) == getattr(loose, f) for f in same)
    assert loose.safety == dataclasses.replace(shielded.safety, ttc_s=2.0, headway_s=0.5)


def test_judging_scenario_is_the_default_one_with_the_shields_checks() -> None:
    plain, shielded = load_scenario("highway"), load_scenario("highway-shielded")
    judged = load_scenario("highway-judged")
    same = ("episode", "observation", "reward", "highway")
    assert all(getattr(plain, f) == getattr(judged, f) for f in same)
    assert judged.safety == dataclasses.replace(shielded.safety, intervene=False)


def test_a_judging_shield_changes_nothing_and_reports_what_fails_its_checks() -> None:
    """highway-judged drives exactly as plain highway (same observations, rewards, masks and
    ends for the same seed and picks, unsafe ones carried out), and every step reports the
    available maneuvers that fail highway-shielded's checks on that step's snapshot."""
    from drive_rl.env.driving_env import DrivingEnv

    plain, judged = DrivingEnv("highway"), DrivingEnv("highway-judged")
    safety = load_scenario("highway-shielded").safety
    rng = np.random.default_rng(0)
    unsafe_steps = carried_out_unsafe = 0
    for seed in (0, 1):
        obs, info = plain.reset(seed=seed)
        judged_obs, judged_info = judged.reset(seed=seed)
        for _ in range(30):
            assert np.array_equal(obs, judged_obs)
            snapshot = judged_info["snapshot"]
            expected = snapshot.action_mask() & ~safe_mask(
                snapshot, safety, judged.scenario.observation
            )
            assert judged_info["unsafe_mask"].tolist() == expected.tolist()
            assert judged_info["action_mask"].tolist() == info["action_mask"].tolist()
            unsafe_steps += bool(expected.any())
            # mostly FASTER, so that it tailgates and the checks fail
            pick = Maneuver.FASTER if rng.random() < 0.7 else Maneuver(int(rng.integers(5)))
            carried_out_unsafe += bool(expected[pick])
            obs, reward, terminated, truncated, info = plain.step(pick)
            judged_obs, judged_reward, judged_end, judged_cut, judged_info = judged.step(pick)
            assert judged_reward == reward and (judged_end, judged_cut) == (terminated, truncated)
            assert judged_info["maneuver"] == info["maneuver"]
            assert not judged_info["shield_intervened"]
            assert judged_info["unsafe_pick"] == bool(expected[pick])
            if terminated or truncated:
                break
    plain.close()
    judged.close()
    assert unsafe_steps > 0 and carried_out_unsafe > 0


def test_shield_off_changes_nothing() -> None:
    from drive_rl.env.driving_env import DrivingEnv

    plain = DrivingEnv("highway")
    _, info = plain.reset(seed=0)
    for _ in range(10):
        _, _, terminated, truncated, info = plain.step(Maneuver.LANE_LEFT)
        assert info["maneuver"] == Maneuver.LANE_LEFT and not info["shield_intervened"]
        assert info["action_mask"].tolist() == info["snapshot"].action_mask().tolist()
        assert "unsafe_mask" not in info
        if terminated or truncated:
            break
    plain.close()


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ("[safety]\nshield = 1\n", "safety.shield: expected true or false"),
        ("[safety]\nttc_s = -1.0\n", "safety.ttc_s: -1.0 is out of range"),
        ("[safety]\nheadway = 1.0\n", "headway"),
        ('[safety]\nyield_green = "go"\n', "safety.yield_green: 'go' is not one of stop, give_way"),
        ('[safety]\nyield_green = "give_way"\n', "needs the junction check"),
    ],
)
def test_bad_safety_keys_name_file_and_key(tmp_path: Path, text: str, message: str) -> None:
    path = tmp_path / "s.toml"
    path.write_text('name = "s"\nbackend = "highway"\n' + text)
    with pytest.raises(ScenarioError) as error:
        load_scenario(path)
    assert str(path) in str(error.value) and message in str(error.value)


def test_shielded_scenario_is_the_default_one_plus_the_shield() -> None:
    plain, shielded = load_scenario("highway"), load_scenario("highway-shielded")
    assert shielded.safety.shield and not plain.safety.shield
    same = ("episode", "observation", "reward", "highway")
    assert all(getattr(plain, f) == getattr(shielded, f) for f in same)
    assert dataclasses.replace(shielded.safety, shield=False) == SafetyConfig()


def test_eval_cli_reports_shield_overrides(tmp_path: Path) -> None:
    """IDLE ignores the shield's mask: eval counts the overrides and shows the row."""
    import json

    out = tmp_path / "eval.json"
    result = main_cli(
        "eval",
        "--scenario",
        "highway-shielded",
        "--policy",
        "idle",
        "--episodes",
        "2",
        "--json",
        str(out),
    )
    assert result.returncode == 0, result.stderr
    metrics = json.loads(out.read_text())["policies"]["idle"]["metrics"]
    assert metrics["shield_interventions"]["mean"] > 0
    assert "shield overrides / ep" in result.stdout
    # with a masking shield an unmasked policy's unsafe picks are exactly the overrides
    assert metrics["unsafe_picks"] == metrics["shield_interventions"]
    assert "(shield on, on highway-shielded)" in result.stdout
    # --shield off: the same scenario and seeds without it; the table says so
    off = main_cli(
        "eval", "--scenario", "highway-shielded", "--policy", "idle", "--episodes", "2",
        "--shield", "off", "--json", str(tmp_path / "off.json"),
    )  # fmt: skip
    assert off.returncode == 0, off.stderr
    assert "(shield off, on highway-shielded)" in off.stdout
    report = json.loads((tmp_path / "off.json").read_text())
    assert report["shield"] == "off" and "shield overrides" not in off.stdout


def test_eval_cli_counts_unsafe_picks_where_the_shield_only_judges(tmp_path: Path) -> None:
    """On highway-judged IDLE drives as on plain highway, and eval counts its picks that fail
    the checks, without a single override."""
    import json

    out = tmp_path / "eval.json"
    result = main_cli(
        "eval", "--scenario", "highway-judged", "--policy", "idle", "--episodes", "2",
        "--json", str(out),
    )  # fmt: skip
    assert result.returncode == 0, result.stderr
    metrics = json.loads(out.read_text())["policies"]["idle"]["metrics"]
    assert metrics["unsafe_picks"]["mean"] > 0 and metrics["shield_interventions"]["mean"] == 0
    assert "unsafe picks / ep" in result.stdout and "shield overrides" not in result.stdout


def test_eval_says_when_a_masking_shield_trained_policy_drives_without_it(tmp_path: Path) -> None:
    """A policy trained behind the masking shield never learned the maneuvers it took away
    (on highway: 76 % collisions against 24 % with the shield; docs/benchmarks.md): eval says so
    when the scenario has no shield, and not where the training had no mask."""
    run = tmp_path / "run"
    common = ("--steps", "6", "--eval-episodes", "0", "--record-every", "0", "--no-progress")
    trained = main_cli(
        "train",
        "--scenario",
        "highway-shielded",
        "--out",
        str(run),
        *common,
        "--set",
        "hidden=[8]",
        "--set",
        "learning_starts=2",
    )
    assert trained.returncode == 0, trained.stderr
    plain = main_cli("eval", str(run), "--scenario", "highway", "--episodes", "1")
    assert plain.returncode == 0, plain.stderr
    assert "trained behind a masking shield" in plain.stderr and "mask = false" in plain.stderr
    shielded = main_cli("eval", str(run), "--scenario", "highway-intervene", "--episodes", "1")
    assert shielded.returncode == 0 and "masking shield" not in shielded.stderr
    # one that learned to keep to the shield (shield_margin) drives without it as with it
    margin = tmp_path / "margin"
    args = ("--scenario", "highway-shielded", "--out", str(margin), *common)
    trained = main_cli("train", *args, "--set", "hidden=[8]", "--set", "shield_margin=1.0")
    assert trained.returncode == 0, trained.stderr
    plain = main_cli("eval", str(margin), "--scenario", "highway", "--episodes", "1")
    assert plain.returncode == 0 and "masking shield" not in plain.stderr


def test_shield_runs_on_sumo_from_the_same_snapshots() -> None:
    """Backend-independent: the same checks on libsumo's snapshots narrow its mask too."""
    from drive_rl.env.driving_env import DrivingEnv

    scenario = dataclasses.replace(load_scenario("sumo-highway"), safety=SAFETY)
    env = DrivingEnv(scenario)
    try:
        _, info = env.reset(seed=0)
        for _ in range(8):
            offered, available = info["action_mask"], info["snapshot"].action_mask()
            assert offered.any() and not (offered & ~available).any()
            _, _, terminated, truncated, info = env.step(Maneuver.FASTER)
            assert info["shield_intervened"] == (not offered[Maneuver.FASTER])
            if terminated or truncated:
                break
    finally:
        env.close()


def test_faster_is_checked_at_the_speed_it_leads_to() -> None:
    # 25 m/s behind a 10 m/s leader 50 m ahead: TTC 3.3 s passes now, 2.5 s at 30 m/s does not.
    leader = VehicleState("lead", 55.0, 0.0, 0.0, 10.0, lane_index=1)
    assert Maneuver.FASTER in passing(snapshot(leader))
    ahead_of_time = dataclasses.replace(SAFETY, faster_gain_mps=5.0)
    assert passing(snapshot(leader), ahead_of_time) == set(ALL) - {Maneuver.FASTER}


def _lane_change_into_a_short_gap(safety: SafetyConfig) -> dict:
    """Real libsumo: the ego at 14 m/s in the right lane, a car 4.7 m ahead of it in the left
    lane at the same speed; the policy asks LANE_LEFT, then the car brakes at 8 m/s^2 (a queue)
    and the policy brakes (SLOWER). The last step's info."""
    from drive_rl.env.driving_env import DrivingEnv
    from drive_rl.traffic.sumo import _libsumo
    from drive_rl.traffic.sumo_files import EGO_ID, EGO_ROUTE_ID

    scenario = load_scenario(DATA / "sumo_lanechange")
    env = DrivingEnv(dataclasses.replace(scenario, safety=safety))
    try:
        env.reset(seed=0)
        ls = _libsumo()
        ego_m = ls.vehicle.getLanePosition(EGO_ID)
        ls.vehicle.add("lead", EGO_ROUTE_ID, departLane="1", departPos=str(ego_m + 30.0))
        ls.vehicle.setSpeedMode("lead", 0)
        env.step(int(Maneuver.IDLE))  # inserts it
        ls.vehicle.setSpeed("lead", 14.0)
        ls.vehicle.moveTo("lead", "a_b_1", ls.vehicle.getLanePosition(EGO_ID) + 4.7 + 5.0)
        _, _, _, _, info = env.step(int(Maneuver.IDLE))
        gap_m = ls.vehicle.getLanePosition("lead") - 5.0 - ls.vehicle.getLanePosition(EGO_ID)
        assert gap_m == pytest.approx(4.7) and info["speed_mps"] == pytest.approx(14.0)
        _, _, _, _, info = env.step(int(Maneuver.LANE_LEFT))
        ls.vehicle.setDecel("lead", 8.0)
        ls.vehicle.slowDown("lead", 0.0, 1.75)
        for _ in range(6):
            _, _, terminated, _, step_info = env.step(int(Maneuver.SLOWER))
            if terminated:
                break
        return {"changed": info["maneuver"] == Maneuver.LANE_LEFT, **step_info}
    finally:
        env.close()


def test_a_lane_change_needs_a_headway_that_holds_when_the_new_leader_brakes() -> None:
    scenario = load_scenario(DATA / "sumo_lanechange")
    # The old check (2 m and TTC 3 s at the current speeds): the change passes, and the ego
    # runs into its new leader braking for a queue.
    old = dataclasses.replace(scenario.safety, lane_change_headway_s=0.0, brake_decel_mps2=0.0)
    before = _lane_change_into_a_short_gap(old)
    assert before["changed"] and before["outcome"] == "collision"
    # 0.8 s of headway (11.2 m at 14 m/s) and RSS's braking leader: refused, and no crash.
    after = _lane_change_into_a_short_gap(scenario.safety)
    assert not after["changed"] and not after["crashed"]


def _cross_a_main_road(safety: SafetyConfig) -> dict:
    """Real libsumo: the ego at 14 m/s on a side street; a car on the main road, which has the
    right of way at the unsignalised junction, set to arrive there just before the ego. The
    policy speeds up whenever it is offered, else keeps on. The last step's info."""
    from drive_rl.env.driving_env import DrivingEnv
    from drive_rl.traffic.sumo import _libsumo
    from drive_rl.traffic.sumo_files import EGO_ID

    scenario = load_scenario(DATA / "sumo_side_street")
    env = DrivingEnv(dataclasses.replace(scenario, safety=safety))
    try:
        _, info = env.reset(seed=0)
        ls = _libsumo()
        ego_left_m = ls.lane.getLength("a_j_0") - ls.vehicle.getLanePosition(EGO_ID)
        foe_m = ls.lane.getLength("n_j_0") - ego_left_m - 4.0
        ls.vehicle.add("foe", "main", departPos=str(foe_m), departSpeed="13.89")
        seen = False
        for _ in range(40):
            offered = info["action_mask"]
            pick = Maneuver.FASTER if offered[Maneuver.FASTER] else Maneuver.IDLE
            _, _, terminated, truncated, info = env.step(int(pick))
            seen |= any(
                f.vehicle_id == "foe" and f.ego_yields for f in info["snapshot"].junction_foes
            )
            if terminated or truncated:
                break
        return {"seen": seen, **info}
    finally:
        env.close()


def test_the_shield_gives_way_to_traffic_crossing_at_a_junction_without_signals() -> None:
    safety = load_scenario(DATA / "sumo_side_street").safety
    # Before: the crossing car is never among the ego's lane slots; the ego drives into it.
    before = _cross_a_main_road(dataclasses.replace(safety, junction_gap_s=0.0))
    assert before["seen"] and before["outcome"] == "collision"
    # Now the snapshot lists the junction's foes and the ego waits for it to pass.
    after = _cross_a_main_road(safety)
    assert after["outcome"] == "route_completed" and not after["crashed"]


def test_the_junction_check_judges_foes_ahead_and_not_those_behind() -> None:
    from drive_rl.types import JunctionFoe

    config = SafetyConfig(shield=True, signal_decel_mps2=3.5, junction_gap_s=2.0)

    def judged(**foe: float) -> set[Maneuver]:
        values = {"ego_distance_m": 40.0, "ego_exit_m": 48.0, "foe_distance_m": 30.0}
        values |= {"foe_exit_m": 38.0, "foe_speed_mps": 14.0, **foe}
        crossing = JunctionFoe("foe", **values, ego_yields=True, foe_yields=False)  # type: ignore[arg-type]
        ego = VehicleState("ego", 0.0, 0.0, 0.0, 10.0, lane_index=1)
        s = TrafficSnapshot(
            0.0, ego, (), ALL, lane_count=3, target_speed_mps=10.0, junction_foes=(crossing,)
        )
        return passing(s, config)

    # both there in about 3 s: 10 m/s keeps going only if it could still stop (it can: 26 m)
    assert Maneuver.IDLE in judged() and Maneuver.IDLE not in judged(ego_distance_m=20.0)
    assert judged(ego_distance_m=20.0, foe_distance_m=200.0) == set(ALL)  # far: cross first
    # the ego in the conflict area, or past it: nothing to brake for (and no error)
    assert judged(ego_distance_m=-1.0, ego_exit_m=6.0) == set(ALL)
    assert judged(ego_distance_m=-9.0, ego_exit_m=-1.0) == set(ALL)


def test_a_green_that_gives_way_is_judged_by_the_junction_check_with_give_way() -> None:
    """Generated grids' left turns may show only ``g`` (green, give way): judged as red, the
    ego waited through every such green until it stalled (DQN with shield_margin 3 on held-out
    generated maps: 34 % stalled); ``yield_green = "give_way"`` lets the oncoming traffic
    decide, through the junction check."""
    from drive_rl.types import JunctionFoe, SignalAhead

    stop = SafetyConfig(shield=True, faster_gain_mps=5.0, signal_decel_mps2=3.5, junction_gap_s=2.0)
    give_way = dataclasses.replace(stop, yield_green="give_way")
    ego = VehicleState("ego", 0.0, 0.0, 0.0, 0.0, lane_index=1)  # standing 4 m before the line
    signal = SignalAhead(4.0, "yield", switch_in_s=10.0, red_in_s=13.0)

    def judged(config: SafetyConfig, *foes: JunctionFoe) -> set[Maneuver]:
        s = TrafficSnapshot(0.0, ego, (), ALL, lane_count=3, signal=signal, junction_foes=foes)
        return passing(s, config)

    assert Maneuver.FASTER not in judged(stop)  # waits for a protected phase that never comes
    assert Maneuver.FASTER in judged(give_way)  # no oncoming traffic: it turns
    oncoming = JunctionFoe("foe", 6.0, 14.0, 40.0, 48.0, 12.0, ego_yields=True, foe_yields=False)
    assert Maneuver.FASTER not in judged(give_way, oncoming)  # it gives way to it
    red = dataclasses.replace(signal, state="red")
    s = TrafficSnapshot(0.0, ego, (), ALL, lane_count=3, signal=red)
    assert Maneuver.FASTER not in passing(s, give_way)  # a red stays a red
