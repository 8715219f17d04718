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
from typing import Any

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

GENERATOR_VERSION = b"generated-4"
"""Part of every map's hash: bump it when the recipe below changes what a seed builds."""
NET_FILE = "map.net.xml"
ROUTE_FILE = "traffic.rou.xml"
EGO_FILE = "ego-route.txt"
DEMAND_MARGIN_S = 120.0
"""Demand runs this much past the warm-up and the episode (the ego may wait to enter) [s]."""
MAP_ATTEMPTS = 4
"""Recipes tried per map seed before the map seed itself is refused."""
_MIN_FRINGE_M = 30.0  # the ego's first edge from the fringe at least this long [m]
_MIN_START_M = 80.0  # ... and where the map has no fringe, from anywhere [m]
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
    route_budget_s: float
    """The ego's route is at most this long at the speed limit (half the episode) [s]."""
    attempt: int = 0
    """A map seed whose first recipe gives no usable map (no ego route across enough signals,
    or a failed check) is drawn again: the next attempt's recipe, from the same seed."""
    green_s: int | None = dataclasses.field(default=None, repr=False)
    """The signals' green time (``--tls.green.time``, in place of ``cycle_s``) [s]; None: the
    greens fill the cycle."""
    tls_layout: str | None = dataclasses.field(default=None, repr=False)
    """netgenerate's ``--tls.layout``; None: its default (``opposites``)."""

    def key_text(self) -> str:
        """What the map's cache folder is named by (with the generator's and SUMO's versions):
        the recipe's repr, and the signal keys only where they are set, so a recipe without
        them keeps the folder (and the files) it had before they existed."""
        extra = "".join(
            f", {name}={getattr(self, name)!r}"
            for name in ("green_s", "tls_layout")
            if getattr(self, name) is not None
        )
        return repr(self)[:-1] + extra + ")"

    @property
    def tool_seed(self) -> int:
        """The ``--seed`` of netgenerate and randomTrips: the map seed, on a first attempt."""
        if self.attempt == 0:
            return self.map_seed
        entropy = np.random.SeedSequence([self.map_seed, self.attempt]).generate_state(1)
        return int(entropy[0]) % 2**31

    def rng(self, purpose: int) -> np.random.Generator:
        """A generator for one purpose (signal offsets, the ego's route) of this recipe."""
        return np.random.default_rng(np.random.SeedSequence([self.map_seed, self.attempt, purpose]))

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
            *(
                ["--tls.cycle.time", str(self.cycle_s)]
                if self.green_s is None
                else ["--tls.green.time", str(self.green_s)]
            ),
            *([] if self.tls_layout is None else ["--tls.layout", self.tls_layout]),
            "--seed",
            str(self.tool_seed),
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
            str(self.tool_seed),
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
        again = f" (attempt {self.attempt + 1})" if self.attempt else ""
        timing = f"{self.cycle_s} s" if self.green_s is None else f"{self.green_s} s greens"
        layout = "" if self.tls_layout is None else f" ({self.tls_layout})"
        return (
            f"map seed {self.map_seed}{again}: {self.kind} of {self.junctions}, "
            f"{self.lanes} lane(s){turns}, {self.speed_mps:.1f} m/s, "
            f"{self.signal_type} signals {timing}{layout}, "
            f"a departure every {self.trip_period_s:.1f} s"
        )


def recipe(
    generate: GenerateConfig,
    map_seed: int,
    demand_end_s: float,
    route_budget_s: float,
    attempt: int = 0,
) -> MapRecipe:
    """The map of ``map_seed``: every range of ``generate`` drawn from its own generator."""
    rng = np.random.default_rng(np.random.SeedSequence([map_seed, attempt, 0x6D6170]))  # "map"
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
        route_budget_s=route_budget_s,
        attempt=attempt,
        # drawn after every other key, and only where asked: a recipe without them stays
        green_s=(
            None
            if generate.green_s is None
            else int(rng.integers(generate.green_s[0], generate.green_s[1] + 1))
        ),
        tls_layout=str(rng.choice(list(generate.tls_layouts))) if generate.tls_layouts else None,
    )


def map_scenario(family: Scenario, map_seed: int) -> Scenario:
    """The plain SUMO scenario of one map of ``family``: its files built (or found in the cache)
    and checked; its other settings are the family's. A recipe that gives no usable map is
    remembered as such (``*.failed``) and the next attempt's is tried, up to ``MAP_ATTEMPTS``."""
    sumo = family.sumo
    assert sumo is not None and sumo.generate is not None, "not a generated scenario"
    end_s = (sumo.begin_s or 0.0) + sumo.warmup_s + family.episode.duration_s + DEMAND_MARGIN_S
    failures = []
    for attempt in range(MAP_ATTEMPTS):
        budget_s = family.episode.duration_s / 2.0
        plan = recipe(sumo.generate, map_seed, end_s, budget_s, attempt)
        try:
            return _checked_map(family, plan)
        except ScenarioError as error:
            failures.append(str(error))
    raise ScenarioError(
        f"{family.path}: map seed {map_seed}: no usable map in {MAP_ATTEMPTS} attempts "
        f"(the last: {failures[-1]})"
    )


def map_folder(scenario: Scenario) -> Path | None:
    """The cache folder of a generated map's files where ``scenario`` is one that passed the
    validation pass with its settings (``map_scenario``), else None. Its files are
    content-addressed: never changed once the folder is in place."""
    folder = scenario.path.parent
    if folder.parent != cache_dir() / "generated":
        return None
    return folder if (folder / f"checked-{_settings(scenario)}").is_file() else None


def _settings(concrete: Scenario) -> str:
    """The digest of a map scenario's settings that its validation mark is named by."""
    return _digest([repr((concrete.sumo, concrete.episode)).encode()])


def _checked_map(family: Scenario, plan: MapRecipe) -> Scenario:
    sumo = family.sumo
    assert sumo is not None
    key = _digest([GENERATOR_VERSION, _sumo_version().encode(), plan.key_text().encode()])
    folder = cache_dir() / "generated" / key
    where = f"{family.path}: {plan.describe()}"
    failed = folder.parent / f"{key}.failed"
    if failed.is_file():
        raise ScenarioError(failed.read_text().strip())
    if not (folder / EGO_FILE).is_file():
        try:
            _build(plan, folder, where)
        except ScenarioError as error:
            _remember(failed, str(error))
            raise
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
    settings = _settings(concrete)
    checked, refused = folder / f"checked-{settings}", folder / f"failed-{settings}"
    if refused.is_file():
        raise ScenarioError(refused.read_text().strip())
    if not checked.is_file():
        from drive_rl.traffic.map_check import check_map

        try:
            check_map(concrete)
        except ScenarioError as error:
            _remember(refused, f"{where}: {error}")
            raise ScenarioError(f"{where}: {error}") from None
        checked.touch()
    return concrete


def _remember(path: Path, message: str) -> None:
    """Keep why a recipe gave no usable map (atomically: workers may race on it)."""
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=".tmp-")
    with os.fdopen(fd, "w") as stream:
        stream.write(message + "\n")
    os.replace(tmp, path)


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
_PROGRAM = re.compile(rb'<tlLogic id="([^"]+)".*?</tlLogic>', re.DOTALL)
_DURATION = re.compile(rb'<phase duration="([0-9.]+)"')


def _offset_signals(net: Path, plan: MapRecipe) -> None:
    """Signal offsets drawn per map: a half cycle for about half the signals, a quarter for a
    quarter of them, none for the rest (netgenerate writes every offset as 0). The cycle is
    the drawn ``cycle_s``, or with a drawn green time each program's own."""
    rng = plan.rng(0x6F6666)  # "off"
    text = net.read_bytes()
    ids = sorted({m.group(2).decode() for m in _TL_LOGIC.finditer(text)})
    cycle = dict.fromkeys(ids, float(plan.cycle_s))
    if plan.green_s is not None:
        for m in _PROGRAM.finditer(text):
            cycle[m.group(1).decode()] = sum(float(d) for d in _DURATION.findall(m.group(0)))
    shift = {tls: float(rng.choice([0.0, 0.5, 0.5, 0.25])) * cycle[tls] for tls in ids}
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
    junctions, drawn from the map seed among the shortest paths between fringe edges: no
    turning back, and no longer than ``route_budget_s`` at the speed limit."""
    net = read_net(net_path)
    edges = [e for e in net.getEdges() if e.allows("passenger") and not e.isSpecial()]

    def heading(edge: Any) -> tuple[float, float]:
        (x0, y0), (x1, y1) = edge.getFromNode().getCoord()[:2], edge.getToNode().getCoord()[:2]
        return x1 - x0, y1 - y0

    def dead_end(node: Any) -> bool:
        """The fringe, where a street leaves the map: a dead end, or a node whose one way out
        leads back where its one way in came from (not a turn lane's split, which leads on)."""
        incoming = [e for e in node.getIncoming() if not e.getID().startswith(":")]
        outgoing = [e for e in node.getOutgoing() if not e.getID().startswith(":")]
        if str(node.getType()) == "dead_end" or len(incoming) + len(outgoing) == 1:
            return True
        if len(incoming) != 1 or len(outgoing) != 1:
            return False
        (ax, ay), (bx, by) = heading(incoming[0]), heading(outgoing[0])
        return ax * bx + ay * by < 0.0

    # The ego enters at speed: a start edge long enough to stop on before its first signal (a
    # turn lane's short piece before a junction is not one: SUMO refuses to insert there).
    fringe = [e for e in edges if dead_end(e.getFromNode()) and e.getLength() >= _MIN_FRINGE_M]
    starts = fringe or [e for e in edges if e.getLength() >= _MIN_START_M]
    ends = [e for e in edges if dead_end(e.getToNode())] or edges
    rng = plan.rng(0x65676F)  # "ego"
    starts = [starts[i] for i in rng.permutation(len(starts))]
    tries = 0
    for start in starts:
        for j in rng.permutation(len(ends)):
            end = ends[j]
            if end.getFromNode() == start.getToNode() or end.getToNode() == start.getFromNode():
                continue
            tries += 1
            path, _cost = net.getShortestPath(start, end, vClass="passenger")
            turns_back = any(
                c.getDirection() in "tT"  # a turnaround at a junction
                for a, b in itertools.pairwise(path or ())
                for c in a.getConnections(b)
            )
            too_long = sum(e.getLength() for e in path or ()) > plan.speed_mps * plan.route_budget_s
            if path and not turns_back and not too_long:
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
