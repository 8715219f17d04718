"""``drive-rl scenario list | check | new``: the shipped and local scenarios, a scenario checked
with SUMO's own tools, a new straight SUMO highway written from flags."""

from __future__ import annotations

import argparse

from drive_rl.errors import UserError


def list_command(args: argparse.Namespace) -> int:
    from drive_rl.traffic.scenario import (
        LOCAL_SCENARIOS,
        load_scenario,
        local_scenario,
        scenario_paths,
    )

    listed = list(scenario_paths().items())
    # the working directory's own (``drive-rl scenario new`` writes there), by the same names
    listed += [(n, p) for n in scenario_paths(LOCAL_SCENARIOS) if (p := local_scenario(n))]
    width = max([18, *(len(name) for name, _ in listed)])
    for name, path in listed:
        try:
            scenario = load_scenario(path)  # a mix file too (its members are found by name)
            kind = "mix" if scenario.mix else scenario.backend
            print(f"{name:<{width}} {kind:<8} {scenario.description}")
        except UserError as error:
            print(f"{name:<{width}} {'invalid':<8} {error}")
    return 0


def check_command(args: argparse.Namespace) -> int:
    from drive_rl.traffic.checks import check_scenario

    return check_scenario(args.path)


def new_command(args: argparse.Namespace) -> int:
    from drive_rl.traffic.scaffold import new_scenario

    return new_scenario(args)
