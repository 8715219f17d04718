"""A SUMO scenario folder turned into checked inputs for ``sumo``: files, options, ego route.

Shared by the backend (``sumo.py``) and ``drive-rl scenario check`` (``checks.py``); it imports
no libsumo. Everything a user wrote is read here and only here, with these guarantees:

- Every path stays inside the scenario folder (also the ones named inside a ``.sumocfg``).
- Every XML file is parsed with expat before SUMO sees it: a ``<!DOCTYPE`` (the only way to declare
  an entity, so the only way to an entity bomb or an external entity) is refused, and broken XML is
  reported with file, line and column. SUMO's own parser (xerces) would expand the entities.
- Output options (in a ``.sumocfg`` or in ``extra_args``) never reach SUMO: a ``.sumocfg`` can
  name output files anywhere, and SUMO writes them with exit code 0.
- ``netconvert`` output and generated flows go to a cache folder keyed by a hash of their inputs
  (``$DRIVE_RL_CACHE``, else ``$XDG_CACHE_HOME/drive-rl`` or ``~/.cache/drive-rl``), never into
  the scenario folder.
- libsumo only says "Process Error" about a bad input; so ``sumo``/``netconvert`` run as
  subprocesses first and their first ``Error:`` (with file, line and column) becomes the message.
"""

from __future__ import annotations

import contextlib
import functools
import hashlib
import itertools
import os
import re
import signal
import subprocess
import sys
import tempfile
import threading
import time
import xml.parsers.expat
from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from drive_rl.config import Scenario, SumoSection
from drive_rl.errors import ScenarioError

EGO_ID = "drive_rl_ego"
EGO_ROUTE_ID = "drive_rl_ego_route"
EGO_TYPE_ID = "drive_rl_ego_type"
_MAX_XML_BYTES = 512 * 1024 * 1024  # a real city network is tens of MB; beyond this, refuse
LARGE_XML_BYTES = 32 * 1024 * 1024
"""A SUMO file this large is announced on stderr as it is read (a 200 MB route file takes
minutes to check, which looked like a hang)."""

# Options drive-rl sets itself (or that would bypass the path checks): refused in extra_args,
# dropped from a .sumocfg.
_OWNED_OPTIONS = {
    "net-file",
    "n",
    "route-files",
    "r",
    "additional-files",
    "a",
    "configuration-file",
    "c",
    "step-length",
    "seed",
    "random",
    "collision.action",
    "begin",
    "b",
    "end",
    "e",
    "remote-port",
    "num-clients",
    "start",
    "quit-on-end",
    "step-method.ballistic",
    "load-state",
    "load-state.offset",
}
# Options that write files (or open a port): any "*output*", the log files, "save-*" (state,
# configuration), the output prefix, TraCI's port, GUI settings.
_OUTPUT_OPTION = re.compile(r"output|(^|-)log($|-|\.)|^save|prefix|^remote-port$|^gui|^write|dump")


def cache_dir() -> Path:
    """Where generated networks and flows are kept (content-addressed, safe to delete)."""
    env = os.environ.get("DRIVE_RL_CACHE")
    if env:
        return Path(env)
    xdg = os.environ.get("XDG_CACHE_HOME")
    return (Path(xdg) if xdg else Path.home() / ".cache") / "drive-rl"


@functools.cache  # (it looks the file up on disk: once per process, not at every reset)
def sumo_binary(name: str) -> str:
    import sumolib

    return str(sumolib.checkBinary(name))


# --- safe XML ----------------------------------------------------------------------------------
def _parse_xml(path: Path, where: str, on_element: Any) -> None:
    """Parse ``path`` with expat, calling ``on_element(tag, attributes, line)``; refuse any
    DOCTYPE/entity declaration. ``where`` names the scenario key that led here."""
    if not path.is_file():
        raise ScenarioError(f"{where}: no such file {path}")
    size = path.stat().st_size
    if size > _MAX_XML_BYTES:
        raise ScenarioError(f"{path}: {size} bytes is too large for a SUMO file")
    if path.suffix == ".gz":
        raise ScenarioError(f"{path}: compressed SUMO files are not supported; unpack it")
    if size >= LARGE_XML_BYTES:  # tens of seconds of reading: say what is going on
        print(f"reading {path.name} ({size / 2**20:.0f} MB) ...", file=sys.stderr, flush=True)
    parser = xml.parsers.expat.ParserCreate()
    parser.SetParamEntityParsing(xml.parsers.expat.XML_PARAM_ENTITY_PARSING_NEVER)

    def refuse(*_: Any) -> None:
        raise ScenarioError(
            f"{path} line {parser.CurrentLineNumber}: a <!DOCTYPE> or entity declaration is "
            "refused (entities can expand without bound or read other files)"
        )

    parser.StartDoctypeDeclHandler = refuse
    parser.EntityDeclHandler = refuse
    parser.ExternalEntityRefHandler = refuse  # type: ignore[assignment]
    parser.StartElementHandler = lambda tag, attributes: on_element(
        tag, attributes, parser.CurrentLineNumber
    )
    try:
        with path.open("rb") as stream:
            parser.ParseFile(stream)
    except xml.parsers.expat.ExpatError as error:
        message = xml.parsers.expat.ErrorString(error.code)
        raise ScenarioError(
            f"{path} line {error.lineno} column {error.offset + 1}: malformed XML: {message}"
            f"{_not_utf8_hint(path, error.lineno)}"
        ) from None


def _not_utf8_hint(path: Path, line: int) -> str:
    """Why expat found an invalid token, where the line's bytes are not UTF-8 (a file saved as
    Latin-1 that declares no encoding, which XML then takes for UTF-8); else nothing."""
    with path.open("rb") as stream:
        for number, raw in enumerate(stream, 1):
            if number == line:
                try:
                    raw.decode("utf-8")
                except UnicodeDecodeError as bad:
                    return (
                        f" (not UTF-8: byte 0x{raw[bad.start]:02x}; save the file as UTF-8, or "
                        'declare its encoding: <?xml version="1.0" encoding="ISO-8859-1"?>)'
                    )
                return ""
    return ""


def iter_xml(path: Path, where: str) -> Iterator[tuple[str, dict[str, str], int]]:
    """(tag, attributes, line) of every element of ``path``, refusing DOCTYPE/entity XML.

    Parsed once per file version (route files are read by several checks)."""
    stat = path.stat() if path.is_file() else None
    key = (str(path), stat.st_mtime_ns, stat.st_size) if stat else None
    if key is None or key not in _ELEMENTS:
        found: list[tuple[str, dict[str, str], int]] = []
        _parse_xml(path, where, lambda *element: found.append(element))
        if key is not None:
            while len(_ELEMENTS) >= 8:  # a few files only: route files can be large
                del _ELEMENTS[next(iter(_ELEMENTS))]
            _ELEMENTS[key] = tuple(found)
        return iter(found)
    return iter(_ELEMENTS[key])


_ELEMENTS: dict[tuple[str, int, int], tuple[tuple[str, dict[str, str], int], ...]] = {}


def check_xml(path: Path, where: str, roots: Sequence[str] = ()) -> None:
    """Refuse broken or DOCTYPE/entity XML without keeping its elements (networks are large);
    with ``roots``, also a file of another known kind (see :func:`check_root`)."""
    found: list[str] = []

    def on_element(tag: str, _attributes: dict[str, str], _line: int) -> None:
        if not found:
            found.append(tag)

    _parse_xml(path, where, on_element)
    if roots:
        check_root(path, found[0] if found else "", where, roots)


_ROOT_KINDS = {
    "nodes": "a netconvert node file",
    "edges": "a netconvert edge file",
    "connections": "a netconvert connection file",
    "types": "a netconvert edge-type file",
    "net": "a SUMO network",
    "routes": "a route file",
    "additional": "an additional file",
    "configuration": "a SUMO configuration",
    "sumoConfiguration": "a SUMO configuration",
    "netconvertConfiguration": "a netconvert configuration",
    "netgenerateConfiguration": "a netgenerate configuration",
}
"""Root elements that say what kind of SUMO file a file is; SUMO and netconvert read elements
by name whatever the root, so a file of another kind is ignored without a word (a node file
given as routes: no traffic at all)."""


def check_root(path: Path, root: str, where: str, accepted: Sequence[str]) -> None:
    """Refuse a file whose root element marks it as another kind than ``accepted`` (the first
    is the expected kind); a root element not in ``_ROOT_KINDS`` is left to SUMO."""
    if root in _ROOT_KINDS and root not in accepted:
        raise ScenarioError(
            f"{where}: {path.name} is {_ROOT_KINDS[root]} (root element <{root}>), not "
            f"{_ROOT_KINDS[accepted[0]]} (<{accepted[0]}>)"
        )


def root_element(path: Path, where: str) -> str:
    """The tag of the root element of ``path`` ("" for a document without one)."""
    return next((tag for tag, _, _ in iter_xml(path, where)), "")


# --- options -----------------------------------------------------------------------------------
def is_output_option(name: str) -> bool:
    return _OUTPUT_OPTION.search(name.lstrip("-").lower()) is not None


def _split_paths(value: str) -> list[str]:
    return [p for p in re.split(r"[,\s]+", value.strip()) if p]


@dataclass(frozen=True)
class SumoConfigFile:
    """What a user's ``.sumocfg`` contributes once its output options are dropped."""

    net: Path | None
    routes: tuple[Path, ...]
    additional: tuple[Path, ...]
    options: tuple[str, ...]
    """Other options, as ``--name value`` pairs."""
    dropped: tuple[str, ...]
    """Options left out: outputs and the ones drive-rl sets itself."""
    begin_s: float | None = None
    """Its ``<begin>`` (drive-rl passes it on itself, as ``--begin``)."""


def read_sumocfg(scenario: Scenario, relative: str) -> SumoConfigFile:
    path = scenario.resolve(relative, "sumo.sumocfg")
    net: Path | None = None
    routes: list[Path] = []
    additional: list[Path] = []
    options: list[str] = []
    dropped: list[str] = []
    begin_s: float | None = None
    elements = list(iter_xml(path, f"{scenario.path}: sumo.sumocfg"))
    gui_only = _gui_only_lines(path)
    for tag, attributes, line in elements:
        if "value" not in attributes:
            continue
        if line in gui_only:  # sumo-gui's options (osg-view, gui-settings-file ...)
            dropped.append(tag)
            continue
        value = attributes["value"]
        if tag.endswith("-file") or tag.endswith("-files"):
            if is_output_option(tag):
                dropped.append(tag)
                continue
            files = []
            for item in _split_paths(value):
                where = f"{path} line {line}: {tag}"
                inside = (path.parent / item).resolve()
                if not inside.is_relative_to(scenario.folder.resolve()):
                    raise ScenarioError(f"{where}: path {item!r} leaves the scenario folder")
                if not inside.is_file():
                    raise ScenarioError(f"{where}: no such file {item!r}")
                files.append(inside)
            if tag == "net-file":
                net = files[0] if files else None
            elif tag == "route-files":
                routes.extend(files)
            elif tag == "additional-files":
                additional.extend(files)
            else:
                dropped.append(tag)  # weights, states ...: not part of drive-rl's contract
            continue
        if tag in ("begin", "b"):
            try:
                begin_s = _sumo_time_s(value)
            except ValueError:
                raise ScenarioError(
                    f"{path} line {line}: begin: {value!r} is not a time in seconds"
                ) from None
            continue
        if tag in _OWNED_OPTIONS or is_output_option(tag):
            dropped.append(tag)
            continue
        options.extend([f"--{tag}", value])
    if net is None:
        raise ScenarioError(f"{path}: no net-file in this .sumocfg")
    return SumoConfigFile(
        net, tuple(routes), tuple(additional), tuple(options), tuple(dropped), begin_s
    )


def _gui_only_lines(path: Path) -> set[int]:
    """Lines of the elements inside a ``.sumocfg``'s ``<gui_only>`` section (already checked
    to be safe XML by :func:`iter_xml`)."""
    parser = xml.parsers.expat.ParserCreate()
    depth: list[str] = []
    found: set[int] = set()

    def start(tag: str, _attributes: dict[str, str]) -> None:
        if "gui_only" in depth:
            found.add(parser.CurrentLineNumber)
        depth.append(tag)

    parser.StartElementHandler = start
    parser.EndElementHandler = lambda _tag: depth.pop()
    with path.open("rb") as stream:
        parser.ParseFile(stream)
    return found


def _sumo_time_s(value: str) -> float:
    """A SUMO time value: seconds, or ``H:M:S`` / ``D:H:M:S``."""
    parts = [float(p) for p in value.strip().split(":")]
    if not parts or len(parts) > 4 or any(p != p or p < 0 for p in parts):  # NaN or negative
        raise ValueError(value)
    seconds = 0.0
    for part, scale in zip(reversed(parts), (1.0, 60.0, 3600.0, 86400.0), strict=False):
        seconds += part * scale
    return seconds


# Elements of additional (and route) files that write a file: detectors, mean data, probes.
_WRITERS = {
    "edgeData",
    "laneData",
    "edgeRelation",
    "tazRelation",
    "meanData",
    "inductionLoop",
    "e1Detector",
    "instantInductionLoop",
    "laneAreaDetector",
    "e2Detector",
    "entryExitDetector",
    "e3Detector",
    "routeProbe",
    "vTypeProbe",
    "calibrator",
}


def refuse_output_elements(path: Path, where: str) -> None:
    """SUMO files can write outputs themselves (``<edgeData file="../../x.xml"/>``): refused."""
    for tag, attributes, line in iter_xml(path, where):
        written = (
            attributes.get("output")
            or (attributes.get("file") if tag in _WRITERS else None)
            or (attributes.get("dest") if tag == "timedEvent" else None)  # SaveTLSStates ...
        )
        if written:
            raise ScenarioError(
                f"{path} line {line}: <{tag}> writes the file {written!r}; "
                "drive-rl runs SUMO without outputs (remove it)"
            )


def check_extra_args(sumo: SumoSection, source: Path) -> tuple[str, ...]:
    for i, arg in enumerate(sumo.extra_args):
        if arg.startswith("-"):
            name = arg.lstrip("-").split("=", 1)[0]
            if name in ("begin", "b"):
                raise ScenarioError(
                    f"{source}: sumo.extra_args[{i}]: {arg!r} is refused: set sumo.begin_s "
                    "(the warm-up counts from it)"
                )
            if name in _OWNED_OPTIONS or is_output_option(name):
                raise ScenarioError(
                    f"{source}: sumo.extra_args[{i}]: {arg!r} is refused "
                    "(drive-rl sets it, or it writes files)"
                )
            if name.endswith("-file") or name.endswith("-files"):
                raise ScenarioError(
                    f"{source}: sumo.extra_args[{i}]: {arg!r} is refused: name files with the "
                    "[sumo] keys (routes, additional), whose paths are checked"
                )
    return sumo.extra_args


# --- SUMO's tools as subprocesses --------------------------------------------------------------
def first_sumo_error(output: str) -> str:
    """SUMO's first ``Error:`` with its ``In file`` / ``At line/column`` lines, as one line."""
    lines = output.splitlines()
    for i, line in enumerate(lines):
        if line.startswith("Error:"):
            message = line[len("Error:") :].strip()
            file = position = ""
            for extra in lines[i + 1 :]:
                if not extra.startswith(" "):
                    break
                extra = extra.strip()
                if extra.startswith("In file"):
                    file = extra[len("In file") :].strip().strip("'")
                elif extra.startswith("At line/column"):
                    where = extra[len("At line/column") :].strip().rstrip(".")
                    line_no, _, column = where.partition("/")
                    position = f" line {line_no} column {column}"
                else:
                    message += " " + extra
            return f"{file}{position}: {message}" if file else message
    tail = " ".join(line.strip() for line in lines[-3:] if line.strip())
    return tail or "failed without a message"


class _StopSignalsHeld:
    """SIGINT and SIGTERM held back (recorded, not raised) until :meth:`release`, while a tool
    runs: one raised inside ``Popen()`` after the fork, or inside ``kill()`` before the signal
    was sent, left the child to no one (an orphaned ``sumo`` ran on; seen in CI). A signal mask
    cannot do this: a process-wide signal goes to another thread that does not block it, and
    the main thread's handler runs all the same. Python's handlers run only in the main
    thread, so elsewhere nothing is raised and nothing is held."""

    def __init__(self) -> None:
        self.caught: list[int] = []
        self.previous: dict[int, Any] = {}
        if threading.current_thread() is threading.main_thread():
            for signum in (signal.SIGINT, signal.SIGTERM):
                self.previous[signum] = signal.signal(signum, self._hold)

    def _hold(self, signum: int, frame: Any) -> None:
        self.caught.append(signum)

    def release(self) -> None:
        """The handlers back, then what arrived meanwhile raised through them."""
        for signum, handler in self.previous.items():
            signal.signal(signum, handler)
        self.previous = {}
        for signum in self.caught:
            signal.raise_signal(signum)


def run_tool(
    args: Sequence[str], what: str, timeout_s: float = 600.0, inputs: Sequence[Path] = ()
) -> str:
    """Run ``sumo`` or ``netconvert``; a failure becomes a one-line :class:`ScenarioError`.

    The working directory is a fresh temporary folder: a relative output that slipped through
    would land there and vanish, never in the user's folder."""
    env = dict(os.environ)
    env.setdefault("SUMO_HOME", str(Path(sumo_binary("sumo")).resolve().parents[1]))
    with tempfile.TemporaryDirectory(prefix="drive-rl-sumo-") as scratch:
        held = _StopSignalsHeld()
        try:
            process = subprocess.Popen(
                list(args),
                cwd=scratch,
                env=env,
                stdin=subprocess.DEVNULL,
                stdout=subprocess.PIPE,
                stderr=subprocess.PIPE,
                text=True,
            )
            deadline = time.monotonic() + timeout_s
            while True:  # in slices, so a held Ctrl-C or SIGTERM is seen within 0.1 s
                try:
                    stdout, stderr = process.communicate(timeout=0.1)
                    break
                except subprocess.TimeoutExpired:
                    if held.caught or time.monotonic() > deadline:
                        process.kill()
                        process.communicate()
                        break
        finally:
            held.release()  # what was held is raised now, the tool gone
        if process.returncode < 0 and time.monotonic() > deadline:
            raise ScenarioError(f"{what}: {Path(args[0]).name} took more than {timeout_s:g} s")
    output = stdout + "\n" + stderr
    if process.returncode != 0:
        message = first_sumo_error(output)
        if inputs and not any(str(p) in message for p in inputs):
            # Many of SUMO's messages name no file; say which ones it was reading.
            message += f" (reading {', '.join(p.name for p in inputs)})"
        raise ScenarioError(f"{what}: {Path(args[0]).name}: {message}")
    return output


def _sumo_version() -> str:
    from importlib.metadata import PackageNotFoundError, version

    try:
        return version("eclipse-sumo")
    except PackageNotFoundError:
        return sumo_binary("netconvert")


def _digest(parts: Sequence[bytes]) -> str:
    sha = hashlib.sha256()
    for part in parts:
        sha.update(len(part).to_bytes(8, "little"))
        sha.update(part)
    return sha.hexdigest()[:24]


def _write_cached(target: Path, produce: Any) -> Path:
    """Create ``target`` once via ``produce(tmp_path)``, atomically (temp file + os.replace)."""
    if target.is_file():
        return target
    target.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=target.parent, prefix=".tmp-", suffix=target.suffix)
    os.close(fd)
    try:
        produce(Path(tmp))
        os.replace(tmp, target)
    finally:
        if os.path.exists(tmp):
            os.unlink(tmp)
    return target


def compile_network(scenario: Scenario) -> Path:
    """``netconvert`` the plain node/edge(/connection/type) files; cached by content hash."""
    sumo = scenario.sumo
    assert sumo is not None and sumo.nodes is not None and sumo.edges is not None
    inputs = [
        ("--node-files", "nodes", sumo.nodes),
        ("--edge-files", "edges", sumo.edges),
        ("--connection-files", "connections", sumo.connections),
        ("--type-files", "types", sumo.types),
    ]
    args: list[str] = []
    contents = [b"netconvert-1"]
    for flag, key, relative in inputs:
        if relative is None:
            continue
        path = scenario.resolve(relative, f"sumo.{key}")
        check_xml(path, f"{scenario.path}: sumo.{key}", roots=(key,))
        args += [flag, str(path)]
        contents += [flag.encode(), path.read_bytes()]
    binary = sumo_binary("netconvert")
    contents.append(_sumo_version().encode())  # a new netconvert may write another network
    target = cache_dir() / "net" / f"{_digest(contents)}.net.xml"

    def produce(tmp: Path) -> None:
        run_tool(
            [binary, *args, "--output-file", str(tmp), "--no-warnings", "true"],
            str(scenario.path),
        )

    return _write_cached(target, produce)


# --- the network and the ego's route -----------------------------------------------------------
def read_net(path: Path) -> Any:
    """The network as a sumolib ``Net`` (read once per file version; callers do not change it)."""
    stat = path.stat() if path.is_file() else None
    return _read_net(str(path), stat.st_mtime_ns if stat else 0, stat.st_size if stat else 0)


@functools.lru_cache(maxsize=4)
def _read_net(path: str, _mtime_ns: int, _size: int) -> Any:
    import sumolib

    check_xml(Path(path), path)
    return sumolib.net.readNet(path, withInternal=True, withPrograms=True)


def route_ids(route_files: Sequence[Path]) -> dict[str, tuple[Path, int, tuple[str, ...]]]:
    """Named routes of the route files: id -> (file, line, edges)."""
    found: dict[str, tuple[Path, int, tuple[str, ...]]] = {}
    for path in route_files:
        for tag, attributes, line in iter_xml(path, str(path)):
            if tag == "route" and "id" in attributes:
                found[attributes["id"]] = (path, line, tuple(attributes.get("edges", "").split()))
    return found


def check_route_edges(route_files: Sequence[Path], net: Any) -> None:
    """Every edge a route, trip or flow names exists (SUMO's message names no file)."""
    for path in route_files:
        for tag, attributes, line in iter_xml(path, str(path)):
            names: list[str] = []
            if tag == "route":
                names = attributes.get("edges", "").split()
            elif tag in ("trip", "flow", "vehicle"):
                names = [attributes[k] for k in ("from", "to") if k in attributes]
                names += attributes.get("via", "").split()
            for name in names:
                if not net.hasEdge(name):
                    owner = attributes.get("id", "?")
                    raise ScenarioError(
                        f"{path} line {line}: {tag} {owner!r} uses unknown edge {name!r}"
                    )


def _straight_on(net: Any, start: Any, limit: int = 200) -> list[Any]:
    """From ``start``, follow the straight-on connection (else the widest) until the road ends."""
    edges = [start]
    seen = {start.getID()}
    while len(edges) < limit:
        outgoing = edges[-1].getOutgoing()  # {edge: [connections]}
        candidates = [e for e in outgoing if e.getID() not in seen and not e.isSpecial()]
        if not candidates:
            break
        straight = [e for e in candidates if any(c.getDirection() == "s" for c in outgoing[e])]
        nxt = max(straight or candidates, key=lambda e: (e.getLaneNumber(), e.getID()))
        edges.append(nxt)
        seen.add(nxt.getID())
    return edges


EGO_VCLASS = "passenger"
"""The ego's vehicle class: its type is a copy of SUMO's ``DEFAULT_VEHTYPE`` (traffic/sumo.py)."""


def ego_route(scenario: Scenario, net: Any, route_files: Sequence[Path]) -> tuple[str, ...]:
    """The ego's edges, checked: known edges, each connected to the next."""
    sumo = scenario.sumo
    assert sumo is not None
    source = scenario.path
    if sumo.ego_route is not None:
        routes = route_ids(route_files)
        if sumo.ego_route not in routes:
            known = ", ".join(sorted(routes)) or "none"
            raise ScenarioError(
                f"{source}: sumo.ego_route: no route {sumo.ego_route!r} in the "
                f"route files (routes: {known})"
            )
        edges = routes[sumo.ego_route][2]
        key = "sumo.ego_route"
    elif sumo.ego_edges:
        edges = sumo.ego_edges
        key = "sumo.ego_edges"
    else:
        key = "sumo.ego_start_edge"
        assert sumo.ego_start_edge is not None
        for name, value in (
            ("ego_start_edge", sumo.ego_start_edge),
            ("ego_end_edge", sumo.ego_end_edge),
        ):
            if value is not None and not net.hasEdge(value):
                raise ScenarioError(f"{source}: sumo.{name}: unknown edge {value!r}")
        start = net.getEdge(sumo.ego_start_edge)
        if sumo.ego_end_edge is None:
            edges = tuple(e.getID() for e in _straight_on(net, start))
        else:
            path, _cost = net.getShortestPath(
                start, net.getEdge(sumo.ego_end_edge), vClass=EGO_VCLASS
            )
            if not path:
                raise ScenarioError(
                    f"{source}: sumo.ego_end_edge: no route from edge "
                    f"{sumo.ego_start_edge!r} to {sumo.ego_end_edge!r}"
                )
            edges = tuple(e.getID() for e in path)
    if not edges:
        raise ScenarioError(f"{source}: {key}: the ego's route has no edges")
    for name in edges:
        if not net.hasEdge(name):
            raise ScenarioError(f"{source}: {key}: unknown edge {name!r}")
    for name in edges:
        edge = net.getEdge(name)
        if not edge.allows(EGO_VCLASS):
            allowed = sorted(set().union(*(lane.getPermissions() for lane in edge.getLanes())))
            shown = ", ".join(allowed[:6]) + (", ..." if len(allowed) > 6 else "")
            raise ScenarioError(
                f"{source}: {key}: edge {name!r} is closed to the ego (a {EGO_VCLASS} car): "
                f"its lanes allow {shown or 'no vehicle class'}"
            )
    for a, b in itertools.pairwise(edges):
        links = net.getEdge(a).getOutgoing().get(net.getEdge(b), [])
        if not any(
            c.getFromLane().allows(EGO_VCLASS) and c.getToLane().allows(EGO_VCLASS) for c in links
        ):
            raise ScenarioError(
                f"{source}: {key}: the ego's route is not connected: no "
                f"connection from edge {a!r} to {b!r}"
                + (f" that a {EGO_VCLASS} car may use" if links else "")
            )
    return tuple(edges)


def traffic_flows(scenario: Scenario, net: Any, edges: Sequence[str]) -> Path:
    """Flows along the ego's route from ``traffic_vph_per_lane`` (no route files given)."""
    sumo = scenario.sumo
    assert sumo is not None
    lanes = net.getEdge(edges[0]).getLaneNumber()
    rate_vps = sumo.traffic_vph_per_lane * lanes / 3600.0
    text = (
        '<?xml version="1.0" encoding="UTF-8"?>\n<routes>\n'
        '    <vType id="car" vClass="passenger" speedFactor="normc(1.0,0.1,0.7,1.3)"'
        ' sigma="0.5" probability="0.8"/>\n'
        '    <vType id="truck" vClass="truck" length="12.0" accel="1.0" maxSpeed="25.0"'
        ' probability="0.2"/>\n'
        '    <vTypeDistribution id="mix" vTypes="car truck"/>\n'
        f'    <route id="drive_rl_traffic" edges="{" ".join(edges)}"/>\n'
        '    <flow id="traffic" type="mix" route="drive_rl_traffic" begin="0" end="86400"'
        f' period="exp({rate_vps:.6f})" departLane="random" departSpeed="desired"/>\n'
        "</routes>\n"
    )
    target = cache_dir() / "flows" / f"{_digest([b'flows-1', text.encode()])}.rou.xml"
    return _write_cached(target, lambda tmp: tmp.write_text(text))


FILE_LIST_ARG_LIMIT = 32 * 1024
"""Route and additional file lists longer than this [characters] go to SUMO in a configuration
file, not on its command line: Linux refuses one argument over 128 KiB (``Argument list too
long``), and a scenario of a city's demand can have thousands of route files."""


def _file_lists_config(lists: dict[str, str]) -> Path:
    """A ``.sumocfg`` holding only the file lists (cached by its content), which SUMO reads
    beside the options of its command line."""
    from xml.sax.saxutils import quoteattr

    entries = "".join(
        f"        <{option} value={quoteattr(value)}/>\n"
        for option, value in lists.items()
        if value
    )
    text = f"<configuration>\n    <input>\n{entries}    </input>\n</configuration>\n"
    target = cache_dir() / "file-lists" / f"{_digest([b'file-lists-1', text.encode()])}.sumocfg"
    return _write_cached(target, lambda tmp: tmp.write_text(text, encoding="utf-8"))


# --- all of it together ------------------------------------------------------------------------
@dataclass(frozen=True)
class SumoInputs:
    """Checked, absolute inputs of one SUMO scenario."""

    net: Path
    routes: tuple[Path, ...]
    additional: tuple[Path, ...]
    options: tuple[str, ...]
    """Options from the .sumocfg and ``extra_args``."""
    ego_edges: tuple[str, ...]
    dropped: tuple[str, ...] = ()
    """Options of a .sumocfg that were left out (outputs, and the ones drive-rl sets)."""
    begin_s: float = 0.0
    """SUMO's start time: ``sumo.begin_s``, else the .sumocfg's ``<begin>``, else 0 [s]."""

    def sumo_args(self, seed: int, step_length_s: float) -> list[str]:
        """The ``sumo`` command line, binary first; the same for the checks and libsumo."""
        args = [sumo_binary("sumo"), "--net-file", str(self.net)]
        lists = {
            "route-files": ",".join(str(p) for p in self.routes),
            "additional-files": ",".join(str(p) for p in self.additional),
        }
        if sum(len(value) for value in lists.values()) > FILE_LIST_ARG_LIMIT:
            args += ["--configuration-file", str(_file_lists_config(lists))]
        else:
            for option, value in lists.items():
                if value:
                    args += [f"--{option}", value]
        args += list(self.options)
        args += [
            "--step-length",
            repr(step_length_s),
            "--seed",
            str(seed),
            # SUMO's default teleports crashed vehicles away: the crash would look like progress.
            "--collision.action",
            "warn",
            "--collision.check-junctions",
            "true",
            # Only physical contact is a collision (SUMO's default counts a gap below minGap).
            "--collision.mingap-factor",
            "0",
            "--no-step-log",
            "true",
            "--no-warnings",
            "true",
            "--begin",
            repr(self.begin_s),
        ]
        return args


def prepare(scenario: Scenario, checked: bool = False) -> SumoInputs:
    """Check every file of a SUMO scenario and work out its ``sumo`` inputs; raises
    :class:`ScenarioError` naming the file (and line) at the first problem.

    ``checked``: the files passed these checks before and cannot have changed since (a
    generated map, in its content-addressed folder, checked once when it was built: see
    ``generated.map_scenario``), and the scenario names its routes and the ego's edges: only the
    inputs are worked out, without reading the network (sumolib's parse of it is most of a
    map switch's cost in a new worker)."""
    sumo = scenario.sumo
    assert sumo is not None, "not a SUMO scenario"
    source = scenario.path
    dropped: tuple[str, ...] = ()
    options: tuple[str, ...] = ()
    begin_s = sumo.begin_s
    routes: list[Path] = []
    additional: list[Path] = []
    if sumo.sumocfg is not None:
        config = read_sumocfg(scenario, sumo.sumocfg)
        assert config.net is not None
        net_path = config.net
        routes += config.routes
        additional += config.additional
        options, dropped = config.options, config.dropped
        if begin_s is None:
            begin_s = config.begin_s
    elif sumo.net is not None:
        net_path = scenario.resolve(sumo.net, "sumo.net")
    else:
        net_path = compile_network(scenario)
    for i, relative in enumerate(sumo.routes):
        routes.append(scenario.resolve(relative, f"sumo.routes[{i}]"))
    for i, relative in enumerate(sumo.additional):
        additional.append(scenario.resolve(relative, f"sumo.additional[{i}]"))
    if not net_path.is_file():
        raise ScenarioError(f"{source}: sumo.net: no such file {net_path}")
    options = options + check_extra_args(sumo, source)
    if checked and routes and sumo.ego_edges and sumo.ego_route is None:
        edges = sumo.ego_edges
        return SumoInputs(
            net_path, tuple(routes), tuple(additional), options, edges, dropped, begin_s or 0.0
        )
    for i, path in enumerate(routes):
        where = _listed_at(
            source, sumo.sumocfg, "route-files", "routes", i, len(routes), len(sumo.routes)
        )
        refuse_output_elements(path, where)
        check_root(path, root_element(path, where), where, ("routes", "additional"))
    for i, path in enumerate(additional):
        where = _listed_at(
            source, sumo.sumocfg, "additional-files", "additional", i, len(additional),
            len(sumo.additional),
        )  # fmt: skip
        refuse_output_elements(path, where)
        check_root(path, root_element(path, where), where, ("additional", "routes"))
    net = read_net(net_path)
    check_route_edges(routes, net)
    edges = ego_route(scenario, net, routes)
    if not routes and sumo.traffic_vph_per_lane > 0.0:
        routes.append(traffic_flows(scenario, net, edges))
    return SumoInputs(
        net_path, tuple(routes), tuple(additional), options, edges, dropped, begin_s or 0.0
    )


def _listed_at(
    source: Path, sumocfg: str | None, option: str, key: str, i: int, n: int, own: int
) -> str:
    """Where the ``i``-th of ``n`` route (additional) files was named: the ``.sumocfg``'s option,
    whose files come first, or the scenario's ``sumo.KEY`` list (the last ``own``)."""
    first_own = n - own
    if sumocfg is not None and i < first_own:
        return f"{source}: sumo.sumocfg {sumocfg}: {option}"
    return f"{source}: sumo.{key}[{i - first_own}]"


# --- what `drive-rl scenario check` runs on top of prepare() -------------------------------------
_GREEN = set("gGsoO")  # a signal state that lets the ego's link go (or a signal that is off)


Phase = tuple[str, float]  # a signal program's phase: its state string, its duration [s]


def _signal_programs(
    inputs: SumoInputs, net: Any
) -> dict[str, list[tuple[str, Path, list[Phase]]]]:
    """Per signal, its programs in load order (the network's, then the additional files'):
    program id, the file, the phases."""
    programs: dict[str, list[tuple[str, Path, list[Phase]]]] = {}
    for tls in net.getTrafficLights():
        for program_id, program in tls.getPrograms().items():
            phases = [(phase.state, float(phase.duration)) for phase in program.getPhases()]
            programs.setdefault(tls.getID(), []).append((program_id, inputs.net, phases))
    for path in inputs.additional:
        current: list[Phase] | None = None
        for tag, attributes, _line in iter_xml(path, str(path)):
            if tag == "tlLogic":
                current = []
                entry = (attributes.get("programID", "?"), path, current)
                programs.setdefault(attributes.get("id", "?"), []).append(entry)
            elif tag == "phase" and current is not None:
                try:
                    duration = float(attributes.get("duration", "0"))
                except ValueError:
                    duration = 0.0  # SUMO itself says what is wrong with it
                current.append((attributes.get("state", ""), duration))
    return programs


def _route_signals(
    inputs: SumoInputs, net: Any
) -> list[tuple[str, str, str, list[int], tuple[str, Path, list[Phase]] | None]]:
    """The signals on the ego's route: (from edge, to edge, signal id, the ego's link indices,
    the program SUMO runs: the one loaded last, or ``None`` if there is none)."""
    programs = _signal_programs(inputs, net)
    found = []
    for a, b in itertools.pairwise(inputs.ego_edges):
        links = [
            (c.getTLSID(), c.getTLLinkIndex())
            for c in net.getEdge(a).getConnections(net.getEdge(b))
            if c.getTLSID()
        ]
        if links:
            tls_id = links[0][0]
            program = programs[tls_id][-1] if programs.get(tls_id) else None
            found.append((a, b, tls_id, [i for _t, i in links], program))
    return found


def _goes(state: str, indices: list[int]) -> bool:
    return any(0 <= i < len(state) and state[i] in _GREEN for i in indices)


def check_signals(scenario: Scenario, inputs: SumoInputs, net: Any) -> int:
    """Refuse a route through a signal that never shows it green; returns the signals on it.

    Programs come from the network and then the additional files; SUMO runs the one loaded last
    (a ``<tlLogic>`` in an additional file replaces the network's), whose phases must give the
    ego's link between two of its edges green at least once."""
    signals = _route_signals(inputs, net)
    for a, b, tls_id, links, program in signals:
        if program is None:
            continue
        program_id, path, phases = program
        if not any(_goes(state, links) for state, _duration in phases):
            raise ScenarioError(
                f"{path}: traffic light {tls_id!r} (program {program_id!r}) is never green for "
                f"the ego's route from edge {a!r} to {b!r} (links "
                f"{', '.join(str(i) for i in links)}): the ego could never pass it"
            )
    return len(signals)


def route_time_s(scenario: Scenario, inputs: SumoInputs, net: Any) -> tuple[float, float]:
    """What the ego's route needs at least: the time to drive it at the speed limits (or the
    ego's top target speed where that is lower), and the longest red each signal on it can
    show the ego's link (the longest run of phases, around the cycle, that does not let it go),
    summed: (driving [s], red [s]). Actuated programs count their phases' ``duration``."""
    assert scenario.sumo is not None
    top_mps = max(scenario.sumo.target_speeds_mps)
    driving_s = 0.0
    for edge_id in inputs.ego_edges:
        edge = net.getEdge(edge_id)
        driving_s += edge.getLength() / max(min(edge.getSpeed(), top_mps), 0.1)
    red_s = 0.0
    for _a, _b, _tls, links, program in _route_signals(inputs, net):
        if program is None:
            continue
        phases = program[2]
        stopped = [not _goes(state, links) for state, _d in phases]
        if all(stopped) or not any(stopped):
            continue
        start = stopped.index(False)  # walk the cycle from a go phase: runs do not wrap
        longest = run = 0.0
        for k in range(1, len(phases) + 1):
            at = (start + k) % len(phases)
            run = run + phases[at][1] if stopped[at] else 0.0
            longest = max(longest, run)
        red_s += longest
    return driving_s, red_s


def first_departure_s(route_files: Sequence[Path]) -> float | None:
    """The earliest departure any route file names (vehicles, trips, flows), if any."""
    first: float | None = None
    for path in route_files:
        for tag, attributes, _line in iter_xml(path, str(path)):
            value = attributes.get("begin" if tag == "flow" else "depart")
            if tag not in ("vehicle", "trip", "flow", "person") or value is None:
                continue
            try:
                depart = _sumo_time_s(value)
            except ValueError:
                continue  # "triggered", "now" ...: SUMO itself says whether it is valid
            first = depart if first is None else min(first, depart)
    return first


def _statistics(output: str) -> dict[str, int]:
    """``Inserted``, ``Running``, ``Waiting`` from sumo's ``--duration-log.statistics`` output."""
    counts: dict[str, int] = {}
    for line in output.splitlines():
        key, _, value = line.strip().partition(":")
        if key in ("Inserted", "Running", "Waiting") and value.strip().split()[:1]:
            with contextlib.suppress(ValueError):
                counts[key] = int(value.split()[0])
    return counts


def check_traffic(scenario: Scenario, inputs: SumoInputs) -> str:
    """Run ``sumo`` over the warm-up and one episode from the begin time, as a subprocess; refuse
    demand that never reaches that window. Returns what to say about the traffic."""
    sumo = scenario.sumo
    assert sumo is not None
    begin_s = inputs.begin_s
    entry_s = begin_s + sumo.warmup_s
    end_s = entry_s + scenario.episode.duration_s
    base = [*inputs.sumo_args(0, sumo.step_length_s), "--duration-log.statistics", "true"]
    reading = [*inputs.routes, *inputs.additional]
    # --route-steps 0 loads every route file at once, so a broken vehicle late in a file is
    # reported now rather than in the middle of someone's training run.
    whole = _statistics(
        run_tool(
            [*base, "--end", repr(end_s), "--route-steps", "0"],
            str(scenario.path),
            inputs=reading,
        )
    )
    ran = f"sumo ran {end_s - begin_s:.0f} s of traffic from t = {begin_s:.0f} s without error"
    first = first_departure_s(inputs.routes)
    if first is None:
        return ran + "; no traffic: the ego drives alone"
    if whole.get("Inserted", 0) == 0:
        files = ", ".join(p.name for p in inputs.routes)
        raise ScenarioError(
            f"{scenario.path}: no vehicle departs between t = {begin_s:.0f} s and {end_s:.0f} s "
            f"(sumo.begin_s + warmup_s + episode.duration_s); the demand in {files} starts at "
            f"t = {first:.0f} s: set sumo.begin_s (or the .sumocfg's <begin>) near it"
        )
    at_entry = _statistics(
        run_tool([*base, "--end", repr(entry_s)], str(scenario.path), inputs=reading)
    )
    return ran + f"; {at_entry.get('Running', 0)} vehicles on the road when the ego enters"
