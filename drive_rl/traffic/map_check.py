"""The validation pass of one map: a highway-env scenario against its environment's
``default_config()`` and ``highway_limits.py``; a SUMO scenario's files parsed and run by the
``sumo`` binary (see ``checks.py``, which adds mixes and generated families on top and is what
commands call)."""

from __future__ import annotations

import itertools
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

from drive_rl.config import Scenario
from drive_rl.errors import ScenarioError


@dataclass(frozen=True)
class CheckedScenario:
    """A scenario that passed every check, and what ``scenario check`` says about it."""

    scenario: Scenario
    summary: str
    notes: tuple[str, ...] = ()


def check_map(scenario: Scenario) -> CheckedScenario:
    """The pass of one plain scenario (no mix, no generated family)."""
    if scenario.backend == "highway":
        return _check_highway_scenario(scenario)
    return _check_sumo_scenario(scenario)


def _check_highway_scenario(scenario: Scenario) -> CheckedScenario:
    from drive_rl.traffic.highway import validate_highway_config
    from drive_rl.traffic.highway_limits import check_highway_limits

    section = scenario.highway
    assert section is not None
    validate_highway_config(section, scenario)
    check_highway_limits(section.config, section.env_id, scenario.path)
    return CheckedScenario(
        scenario, f"ok: {scenario.name} ({scenario.path}): highway-env {section.env_id}"
    )


def _check_sumo_scenario(scenario: Scenario) -> CheckedScenario:
    from drive_rl.traffic.sumo_files import (
        check_signals,
        check_traffic,
        prepare,
        read_net,
        route_time_s,
    )

    sumo = scenario.sumo
    assert sumo is not None
    step_s = sumo.step_length_s
    steps = round(scenario.episode.decision_period_s / step_s)
    if steps < 1 or abs(steps * step_s - scenario.episode.decision_period_s) > 1e-9:
        raise ScenarioError(
            f"{scenario.path}: episode.decision_period_s: "
            f"{scenario.episode.decision_period_s} is not a whole number of "
            f"sumo.step_length_s ({step_s})"
        )
    inputs = prepare(scenario)
    net = read_net(inputs.net)
    first = net.getEdge(inputs.ego_edges[0])
    if sumo.ego_depart_lane is not None and sumo.ego_depart_lane >= first.getLaneNumber():
        lanes = first.getLaneNumber()
        raise ScenarioError(
            f"{scenario.path}: sumo.ego_depart_lane: {sumo.ego_depart_lane} but the ego's first "
            f"edge {first.getID()!r} has {lanes} lane{'s' if lanes != 1 else ''} "
            f"(0 to {lanes - 1}, 0 = leftmost)"
        )
    route_m = sum(net.getEdge(e).getLength() for e in inputs.ego_edges)
    signals = check_signals(scenario, inputs, net)  # road rules: every signal can turn green
    traffic = check_traffic(scenario, inputs)  # sumo runs warm-up + episode; demand is there
    lanes = sorted({net.getEdge(e).getLaneNumber() for e in inputs.ego_edges})
    normal_edges = len(net.getEdges(withInternal=False))
    summary = (
        f"ok: {scenario.name} ({scenario.path}): net {inputs.net.name}, "
        f"{_count(normal_edges, 'edge')}; ego route {_count(len(inputs.ego_edges), 'edge')}, "
        f"{route_m:.0f} m, {'/'.join(map(str, lanes))} lane{'' if lanes == [1] else 's'}, "
        f"{_count(signals, 'traffic light')}; {traffic}"
    )
    notes: tuple[str, ...] = ()
    if inputs.dropped:
        notes = (
            f"note: left out of {sumo.sumocfg}: {', '.join(inputs.dropped)} "
            "(outputs and options drive-rl sets itself)",
        )
    driving_s, red_s = route_time_s(scenario, inputs, net)
    duration_s = scenario.episode.duration_s
    if scenario.outcomes.success == "route" and duration_s < driving_s + red_s:
        notes += (
            f"warning: {scenario.path}: episode.duration_s = {duration_s:g} is shorter than the "
            f"ego's route may need: {route_m:.0f} m at the speed limits takes {driving_s:.0f} s, "
            f"plus up to {red_s:.0f} s of red at its signals ({driving_s + red_s:.0f} s in all); "
            "an episode that meets every red ends at the time limit, no success",
        )
    notes += _unchecked_road_rules(scenario, signals, _lanes_end(net, inputs.ego_edges))
    notes += (f"success: {_SUCCESS_MEANS[scenario.outcomes.success or 'route']}",)
    return CheckedScenario(scenario, summary, notes)


def _lanes_end(net: Any, edges: Sequence[str]) -> bool:
    """Whether a lane of the ego's route does not lead on along it (a turn-only lane, a lane
    that ends): a lane change into it ends the episode as "lane ended"."""
    for here, there in itertools.pairwise(edges):
        following = net.getEdge(there)
        for lane in net.getEdge(here).getLanes():
            if not any(c.getTo() is following for c in lane.getOutgoing()):
                return True
    return False


def _unchecked_road_rules(scenario: Scenario, signals: int, lanes_end: bool) -> tuple[str, ...]:
    """Notes on the road rules the shield leaves unchecked at their defaults (0), on a route
    where they apply: a shield turned on (``--shield on``) then lets the ego run a red light or
    change into a lane that ends, which a user does not expect of it."""
    safety = scenario.safety
    notes: tuple[str, ...] = ()
    if signals and safety.signal_decel_mps2 == 0:
        notes += (
            f"note: {scenario.path}: safety.signal_decel_mps2 = 0: the shield (--shield on) "
            f"does not check the stop lines of the route's {_count(signals, 'traffic light')} "
            "(sumo-arterial sets 3.5)",
        )
    if lanes_end and safety.lane_end_m == 0:
        notes += (
            f"note: {scenario.path}: safety.lane_end_m = 0: the shield (--shield on) does not "
            "check lane changes into lanes that end on the route (sumo-arterial sets 200)",
        )
    return notes


_SUCCESS_MEANS = {
    "route": 'completing the route without an infraction (outcomes.success = "route")',
    "distance": 'no collision or infraction by the time limit (outcomes.success = "distance")',
}


def _count(n: int, word: str) -> str:
    return f"{n} {word}{'' if n == 1 else 's'}"
