"""One validation pass for a scenario, run in the parent before a run directory or worker exists.

``drive-rl scenario check`` prints its summary; ``train``, ``eval``, ``replay`` (and
``benchmark``) call :func:`validate_scenario` first, so that every bad input they can be given is
refused in one line before any work starts, never as a worker's traceback.

For a SUMO scenario: every file is parsed safely (no DOCTYPE/entities) and stays inside the folder,
plain node/edge files go through ``netconvert`` (cached), every route names known edges, the
ego's route is connected, its start lane exists, and then the ``sumo`` binary itself runs the
warm-up plus one episode as a subprocess, so its message (file, line, column) is what the user
sees. libsumo is not started: a check never replaces a simulation of this process. A highway-env
scenario is checked against its environment's ``default_config()`` (keys and types) and against
the ranges of ``highway_limits.py`` (what highway-env can simulate).

Any problem raises :class:`ScenarioError` (one line, exit code 2 in the CLI). The pass of one
map is ``map_check.py``'s; this module adds mixes and generated families on top (each member,
each map: that same pass), so ``generated.py`` checks a new map without importing this module.
"""

from __future__ import annotations

from pathlib import Path

from drive_rl.config import HELD_OUT_MAP_SEED, Scenario
from drive_rl.traffic.map_check import CheckedScenario, check_map
from drive_rl.traffic.scenario import load_scenario


def validate_scenario(name_or_path: str | Path | Scenario) -> Scenario:
    """The scenario, checked as it will be run; a :class:`ScenarioError` at the first problem."""
    return check(name_or_path).scenario


def check(name_or_path: str | Path | Scenario) -> CheckedScenario:
    scenario = name_or_path if isinstance(name_or_path, Scenario) else load_scenario(name_or_path)
    if scenario.mix or (scenario.sumo is not None and scenario.sumo.generate is not None):
        return _check_maps(scenario)  # each member, each map: this same pass
    return check_map(scenario)


def check_scenario(path: str) -> int:
    """``drive-rl scenario check``: the validation pass, then its summary on stdout."""
    checked = check(path)
    print(checked.summary)
    for note in checked.notes:
        print(note)
    return 0


def _check_maps(scenario: Scenario) -> CheckedScenario:
    """The validation pass of a mix (every member) or of a generated family (its first training
    map and its first held-out map; every other map is checked when an episode first draws it)."""
    if scenario.mix:
        lines = [f"ok: mix {scenario.name} ({scenario.path}):"]
        for member in scenario.mix:
            checked = check(member.scenario)
            lines.append(f"  weight {member.weight:g}: {checked.summary}")
        return CheckedScenario(scenario, "\n".join(lines))
    from drive_rl.traffic.generated import map_scenario

    assert scenario.sumo is not None and scenario.sumo.generate is not None
    generate = scenario.sumo.generate
    lines = [
        f"ok: {scenario.name} ({scenario.path}): generated maps, {generate.maps} for training "
        f"(map seeds 0..{generate.maps - 1}), {generate.held_out_maps} held out (map seeds "
        f"{HELD_OUT_MAP_SEED}..{HELD_OUT_MAP_SEED + generate.held_out_maps - 1})"
    ]
    for map_seed in (0, HELD_OUT_MAP_SEED):
        concrete = map_scenario(scenario, map_seed)  # built and checked by the same pass
        lines.append(f"  {concrete.description}: checked")
    return CheckedScenario(scenario, "\n".join(lines))
