"""Generated SUMO networks: one road network, its traffic and an ego route per map seed.

A scenario with ``[sumo.generate]`` (``config.GenerateConfig``) names no SUMO files: each map is
built with SUMO's own tools from the eclipse-sumo wheel, ``netgenerate`` (a grid, a spider or a
random net; lanes, left-turn lanes, a speed limit, signals of one program type, cycle and offsets)
and ``randomTrips.py`` (which routes its trips with ``duarouter``) at a drawn density. The ego's
route goes from the fringe across at least ``route_signals`` signalised junctions. Everything a map
is comes from its :class:`MapRecipe`, a pure function of the generator keys and the map seed, and
both tools are run with that seed: the same seed gives the same files, byte for byte (their
headers, which carry the time of day, are stripped).

Maps are kept in the cache folder (``sumo_files.cache_dir()``: ``$DRIVE_RL_CACHE``, else the
user's cache dir) under the content hash of their generator inputs, and each is checked once by
the same validation pass as hand-written files (``checks.check``: the files, the ego's route, the
signals on it, and ``sumo`` running the warm-up and an episode), before any episode drives on it.
A map folder appears whole or not at all (built in a temporary folder, then renamed), so workers
that draw the same new map at once do not see each other's half-written files.
"""

from __future__ import annotations

import dataclasses
import itertools
import math
import os
import re
import shutil
import sys
import tempfile
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from drive_rl.config import GenerateConfig, Scenario
from drive_rl.errors import ScenarioError
from drive_rl.traffic.sumo_files import (
    _digest,
    _sumo_version,
    cache_dir,
    read_net,
    run_tool,
    sumo_binary,
)

GENERATOR_VERSION = b"generated-2"
"""Part of every map's hash: bump it when the recipe below changes what a seed builds."""
NET_FILE = "map.net.xml"
ROUTE_FILE = "traffic.rou.xml"
EGO_FILE = "ego-route.txt"
DEMAND_MARGIN_S = 120.0
"""Demand runs this much past the warm-up and the episode (the ego may wait to enter) [s]."""
_ROUTE_TRIES = 200  # (start, end) pairs tried for an ego route before a map is refused


@dataclass(frozen=True)
class MapRecipe:
    """What one generated map is, drawn from its seed: the inputs of netgenerate and randomTrips."""

    map_seed: int
    kind: str
    lanes: int
    turn_lanes: int
    turn_lane_m: float
    speed_mps: float
    junctions: int
    block_m: float
    signal_type: str
    cycle_s: int
    signal_offsets: bool
    trip_period_s: float
    route_signals: int
    demand_end_s: float

    def netgenerate_args(self, output: str) -> list[str]:
        kind = {
            "grid": [
                "--grid",
                "--grid.number",
                str(self.junctions),
                "--grid.length",
                f"{self.block_m:.1f}",
                "--grid.attach-length",
                f"{self.block_m:.1f}",
            ],
            "spider": [
                "--spider",
                "--spider.arm-number",
                str(self.junctions + 1),
                "--spider.circle-number",
                str(max(2, self.junctions - 1)),
                "--spider.space-radius",
                f"{self.block_m:.1f}",
                "--spider.omit-center",
                "--spider.attach-length",
                f"{self.block_m:.1f}",
            ],
            "rand": [
                "--rand",
                "--rand.iterations",
                str(15 * self.junctions),
                "--rand.grid",
                "--rand.min-distance",
                f"{self.block_m:.1f}",
                "--rand.max-distance",
                f"{1.6 * self.block_m:.1f}",
            ],
        }[self.kind]
        turns = (
            ["--turn-lanes", str(self.turn_lanes), "--turn-lanes.length", f"{self.turn_lane_m:.1f}"]
            if self.turn_lanes
            else []
        )
        return [
            sumo_binary("netgenerate"),
            *kind,
            *turns,
            "--default.lanenumber",
            str(self.lanes),
            "--default.speed",
            f"{self.speed_mps:.2f}",
            "--default-junction-type",
            "traffic_light",
            "--tls.guess",
            "true",
            "--tls.default-type",
            self.signal_type,
            "--tls.cycle.time",
            str(self.cycle_s),
            "--seed",
            str(self.map_seed),
            "--no-warnings",
            "true",
            "--output-file",
            output,
        ]

    def random_trips_args(self, net: str, routes: str, trips: str) -> list[str]:
        tool = Path(sumo_binary("sumo")).resolve().parents[1] / "tools" / "randomTrips.py"
        return [
            sys.executable,
            str(tool),
            "--net-file",
            net,
            "--route-file",
            routes,
            "--output-trip-file",
            trips,
            "--begin",
            "0",
            "--end",
            f"{self.demand_end_s:.0f}",
            "--period",
            f"{self.trip_period_s:.3f}",
            "--seed",
            str(self.map_seed),
            "--fringe-factor",
            "10",
            "--min-distance",
            f"{2 * self.block_m:.0f}",
            "--trip-attributes",
            'departLane="best" departSpeed="max"',
            "--validate",
        ]

    def describe(self) -> str:
        turns = f", {self.turn_lanes} turn lane" if self.turn_lanes else ""
        return (
            f"map seed {self.map_seed}: {self.kind} of {self.junctions}, {self.lanes} lane(s)"
            f"{turns}, {self.speed_mps:.1f} m/s, {self.signal_type} signals {self.cycle_s} s, "
            f"a departure every {self.trip_period_s:.1f} s"
        )


def recipe(generate: GenerateConfig, map_seed: int, demand_end_s: float) -> MapRecipe:
    """The map of ``map_seed``: every range of ``generate`` drawn from its own generator."""
    rng = np.random.default_rng(np.random.SeedSequence([map_seed, 0x6D6170]))  # "map"
    lo_period, hi_period = generate.trip_period_s
    return MapRecipe(
        map_seed=map_seed,
        kind=str(rng.choice(list(generate.kinds))),
        lanes=int(rng.integers(generate.lanes[0], generate.lanes[1] + 1)),
        turn_lanes=int(rng.integers(generate.turn_lanes[0], generate.turn_lanes[1] + 1)),
        turn_lane_m=generate.turn_lane_m,
        speed_mps=float(rng.choice(list(generate.speed_limits_mps))),
        junctions=int(rng.integers(generate.junctions[0], generate.junctions[1] + 1)),
        block_m=round(float(rng.uniform(*generate.block_m)), 1),
        signal_type=str(rng.choice(list(generate.signal_types))),
        cycle_s=int(rng.integers(generate.cycle_s[0], generate.cycle_s[1] + 1)),
        signal_offsets=generate.signal_offsets,
        # log-uniform: as many maps between 1 and 2 s as between 2 and 4 s
        trip_period_s=round(
            math.exp(float(rng.uniform(math.log(lo_period), math.log(hi_period)))), 3
        ),
        route_signals=generate.route_signals,
        demand_end_s=demand_end_s,
    )


def map_scenario(family: Scenario, map_seed: int) -> Scenario:
    """The plain SUMO scenario of one map of ``family``: its files built (or found in the cache)
    and checked; its other settings are the family's."""
    sumo = family.sumo
    assert sumo is not None and sumo.generate is not None, "not a generated scenario"
    end_s = (sumo.begin_s or 0.0) + sumo.warmup_s + family.episode.duration_s + DEMAND_MARGIN_S
    plan = recipe(sumo.generate, map_seed, end_s)
    key = _digest([GENERATOR_VERSION, _sumo_version().encode(), repr(plan).encode()])
    folder = cache_dir() / "generated" / key
    where = f"{family.path}: {plan.describe()}"
    if not (folder / EGO_FILE).is_file():
        _build(plan, folder, where)
    edges = tuple((folder / EGO_FILE).read_text().split())
    concrete = dataclasses.replace(
        family,
        path=folder / "scenario.toml",  # the folder the map's files are relative to
        description=plan.describe(),
        sumo=dataclasses.replace(
            sumo, generate=None, net=NET_FILE, routes=(ROUTE_FILE,), ego_edges=edges
        ),
    )
    # The same validation pass as a hand-written scenario, once per map and family settings.
    settings = repr((concrete.sumo, concrete.episode)).encode()
    checked = folder / f"checked-{_digest([settings])}"
    if not checked.is_file():
        from drive_rl.traffic.checks import check

        try:
            check(concrete)
        except ScenarioError as error:
            raise ScenarioError(f"{where}: {error}") from None
        checked.touch()
    return concrete


def _build(plan: MapRecipe, folder: Path, where: str) -> None:
    """Build the map's files in a temporary folder beside ``folder``, then move it in place."""
    folder.parent.mkdir(parents=True, exist_ok=True)
    scratch = Path(tempfile.mkdtemp(dir=folder.parent, prefix=".tmp-"))
    try:
        net = scratch / NET_FILE
        run_tool(plan.netgenerate_args(str(net)), where)
        if plan.signal_offsets:
            _offset_signals(net, plan)
        _strip_header(net)
        work = Path(tempfile.mkdtemp(dir=scratch, prefix="trips-"))
        run_tool(
            plan.random_trips_args(str(net), str(work / ROUTE_FILE), str(work / "trips.xml")),
            where,
        )
        (work / ROUTE_FILE).replace(scratch / ROUTE_FILE)
        shutil.rmtree(work)
        _strip_header(scratch / ROUTE_FILE)
        edges = ego_route(net, plan, where)
        (scratch / EGO_FILE).write_text(" ".join(edges) + "\n")
        try:
            os.rename(scratch, folder)
        except OSError:
            if not (folder / EGO_FILE).is_file():  # not another worker's finished copy
                raise
    finally:
        shutil.rmtree(scratch, ignore_errors=True)


_HEADER = re.compile(rb"<!-- generated on .*?-->\s*", re.DOTALL)


def _strip_header(path: Path) -> None:
    """Drop the tools' header comment (time of day and command line): same seed, same bytes."""
    path.write_bytes(_HEADER.sub(b"", path.read_bytes()))


_TL_LOGIC = re.compile(rb'(<tlLogic id=")([^"]+)("[^>]*?offset=")[^"]*(")')


def _offset_signals(net: Path, plan: MapRecipe) -> None:
    """Signal offsets drawn per map: a half cycle for about half the signals, a quarter for a
    quarter of them, none for the rest (netgenerate writes every offset as 0)."""
    rng = np.random.default_rng(np.random.SeedSequence([plan.map_seed, 0x6F6666]))  # "off"
    text = net.read_bytes()
    ids = sorted({m.group(2).decode() for m in _TL_LOGIC.finditer(text)})
    shift = {tls: float(rng.choice([0.0, 0.5, 0.5, 0.25])) * plan.cycle_s for tls in ids}
    net.write_bytes(
        _TL_LOGIC.sub(
            lambda m: (
                m.group(1)
                + m.group(2)
                + m.group(3)
                + f"{shift[m.group(2).decode()]:g}".encode()
                + m.group(4)
            ),
            text,
        )
    )


def ego_route(net_path: Path, plan: MapRecipe, where: str) -> list[str]:
    """An ego route from the fringe to the fringe across at least ``route_signals`` signalised
    junctions, drawn from the map seed among the shortest paths between fringe edges."""
    net = read_net(net_path)
    edges = [e for e in net.getEdges() if e.allows("passenger") and not e.isSpecial()]

    def dead_end(node: object) -> bool:
        neighbours = {e.getFromNode().getID() for e in node.getIncoming()}  # type: ignore[attr-defined]
        neighbours |= {e.getToNode().getID() for e in node.getOutgoing()}  # type: ignore[attr-defined]
        return len(neighbours) <= 1

    starts = [e for e in edges if dead_end(e.getFromNode())] or edges
    ends = [e for e in edges if dead_end(e.getToNode())] or edges
    rng = np.random.default_rng(np.random.SeedSequence([plan.map_seed, 0x65676F]))  # "ego"
    starts = [starts[i] for i in rng.permutation(len(starts))]
    tries = 0
    for start in starts:
        for j in rng.permutation(len(ends)):
            end = ends[j]
            if end.getFromNode() == start.getToNode() or end.getToNode() == start.getFromNode():
                continue
            tries += 1
            path, _cost = net.getShortestPath(start, end, vClass="passenger")
            if path:
                signals = sum(
                    1
                    for a, b in itertools.pairwise(path)
                    if any(c.getTLSID() for c in a.getConnections(b))
                )
                if signals >= plan.route_signals:
                    return [e.getID() for e in path]
            if tries >= _ROUTE_TRIES:
                break
        if tries >= _ROUTE_TRIES:
            break
    raise ScenarioError(
        f"{where}: no ego route crosses {plan.route_signals} signalised junctions "
        "(lower sumo.generate.route_signals, or give more junctions)"
    )
