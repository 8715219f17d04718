"""``drive-rl scenario check``: validate a scenario the way it will be run, with SUMO's own tools.

For a SUMO scenario: every file is parsed safely (no DOCTYPE/entities) and stays inside the folder,
plain node/edge files go through ``netconvert`` (cached), every route names known edges, the
ego's route is connected, and then the ``sumo`` binary itself runs the warm-up plus one episode
as a subprocess, so its message (file, line, column) is what the user sees. libsumo is not
started: a check never replaces a simulation of this process. A highway-env scenario is checked
against its environment's ``default_config()``.

Any problem raises :class:`ScenarioError` (one line, exit code 2 in the CLI); success prints
a short summary and returns 0.
"""

from __future__ import annotations

from drive_rl.config import Scenario
from drive_rl.traffic.scenario import load_scenario


def check_scenario(path: str) -> int:
    scenario = load_scenario(path)
    if scenario.backend == "highway":
        from drive_rl.traffic.highway import validate_highway_config

        assert scenario.highway is not None
        validate_highway_config(scenario.highway, scenario)
        print(f"ok: {scenario.name} ({scenario.path}): highway-env {scenario.highway.env_id}")
        return 0
    return _check_sumo_scenario(scenario)


def _check_sumo_scenario(scenario: Scenario) -> int:
    from drive_rl.traffic.sumo_files import prepare, read_net, run_tool

    sumo = scenario.sumo
    assert sumo is not None
    step_s = sumo.step_length_s
    steps = round(scenario.episode.decision_period_s / step_s)
    if steps < 1 or abs(steps * step_s - scenario.episode.decision_period_s) > 1e-9:
        from drive_rl.errors import ScenarioError

        raise ScenarioError(
            f"{scenario.path}: episode.decision_period_s: "
            f"{scenario.episode.decision_period_s} is not a whole number of "
            f"sumo.step_length_s ({step_s})"
        )
    inputs = prepare(scenario)
    net = read_net(inputs.net)
    route_m = sum(net.getEdge(e).getLength() for e in inputs.ego_edges)
    end_s = sumo.warmup_s + scenario.episode.duration_s
    # --route-steps 0 loads every route file at once, so a broken vehicle late in a file is
    # reported now rather than in the middle of someone's training run.
    run_tool(
        [*inputs.sumo_args(0, step_s), "--end", repr(end_s), "--route-steps", "0"],
        str(scenario.path),
        inputs=[*inputs.routes, *inputs.additional],
    )
    lanes = sorted({net.getEdge(e).getLaneNumber() for e in inputs.ego_edges})
    normal_edges = len(net.getEdges(withInternal=False))
    print(
        f"ok: {scenario.name} ({scenario.path}): net {inputs.net.name}, "
        f"{_count(normal_edges, 'edge')}; ego route {_count(len(inputs.ego_edges), 'edge')}, "
        f"{route_m:.0f} m, {'/'.join(map(str, lanes))} lanes; "
        f"sumo ran {end_s:.0f} s of traffic without error"
    )
    if inputs.dropped:
        print(
            f"note: left out of {sumo.sumocfg}: {', '.join(inputs.dropped)} "
            "(outputs and options drive-rl sets itself)"
        )
    return 0


def _count(n: int, word: str) -> str:
    return f"{n} {word}{'' if n == 1 else 's'}"
