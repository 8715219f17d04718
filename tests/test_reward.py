"""The reward's opt-in terms against the driving score's factors: overspeed, a short headway and
discomfort (env/reward.py), on built snapshots and on a real libsumo episode."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import pytest

from drive_rl.config import RewardConfig, load_scenario_file
from drive_rl.env.driving_env import DrivingEnv
from drive_rl.env.reward import reward_terms, total_reward
from drive_rl.env.score import comfort
from drive_rl.errors import ScenarioError
from drive_rl.traffic.scenario import load_scenario
from drive_rl.types import (
    OPEN_LANE,
    JunctionFoe,
    LaneAhead,
    Maneuver,
    SignalAhead,
    TrafficSnapshot,
    VehicleState,
)


def _snapshot(
    speed: float, limit: float, leader_gap_m: float | None, accel: float = 0.0
) -> TrafficSnapshot:
    ego = VehicleState("ego", 0.0, 0.0, 0.0, speed, 0, acceleration_mps2=accel)
    others = (
        () if leader_gap_m is None else (VehicleState("a", leader_gap_m + 5.0, 0.5, 0.0, 0, 0),)
    )
    return TrafficSnapshot(
        time_s=1.0, ego=ego, others=others, available=(Maneuver.IDLE,), speed_limit_mps=limit
    )


def test_overspeed_and_short_headway_terms() -> None:
    config = RewardConfig(overspeed=-1.0, short_headway=-0.5, short_headway_s=1.5, normalize=False)
    before = _snapshot(10.0, 13.89, None)
    # 1.115 m/s over the limit: half of the score's 2.23; 11.25 m at 15 m/s: half of 1.5 s
    terms = reward_terms(_snapshot(15.005, 13.89, 7.5 * 1.5005), before, 1.0, config)
    assert terms["overspeed"] == pytest.approx(0.5)
    assert terms["short_headway"] == pytest.approx(0.5)
    assert reward_terms(_snapshot(30.0, 13.89, 0.0), before, 1.0, config)["overspeed"] == 1.0
    within = reward_terms(_snapshot(13.0, 13.89, 50.0), before, 1.0, config)
    assert within["overspeed"] == 0.0 and within["short_headway"] == 0.0  # 3.8 s of gap
    assert reward_terms(_snapshot(0.0, 13.89, 0.0), before, 1.0, config)["short_headway"] == 0.0
    behind = _snapshot(10.0, 13.89, None)
    behind = dataclasses.replace(behind, others=(VehicleState("b", -8.0, 0.0, 0.0, 9.0, 0),))
    assert reward_terms(behind, before, 1.0, config)["short_headway"] == 0.0  # behind: none
    # discomfort: the score's bounds, acceleration [-4.05, 2.40] m/s^2, jerk 4.13 m/s^3
    for accel, accel_before, expected in [
        (2.4, 0.0, 0.0),
        (2.6, 0.0, 1.0),
        (-4.5, -4.0, 1.0),
        (-2.0, 2.0, 0.0),
        (-2.0, 2.2, 1.0),
    ]:
        step = reward_terms(
            _snapshot(10.0, 13.89, None, accel),
            _snapshot(10.0, 13.89, None, accel_before),
            1.0,
            config,
        )
        assert step["discomfort"] == expected, (accel, accel_before)
    # weighted as any other term; at weight 0 (the default) the reward is the one before
    terms = reward_terms(_snapshot(15.005, 13.89, 7.5 * 1.5005), before, 1.0, config)
    off = RewardConfig(**{**dataclasses.asdict(config), "overspeed": 0.0, "short_headway": 0.0})
    assert total_reward(terms, off, on_road=True) - total_reward(
        terms, config, on_road=True
    ) == pytest.approx(0.5 + 0.25)


def test_standing_costs_only_where_the_way_ahead_is_free() -> None:
    config = RewardConfig(standing=-0.3, standing_mps=5.0, standing_free_m=30.0, normalize=False)
    before = _snapshot(0.0, 13.89, None)

    def standing(snapshot: TrafficSnapshot) -> float:
        return reward_terms(snapshot, before, 1.0, config)["standing"]

    assert standing(_snapshot(0.0, 13.89, None)) == 1.0  # nothing ahead at all
    assert standing(_snapshot(2.5, 13.89, None)) == pytest.approx(0.5)
    assert standing(_snapshot(5.0, 13.89, None)) == 0.0  # at standing_mps: driving
    assert standing(_snapshot(0.0, 13.89, 20.0)) == 0.0  # a leader 20 m ahead: a queue
    assert standing(_snapshot(0.0, 13.89, 40.0)) == 1.0  # 40 m: room to close up
    free = _snapshot(0.0, 13.89, None)
    for state, distance, expected in [
        ("red", 10.0, 0.0),
        ("yellow", 10.0, 0.0),
        ("yield", 10.0, 0.0),  # a green that gives way: waiting may be the rule
        ("green", 10.0, 1.0),  # a protected green: nothing to wait for
        ("red", 150.0, 0.0),  # a red at any distance: no cost that teaches creeping into it
        ("yellow", 150.0, 0.0),
        ("yield", 50.0, 1.0),  # a give-way green farther than standing_free_m: drive up to it
    ]:
        signal = SignalAhead(distance_m=distance, state=state)
        assert standing(dataclasses.replace(free, signal=signal)) == expected, (state, distance)
    foe = JunctionFoe("f", 5.0, 15.0, 10.0, 20.0, 8.0, ego_yields=True, foe_yields=False)
    assert standing(dataclasses.replace(free, junction_foes=(foe,))) == 0.0
    priority = dataclasses.replace(foe, ego_yields=False, foe_yields=True)
    assert standing(dataclasses.replace(free, junction_foes=(priority,))) == 1.0
    ending = LaneAhead(present=True, continues=False, distance_m=12.0)
    assert standing(dataclasses.replace(free, lanes_ahead=(OPEN_LANE, ending, OPEN_LANE))) == 0.0
    # weighted as any other term; at weight 0 (the default) the reward is the one before
    terms = reward_terms(free, before, 1.0, config)
    off = dataclasses.replace(config, standing=0.0)
    assert total_reward(terms, off, on_road=True) - total_reward(
        terms, config, on_road=True
    ) == pytest.approx(0.3)


@pytest.mark.parametrize(
    ("line", "key"),
    [
        ("overspeed_mps = 0.0", "reward.overspeed_mps"),
        ("short_headway_s = -1", "reward.short_headway_s"),
        ("standing_mps = 0", "reward.standing_mps"),
        ("standing_free_m = -5.0", "reward.standing_free_m"),
        ('standing = "yes"', "reward.standing"),
    ],
)
def test_bad_values_are_refused_in_one_line(tmp_path: Path, line: str, key: str) -> None:
    path = tmp_path / "scenario.toml"
    path.write_text(
        'name = "t"\nbackend = "highway"\n[highway]\nenv_id = "highway-fast-v0"\n'
        f"[reward]\n{line}\n"
    )
    with pytest.raises(ScenarioError) as error:
        load_scenario_file(path)
    assert str(path) in str(error.value) and key in str(error.value)
    assert "\n" not in str(error.value)


def test_a_real_sumo_episode_pays_what_the_terms_say(tmp_path_factory, monkeypatch) -> None:
    """sumo-arterial with the terms weighted, driven at the top speed and then to a stop: each
    step's reward is the default reward plus the weighted terms, the overspeed term is the ego's
    speed over the limit it reports, and standing costs only below standing_mps."""
    monkeypatch.setenv("DRIVE_RL_CACHE", str(tmp_path_factory.getbasetemp() / "drive-rl-cache"))
    scenario = load_scenario("sumo-arterial")
    weighted = dataclasses.replace(
        scenario,
        reward=dataclasses.replace(
            scenario.reward, overspeed=-1.0, short_headway=-0.5, discomfort=-0.25, standing=-0.3
        ),
        safety=dataclasses.replace(scenario.safety, shield=False),
    )
    env = DrivingEnv(weighted)
    try:
        env.reset(seed=3)
        paid = {"overspeed": 0.0, "short_headway": 0.0, "discomfort": 0.0, "standing": 0.0}
        accel_before = None
        for step in range(30):
            maneuver = Maneuver.FASTER if step < 8 else Maneuver.SLOWER
            _, reward, terminated, truncated, info = env.step(int(maneuver))
            terms = info["rewards"]
            over = max(info["speed_mps"] - info["speed_limit_mps"], 0.0) / 2.23
            assert terms["overspeed"] == pytest.approx(min(over, 1.0), abs=1e-9)
            default = total_reward(terms, scenario.reward, on_road=True)
            assert reward == pytest.approx(
                default
                - terms["overspeed"]
                - 0.5 * terms["short_headway"]
                - 0.25 * terms["discomfort"]
                - 0.3 * terms["standing"],
                abs=1e-9,
            )
            if info["speed_mps"] >= 5.0:
                assert terms["standing"] == 0.0
            if accel_before is not None:  # the score's comfort of this step, as it counts it
                pair = [accel_before, info["acceleration_mps2"]]
                this_step_ok = 2 * comfort(pair, 1.0) - comfort(pair[:1], 1.0)
                assert terms["discomfort"] == pytest.approx(1.0 - this_step_ok)
            accel_before = info["acceleration_mps2"]
            for name in paid:
                paid[name] += terms[name]
            if terminated or truncated:
                break
        assert (
            paid["overspeed"] > 0.0 and paid["discomfort"] > 0.0
        )  # 14 m/s on the arterial's 13.89 m/s, at least
        assert paid["standing"] > 5.0  # stood on the open road ahead of the first signal
    finally:
        env.close()
