"""``drive-rl scenario new NAME``: write a straight SUMO highway that checks and trains as is.

The folder holds plain SUMO files (``road.nod.xml``, ``road.edg.xml``, compiled by drive-rl with
``netconvert`` on first use) and a ``scenario.toml`` whose traffic comes from
``traffic_vph_per_lane`` (flows along the road). Users edit these files to make their own
scenario; an existing folder is never overwritten without ``--force``.
"""

from __future__ import annotations

import argparse
import re
from pathlib import Path

from drive_rl.errors import UserError
from drive_rl.traffic.scenario import scenario_paths

_NAME = re.compile(r"^[A-Za-z0-9][A-Za-z0-9_.-]{0,63}$")
FILES = ("road.nod.xml", "road.edg.xml", "scenario.toml")


def _check_range(flag: str, value: float, lo: float, hi: float) -> None:
    if not lo <= value <= hi:
        raise UserError(f"scenario new: {flag} {value:g} is out of range ({lo:g} to {hi:g})")


def scenario_files(
    name: str, lanes: int, length_m: float, speed_limit_mps: float, traffic_vph_per_lane: float
) -> dict[str, str]:
    """The text of each file of a scaffolded scenario."""
    targets = [round(speed_limit_mps * f, 1) for f in (0.6, 0.75, 0.9)]
    travel_s = length_m / (0.8 * speed_limit_mps)
    # The road fills in about one travel time; the episode must not outlast the road.
    warmup_s = min(600.0, round(travel_s + 10.0)) if traffic_vph_per_lane > 0 else 0.0
    duration_s = max(10.0, min(40.0, round(0.6 * length_m / targets[-1])))
    nodes = (
        '<?xml version="1.0" encoding="UTF-8"?>\n'
        "<nodes>\n"
        '    <node id="start" x="0" y="0"/>\n'
        f'    <node id="end" x="{length_m:g}" y="0"/>\n'
        "</nodes>\n"
    )
    edges = (
        '<?xml version="1.0" encoding="UTF-8"?>\n'
        "<edges>\n"
        f'    <edge id="road" from="start" to="end" numLanes="{lanes}" '
        f'speed="{speed_limit_mps:g}"/>\n'
        "</edges>\n"
    )
    description = (
        f"SUMO: straight {lanes}-lane highway, {length_m:g} m, {traffic_vph_per_lane:g} veh/h/lane"
    )
    toml = f"""# A straight {lanes}-lane highway, {length_m:g} m (`drive-rl scenario new`).
# Edit road.nod.xml / road.edg.xml (plain SUMO files, compiled with netconvert), or replace the
# traffic by route files: routes = ["my.rou.xml"]. Check with `drive-rl scenario check <folder>`.
name = "{name}"
backend = "sumo"
description = "{description}"

[episode]
decision_period_s = 1.0   # [s]
duration_s = {duration_s:g}         # [s]

[observation]
vehicles = 5
range_m = 100.0

[reward]
collision = -1.0
high_speed = 0.4
right_lane = 0.1
speed_range_mps = [{targets[0]:g}, {targets[-1]:g}]

[sumo]
nodes = "road.nod.xml"
edges = "road.edg.xml"
traffic_vph_per_lane = {traffic_vph_per_lane:g}   # flows along the road [vehicles/h/lane]
ego_start_edge = "road"
ego_depart_speed_mps = {targets[1]:g}
warmup_s = {warmup_s:g}              # [s] traffic fills the road before the ego enters
target_speeds_mps = [{", ".join(f"{t:g}" for t in targets)}]
"""
    return {"road.nod.xml": nodes, "road.edg.xml": edges, "scenario.toml": toml}


def new_scenario(args: argparse.Namespace) -> int:
    name = str(args.name)
    if not _NAME.match(name):
        raise UserError(
            f"scenario new: name {name!r} must be letters, digits, '-', '_' or '.' "
            "(it becomes a folder name)"
        )
    _check_range("--lanes", args.lanes, 1, 8)
    _check_range("--length-m", args.length_m, 200.0, 50_000.0)
    _check_range("--speed-limit-mps", args.speed_limit_mps, 5.0, 70.0)
    _check_range("--traffic-vph-per-lane", args.traffic_vph_per_lane, 0.0, 2500.0)
    parent = Path(args.dir) if args.dir is not None else Path("scenarios")
    folder = parent / name
    if folder.exists() and not folder.is_dir():
        raise UserError(f"scenario new: {folder} exists and is not a folder")
    existing = [f for f in FILES if (folder / f).exists()]
    if existing and not args.force:
        raise UserError(
            f"scenario new: {folder} already has {', '.join(existing)} "
            "(use --force to overwrite them)"
        )
    files = scenario_files(
        name,
        int(args.lanes),
        float(args.length_m),
        float(args.speed_limit_mps),
        float(args.traffic_vph_per_lane),
    )
    try:
        folder.mkdir(parents=True, exist_ok=True)
        for file_name, text in files.items():
            (folder / file_name).write_text(text, encoding="utf-8")
    except OSError as error:
        raise UserError(f"scenario new: cannot write {folder}: {error}") from None
    # in ./scenarios a name is enough (load_scenario looks there, after the shipped names)
    by = name if args.dir is None and name not in scenario_paths() else str(folder)
    print(
        f"wrote {folder}/ ({', '.join(files)}); check it with: drive-rl scenario check {by}; "
        f"train on it with: drive-rl train --scenario {by}"
    )
    return 0
