"""Outcomes that mean something by default (issue 27, item 5).

A routed SUMO scenario is judged by completing its route unless it says otherwise; ``scenario
check`` warns when the episode is too short for the route at the speed limits plus its signals'
red time. Real scenario files, the real ``sumo`` check.
"""

from __future__ import annotations

import shutil
from pathlib import Path

import pytest

from drive_rl.env.outcomes import Outcome, episode_success
from drive_rl.traffic.checks import check
from drive_rl.traffic.scenario import load_scenario

SIGNAL = Path(__file__).resolve().parent / "data" / "sumo_signal"


@pytest.fixture(autouse=True)
def _cache_in_tmp(tmp_path_factory, monkeypatch):  # type: ignore[no-untyped-def]
    monkeypatch.setenv("DRIVE_RL_CACHE", str(tmp_path_factory.getbasetemp() / "drive-rl-cache"))


def _signal_copy(folder: Path, duration_s: float) -> Path:
    """tests/data/sumo_signal (289 m, one signal) with no ``success`` key and this duration."""
    shutil.copytree(SIGNAL, folder)
    path = folder / "scenario.toml"
    text = path.read_text().replace('success = "route"\n', "")
    path.write_text(text.replace("duration_s = 60.0", f"duration_s = {duration_s}"))
    return path


def test_a_routed_sumo_scenario_is_judged_by_its_route_unless_it_says_otherwise(
    tmp_path: Path,
) -> None:
    routed = load_scenario(_signal_copy(tmp_path / "signal", 60.0)).outcomes
    assert routed.success == "route"
    # surviving to the time limit, 200 m along, no infraction: no success on a routed net
    assert not episode_success(Outcome.TIME_LIMIT, 200.0, 0, routed)
    assert episode_success(Outcome.ROUTE_COMPLETED, 289.0, 0, routed)
    # open roads keep "distance": highway-env, and shipped SUMO lane-change tasks that say so
    assert load_scenario("highway").outcomes.success == "distance"
    assert load_scenario("sumo-highway").outcomes.success == "distance"
    open_road = tmp_path / "open"
    open_road.mkdir()
    (open_road / "scenario.toml").write_text(
        'name = "open"\nbackend = "sumo"\n[sumo]\nnodes = "n.nod.xml"\nedges = "e.edg.xml"\n'
        'ego_start_edge = "road"\n'
    )
    assert load_scenario(open_road / "scenario.toml").outcomes.success == "distance"


def test_scenario_check_warns_when_the_duration_is_shorter_than_the_route_needs(
    tmp_path: Path,
) -> None:
    # 289 m at 10 m/s is 29 s; the signal's red lasts up to 48 s: 77 s
    short = check(_signal_copy(tmp_path / "short", 60.0))
    (warning,) = [n for n in short.notes if n.startswith("warning")]
    assert "episode.duration_s = 60" in warning and "77 s" in warning and "\n" not in warning
    assert any('outcomes.success = "route"' in n for n in short.notes)
    enough = check(_signal_copy(tmp_path / "enough", 80.0))
    assert not [n for n in enough.notes if n.startswith("warning")]


def test_scenario_check_notes_the_road_rules_the_shield_leaves_unchecked(tmp_path: Path) -> None:
    """A scenario with a signal on the ego's route and no ``[safety]`` section: ``--shield on``
    would not check its stop line (``signal_decel_mps2 = 0``), and check says so; once the key
    is set, no note."""
    bare = check(_signal_copy(tmp_path / "bare", 80.0))
    (note,) = [n for n in bare.notes if "signal_decel_mps2" in n]
    assert note.startswith("note: ") and "1 traffic light" in note and "\n" not in note
    path = _signal_copy(tmp_path / "set", 80.0)
    path.write_text(path.read_text() + "\n[safety]\nsignal_decel_mps2 = 3.5\n")
    assert not [n for n in check(path).notes if "signal_decel_mps2" in n]


def test_the_random_baseline_plays_the_same_episode_for_a_seed_however_many_run(
    short_scenario: Path,
) -> None:
    from drive_rl.agents.baselines import RandomPolicy
    from drive_rl.env.driving_env import env_spaces
    from drive_rl.training.evaluate import evaluate_on

    scenario = load_scenario(short_scenario)

    def episodes(first_seed: int, count: int, n_envs: int) -> dict[int, dict]:
        policy = RandomPolicy(*env_spaces(scenario), None, seed=first_seed)
        result = evaluate_on(policy, scenario, count, first_seed=first_seed, n_envs=n_envs)
        return {int(e["seed"]): e for e in result.episodes}

    alone = episodes(10003, 1, 1)[10003]
    among = episodes(10000, 4, 1)  # seed 10003 after three other episodes
    assert among[10003] == alone
    assert len({round(e["return"], 9) for e in among.values()}) > 1  # random indeed


def test_the_recorded_route_follows_the_lane_that_makes_the_turn() -> None:
    from drive_rl.traffic.sumo import SumoBackend
    from drive_rl.traffic.sumo_files import read_net

    backend = SumoBackend(load_scenario(SIGNAL.parent / "sumo_turn"))
    try:
        route = backend.road().route_m
        net = read_net(backend.inputs.net)
    finally:
        backend.close()

    def on_route(lane_id: str) -> bool:
        shape = [(float(x), float(y)) for x, y in net.getLane(lane_id).getShape()]
        return all(point in route for point in shape)

    # only the rightmost lane (SUMO's index 0) turns into j_r; the middle one goes straight on
    assert on_route("a_j_0") and not on_route("a_j_1") and on_route("j_r_0")
    via = net.getEdge("a_j").getConnections(net.getEdge("j_r"))[0].getViaLaneID()
    assert on_route(via)  # drawn through the junction, not across it
