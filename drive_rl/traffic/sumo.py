"""SUMO through libsumo as a :class:`TrafficBackend`: a scenario folder's SUMO files, as snapshots.

One decision period is several SUMO steps. SUMO starts at ``begin_s`` (the ``.sumocfg``'s
``<begin>`` unless the scenario sets it); after ``sumo.warmup_s`` of traffic the ego is inserted
on its route. A reset does not simulate the warm-up again: the traffic at the end of each of
``sumo.warmup_states`` warm-ups is saved once (``simulation.saveState``) and SUMO reloads from it
(``--load-state``: tens of milliseconds) with the episode's seed, then 0-9 s more traffic run by
that seed. Same seed, same episode, whatever ran before in the process.

Who drives the ego:

- ``ego_driver="policy"``: SUMO's lane-change model is off for the ego (lane change mode 0, which
  also drops the safety checks of requested changes) and its speed mode keeps the acceleration
  bounds and the right of way at junctions without signals (mode 14: no safe speed to the
  leader, no stopping for red lights: signals are the policy's to obey). LANE_LEFT/RIGHT request
  a change to the adjacent lane; FASTER/SLOWER step through the target speeds (with
  ``can_stop``, 0 below ``target_speeds_mps``), which SUMO reaches within ``max_accel_mps2`` /
  ``max_decel_mps2``. So the policy can crash the ego, and run a red light.
- ``ego_driver="simulator"``: SUMO's own car-following and lane-change models drive the ego
  (default modes: it stops at red); maneuvers are ignored and only IDLE is available (the
  ``rule`` baseline).

What the snapshot reports (``env/outcomes.py`` turns it into an episode's outcome):

- ``crashed``: the ego is in ``simulation.getCollidingVehiclesIDList()`` after any SUMO step
  (``--collision.action warn`` so SUMO does not teleport the crash away;
  ``--collision.mingap-factor 0`` so only contact counts, not a gap below minGap).
- ``events`` ``junction_contact``: instead of ``crashed``, when each of the ego's contacts is
  SUMO's junction check between two vehicles inside a junction whose links both hold priority
  (``G``, or ``M`` without a signal): the right of way orders no conflict between them, as for
  the overlapping internal lanes of a cluster junction (docs/road-rules.md).
- ``ran_red_light``: the ego's front crossed the stop line of a link that was red (``r``/``u``).
- ``emergency_brake``: in some SUMO step the ego slowed by more than ``max_decel_mps2`` allows
  (SUMO stops a vehicle at the end of a lane whatever its speed); never hidden.
- ``route_finished``: the ego arrived at the end of its route.
- ``events`` ``lane_ended``: the ego is at the end of a lane that does not continue along its
  route (a lane drop it did not leave).
- ``off_road`` with ``events`` ``teleported`` / ``removed``: SUMO took the ego away.
- The road ahead along the route: per lane (left, own, right) whether it continues to the route's
  end and how far the ego can drive in it (``vehicle.getBestLanes``); the next signal
  (``vehicle.getNextTLS``, ``trafficlight.getNextSwitch``); the distance to the next junction.
- ``route_leader`` (for the shield only): the vehicle ahead along the ego's route lanes
  (``vehicle.getLeader``), read only in a junction or within the observation's range of one.

Conventions (the snapshot contract): SUMO's x, y as is (right-handed); heading =
radians(90 - SUMO angle) (SUMO's angle is degrees clockwise from north); ``lane_index`` 0 is the
leftmost lane (SUMO's lane 0 is the rightmost), and index and ``lane_count`` are over the lanes
the ego's vehicle class may drive on (no sidewalk, no bus lane: ``_EdgeLanes``); ``distance_m``
is SUMO's odometer of the ego.
SUMO's sentinel values (-1073741824.0 for "no value") are filtered out here.

libsumo runs one simulation per process and a second ``start()`` silently replaces the first, so
resetting a second :class:`SumoBackend` while another one is live (reset and not closed) in the
same process raises :class:`RuntimeError`. Constructing one starts nothing (gymnasium's
``AsyncVectorEnv`` builds a throwaway env in the parent to read the spaces); parallel SUMO envs go
in worker processes. A forked worker's inherited copy of a live backend counts as closed there.
"""

from __future__ import annotations

import contextlib
import dataclasses
import functools
import gc
import io
import itertools
import math
import os
import shutil
import sys
import tempfile
import weakref
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from drive_rl.config import Scenario
from drive_rl.errors import ScenarioError
from drive_rl.traffic.generated import map_folder
from drive_rl.traffic.sumo_files import (
    EGO_ID,
    EGO_ROUTE_ID,
    EGO_TYPE_ID,
    SumoInputs,
    _digest,
    _sumo_version,
    _write_cached,
    prepare,
    read_net,
    run_tool,
)
from drive_rl.types import (
    EGO_DRIVERS,
    NO_LANE,
    JunctionFoe,
    Lane,
    LaneAhead,
    Maneuver,
    RoadGeometry,
    RouteLeader,
    SignalAhead,
    SignalLight,
    TrafficSnapshot,
    VehicleState,
)

INSERT_TIMEOUT_S = 60.0
"""How long the ego may wait for a gap to be inserted after the warm-up [s]."""
EXTRA_TRAFFIC_S = 10
"""A reset from a saved warm-up runs ``(seed // warmup_states) % EXTRA_TRAFFIC_S`` s more traffic,
so episodes from one saved state still differ [s]."""
WARMUP_VERSION = b"warmup-1"
"""Part of a shared warm-up's name (``SumoBackend._saved_warmup``): bump it when what a warm-up
runs changes."""
_SPEED_MODE_POLICY = 0b01110  # max acceleration, max deceleration, right of way; no safe speed,
# no braking for red lights (the policy's to obey, and a red light crossed is reported)
_LANE_CHANGE_MODE_POLICY = 0  # no own lane changes, no safety checks on requested ones
_LANE_END_M = 1.0  # this close to the end of a dead-end lane, the ego has "run out of road"
_SENTINEL = 1e9  # libsumo's INVALID_DOUBLE_VALUE is -2**30; anything this large is "no value"
_SIGNAL_STATES = {"r": "red", "u": "red", "y": "yellow", "Y": "yellow", "g": "yield", "G": "green"}
# ("g": green that gives way to a prioritised stream, such as a left turn across oncoming traffic;
# "s": green turn arrow after a stop, "o"/"O": signal off: the ego's link has no red to run)
_DECEL_TOLERANCE_MPS = 1e-3  # rounding of SUMO's speeds within one step
_RADIANS_PER_DEGREE = math.pi / 180.0  # the factor of math.radians (CPython's degToRad)
_LANE_LEFT, _IDLE, _LANE_RIGHT, _FASTER, _SLOWER = Maneuver  # (an enum class's attribute lookup
# goes through its metaclass's __getattr__ hook: read once, not in every decision)
_LANE_CHANGES = (_LANE_LEFT, _LANE_RIGHT)
_vehicle = functools.partial(tuple.__new__, VehicleState)
"""``VehicleState`` of its nine values, as its ``__new__`` makes it (less that Python-level call,
about half the cost: one per vehicle near the ego, every decision)."""

_EgoNow = tuple[str, int, float, float]
"""The ego's road, SUMO lane index, speed [m/s] and odometer [m] after a SUMO step."""

_MAP_FACTS = (
    "inputs",
    "_shared_warmups",
    "_warmup_files",
    "_net",
    "_road",
    "_edge_lanes",
    "_lanes",
    "_dead_end",
    "_after_junction",
    "_signal_heads",
    "_signal_centres",
    "_lights",
    "_programs",
    "_signal_phases",
    "_route_edge_lengths",
    "_lane_segments",
    "_feeders",
)
"""What ``SumoBackend`` knows of one map that no episode changes: its checked inputs, and what was
looked up once on its network (lanes, links, signal programs and heads, the route's edges)."""

_live: weakref.ReferenceType[SumoBackend] | None = None
"""The process's live backend: libsumo has exactly one simulation per process."""


def _live_backend() -> SumoBackend | None:
    """The open backend of this process, if any (a forked worker's inherited copy is not)."""
    backend = _live() if _live is not None else None
    if backend is None or backend._closed or backend._pid != os.getpid():
        return None
    return backend


def _libsumo() -> Any:
    if "libsumo" not in sys.modules:
        # Its first import prints a harmless pyarrow version note on *stdout* (DESIGN.md),
        # which would corrupt machine-readable output such as JSON on stdout.
        with contextlib.redirect_stdout(io.StringIO()):
            import libsumo
    import libsumo

    return libsumo


class SumoBackend:
    """One SUMO simulation through libsumo, stepped one decision period at a time."""

    scenario: Scenario
    _closed: bool
    _pid: int

    def __init__(self, scenario: Scenario, ego_driver: str = "policy") -> None:
        if scenario.sumo is None:
            raise ValueError(f"{scenario.path}: not a SUMO scenario")
        if ego_driver not in EGO_DRIVERS:
            raise ValueError(f"ego_driver must be one of {EGO_DRIVERS}, not {ego_driver!r}")
        self.ego_driver = ego_driver
        self._state_dir: str | None = None  # saved warm-ups, one file per map and slot
        self._map_numbers: dict[Path, int] = {}  # the maps this backend drove on, numbered
        # per map driven on: its scenario, and its inputs and static facts (``_MAP_FACTS``)
        self._map_facts: dict[Path, tuple[Scenario, dict[str, Any]]] = {}
        self.warmups_simulated = 0  # warm-ups run so far (the rest were loaded from a saved one)
        # The signal heads around the ego are for drawing only: a step's are looked up only
        # where its snapshot may be drawn (a reset's always: its info always carries it).
        self.drawn_steps = True
        # ``_link_changes_s``' walks by (signal, phase, link, state), each with the phases it
        # walked (a map's program: another map's signal of that name walks its own)
        self._link_walks: dict[
            tuple[str, int, int, str],
            tuple[list[tuple[float, str]], tuple[float, ...], int | None, int | None],
        ] = {}
        self._closed = False
        self._started = False
        self._pid = os.getpid()
        self._ego_class = "passenger"  # the ego's vehicle class (its type's, read on insertion)
        self._decision_lane = 0  # the SUMO lane the last snapshot's lane index is of
        self._set_scenario(scenario)
        self._reset_episode_state()

    def use_scenario(self, scenario: Scenario) -> None:
        """Drive the next episodes on another SUMO scenario (another map of a generated family,
        another member of a mix): the next reset reloads the same libsumo simulation with its
        files (``simulation.load``), and the warm-ups saved for each map are kept."""
        if scenario.sumo is None:
            raise ValueError(f"{scenario.path}: not a SUMO scenario")
        if scenario != self.scenario:
            self._set_scenario(scenario)

    def _set_scenario(self, scenario: Scenario) -> None:
        assert scenario.sumo is not None
        if hasattr(self, "scenario"):
            self._keep_map_facts()
        self.scenario = scenario
        self.section = scenario.sumo
        step_s = self.section.step_length_s
        period_s = scenario.episode.decision_period_s
        self.steps_per_decision = round(period_s / step_s)
        if self.steps_per_decision < 1 or abs(self.steps_per_decision * step_s - period_s) > 1e-9:
            raise ScenarioError(
                f"{scenario.path}: episode.decision_period_s: {period_s} is not "
                f"a whole number of sumo.step_length_s ({step_s})"
            )
        self._map_number = self._map_numbers.setdefault(scenario.path, len(self._map_numbers))
        speeds = self.section.target_speeds_mps
        self.target_speeds_mps: tuple[float, ...] = (
            (0.0, *speeds) if self.section.can_stop and speeds[0] > 0.0 else speeds
        )
        # Junction foes feed only the shield (env/safety.py): without one, nobody reads them.
        self._wants_foes = scenario.safety.shield
        # ...and with ``yield_green = "give_way"`` also the oncoming traffic of a green that
        # gives way, which ``getJunctionFoes`` does not list (``_yield_foes``).
        self._wants_yield_foes = self._wants_foes and scenario.safety.yield_green == "give_way"
        # ...and the leader along the route's lanes, where a junction may bend them: within the
        # lane slots' range, read only in a junction or that near one (``_route_leader``).
        self._leader_reach_m = scenario.observation.range_m if self._wants_foes else 0.0
        # The ego's offset from its lane's centre only where the lane slots measure from it.
        self._reads_lane_offset = scenario.observation.slot_frame == "lane"
        kept = self._map_facts.get(scenario.path)
        if kept is not None and kept[0] == scenario:
            # Back on a map driven before (a generated family, a mix): its checked inputs and
            # the static network facts looked up on it, as they were left. Checking and reading
            # the files again (``prepare``: sumolib parses the whole network) was a third of a
            # reset on a generated grid, and the facts are the network's, not the episode's.
            self.__dict__.update(kept[1])
            return
        # A generated map's folder: its files were checked when it was built and never change
        # (``prepare``), and its warm-ups are shared with other workers and runs there
        # (``_saved_warmup``).
        self._shared_warmups: Path | None = map_folder(scenario)
        self.inputs: SumoInputs = prepare(scenario, checked=self._shared_warmups is not None)
        self._warmup_files: dict[int, Path] = {}
        self._net: Any = None
        self._road: RoadGeometry | None = None
        # Static facts of the network, looked up once through libsumo and kept.
        self._edge_lanes: dict[str, _EdgeLanes] = {}  # (``_lanes_of``)
        self._lanes: dict[str, tuple[float, list[tuple[float, float]], float]] = {}
        self._dead_end: dict[tuple[str, str], bool] = {}
        self._after_junction: dict[str, str | None] = {}
        self._signal_heads: dict[str, list[tuple[int, float, float]]] | None = None
        self._signal_centres: dict[str, tuple[float, float]] = {}
        self._lights: dict[tuple[str, str], tuple[SignalLight, ...]] = {}
        self._programs: dict[tuple[str, str], list[tuple[float, str]]] = {}  # phases per program
        self._signal_phases: dict[str, tuple[float, ...]] | None = None
        self._route_edge_lengths: dict[str, float] = {}
        self._lane_segments: dict[str, tuple[float, float, list[tuple[float, float]]]] = {}
        self._feeders: dict[str, tuple[tuple[str, str], ...]] = {}
        self._map_facts[scenario.path] = (scenario, {})

    def _keep_map_facts(self) -> None:
        """Keep the current map's inputs and static facts for a later episode on it (the lazily
        filled dicts are kept as they are; what is set on first use is taken now)."""
        kept = self._map_facts.get(self.scenario.path)
        if kept is not None and kept[0] == self.scenario:
            kept[1].update({name: self.__dict__[name] for name in _MAP_FACTS})

    def _reset_episode_state(self) -> None:
        self._target_index = 0
        self._depart_time_s = 0.0
        self._last: TrafficSnapshot | None = None
        self._ego_gone = False
        self._route_length_m = 0.0
        self._speed_before_mps = 0.0  # the ego's speed at the start of the period
        # What the last snapshot read after its SUMO step, which nothing changes before the
        # next one: the ego's road, lane index, speed and odometer (``_EgoNow``) and the next
        # signal (``_advance`` starts from them).
        self._ego_now: _EgoNow = ("", 0, 0.0, 0.0)
        self._next_tls: tuple[str, int, float, str] | None = None
        # ``vehicle.getBestLanes`` per lane the ego was on this episode: how far each lane of
        # that edge reaches along the route is fixed by the network and the route (SUMO
        # recomputes it only when the ego's edge changes); only its occupancy moves.
        self._best_lanes: dict[str, dict[str, Any]] = {}
        self._lane_plans: dict[str, tuple[LaneAhead | tuple[float, int], ...]] = {}

    # --- the TrafficBackend contract ---------------------------------------------------------
    def reset(self, seed: int) -> TrafficSnapshot:
        if self._closed:
            raise RuntimeError("this SumoBackend is closed")
        if not self._started:
            self._claim_process()
        ls = _libsumo()
        slots = self.section.warmup_states
        self._reset_episode_state()
        if slots == 0:
            self._load(ls, seed)
            self._warm_up(ls)
        else:
            # A saved warm-up per slot: made once (with the slot's own SUMO seed), then loaded.
            slot, extra_s = seed % slots, (seed // slots) % EXTRA_TRAFFIC_S
            state = self._saved_warmup(ls, slot)
            # A reload that starts from the state (``--load-state``), not ``loadState`` into the
            # running simulation (which skips the network's re-parse, about half of a reset):
            # even with SUMO's random streams put in the state file as this reload seeds them,
            # the traffic differs from the first step on, or from the first vehicle a flow
            # inserts after a reload without state (tools/check_sumo_loadstate.py).
            # The random streams are not saved with it: libsumo counts their draws over the whole
            # process, so a saved count would depend on what ran before. The reload seeds them
            # from the episode's seed instead, so the traffic after the warm-up differs by seed.
            self._load(ls, seed, state)
            if extra_s:
                ls.simulation.step(ls.simulation.getTime() + extra_s)
        if self.section.signal_shift:
            self._shift_signals(ls, seed)
        self._insert_ego(ls)
        snapshot = self._snapshot(ls, events=(), drawn=True)
        self._last = snapshot
        return snapshot

    def _load(self, ls: Any, seed: int, state: Path | None = None) -> None:
        """Start SUMO (or reload it) on the scenario with this SUMO seed, at ``begin_s`` or from
        a saved ``state``."""
        args = self.inputs.sumo_args(seed, self.section.step_length_s)
        if state is not None:
            args += ["--load-state", str(state)]
        try:
            if self._started:
                ls.simulation.load(args[1:])
            else:
                ls.start(args)
                self._started = True
        except ls.TraCIException:
            # The simulation is gone: give the process back before explaining why.
            self._started = False
            with contextlib.suppress(Exception):
                ls.close()
            self._release_process()
            # libsumo says only "Process Error"; SUMO itself names the file and line.
            run_tool(
                [*args, "--end", "0"],
                str(self.scenario.path),
                inputs=[*self.inputs.routes, *self.inputs.additional],
            )
            raise ScenarioError(
                f"{self.scenario.path}: SUMO could not load the scenario "
                "(run `drive-rl scenario check` on it)"
            ) from None

    def _warm_up(self, ls: Any) -> None:
        self.warmups_simulated += 1
        if self.section.warmup_s > 0:
            ls.simulation.step(self.inputs.begin_s + self.section.warmup_s)

    def _saved_warmup(self, ls: Any, slot: int) -> Path:
        """The state file of warm-up ``slot``, simulated and saved on first use.

        A generated map's warm-ups are kept beside its files in the cache folder, under the
        digest of the SUMO command line that simulates them (files, SUMO seed = slot, options)
        and of the warm-up's length: every worker of a run, and every later run, loads the one
        saved first instead of simulating its own (on a generated grid that was 32 maps x 4
        slots of 120 s per worker, about half a second each). A warm-up is a function of those
        inputs alone: the state SUMO saves after it is the same byte for byte whatever ran
        before in the process (SUMO reseeds on each load; its header comment, the time of
        day, aside), and it holds no random stream (see ``reset``). Other scenarios' files may
        change between runs: their warm-ups stay in a folder of this backend's."""
        shared = self._shared_warmups
        if shared is not None:
            path = self._warmup_files.get(slot)
            if path is None:
                args = self.inputs.sumo_args(slot, self.section.step_length_s)
                warmup = repr((args, self.section.warmup_s)).encode()
                key = [WARMUP_VERSION, _sumo_version().encode(), warmup]
                path = self._warmup_files[slot] = shared / f"warmup-{_digest(key)}.xml"
        else:
            if self._state_dir is None:
                self._state_dir = warmup_folder()
            path = Path(self._state_dir) / f"warmup-{self._map_number}-{slot}.xml"
        if not path.is_file():
            self._load(ls, slot)
            self._warm_up(ls)
            # written whole or not at all: another worker may load it as soon as it is there
            _write_cached(path, lambda tmp: ls.simulation.saveState(str(tmp)))
        return path

    def _shift_signals(self, ls: Any, seed: int) -> None:
        """Move every signal program on by one time drawn from the episode's seed (0.1 s steps
        within the longest cycle): each episode meets the signals at another phase, and the
        signals keep their offsets to each other (a green wave stays one)."""
        trafficlight = ls.trafficlight
        if self._signal_phases is None:
            self._signal_phases = {}
            for tls in trafficlight.getIDList():
                durations = tuple(duration for duration, _ in self._program_phases(ls, tls))
                if sum(durations) > 0.0:
                    self._signal_phases[tls] = durations
        if not self._signal_phases:
            return
        cycle_ds = round(10 * max(sum(d) for d in self._signal_phases.values()))
        draw = int(np.random.SeedSequence([seed, 0x736967]).generate_state(1)[0])  # "sig"
        shift_s = (draw % max(1, cycle_ds)) / 10.0
        now_s = ls.simulation.getTime()
        for tls, durations in sorted(self._signal_phases.items()):
            phase = int(trafficlight.getPhase(tls))
            if not 0 <= phase < len(durations):
                continue
            left_s = max(0.0, trafficlight.getNextSwitch(tls) - now_s)
            ahead_s = shift_s % sum(durations)
            while ahead_s >= left_s:
                ahead_s -= left_s
                phase = (phase + 1) % len(durations)
                left_s = durations[phase]
            trafficlight.setPhase(tls, phase)
            trafficlight.setPhaseDuration(tls, left_s - ahead_s)

    def step(self, maneuver: Maneuver, acceleration_mps2: float | None = None) -> TrafficSnapshot:
        if self._last is None:
            raise RuntimeError("call reset() before step()")
        if self._ego_gone:
            return self._last  # the episode is over; the env asks for a reset
        ls = _libsumo()
        try:
            if self.ego_driver == "policy":
                if type(maneuver) is not Maneuver:
                    maneuver = Maneuver(maneuver)
                self._apply(ls, maneuver, self._last)
                if acceleration_mps2 is not None:
                    self._hold_acceleration(ls, acceleration_mps2)
            period = self._advance(ls)
        except ls.TraCIException:
            # Something outside this backend (a TraCI call, a SUMO rerouter) removed the ego;
            # libsumo then fails on the ego's commands. Anything else is a real error.
            if EGO_ID in ls.vehicle.getIDList():
                raise
            period = _Period(events=["removed"])
            self._ego_gone = True
        events = tuple(period.events)
        if self._ego_gone:
            arrived = "arrived" in events
            snapshot = dataclasses.replace(
                self._last,
                time_s=self._episode_time_s(ls),
                crashed=period.crashed,
                off_road=not arrived,
                route_finished=arrived,
                distance_m=self._route_length_m if arrived else self._last.distance_m,
                lane_changed=period.lane_changed,
                events=events,
                ran_red_light=period.ran_red_light,
                emergency_brake=period.emergency_brake,
            )
        else:
            snapshot = self._snapshot(ls, events=events, period=period, drawn=self.drawn_steps)
        self._last = snapshot
        return snapshot

    def _claim_process(self) -> None:
        """Become the process's one simulation, or fail loudly if another one is live."""
        global _live
        other = _live_backend()
        if other is not None and other is not self:
            gc.collect()  # an env dropped without close() may only wait for the collector
            other = _live_backend()
        if other is not None and other is not self:
            raise RuntimeError(
                f"a SUMO simulation ({other.scenario.name}) is already live in this process; "
                "libsumo runs one per process: close() it first, or put each SUMO env in its "
                "own worker process (gymnasium AsyncVectorEnv)"
            )
        _live = weakref.ref(self)

    def _release_process(self) -> None:
        global _live
        if _live is not None and _live() is self:
            _live = None

    def close(self) -> None:
        if self._closed:
            return
        self._closed = True
        if self._state_dir is not None and self._pid == os.getpid():
            shutil.rmtree(self._state_dir, ignore_errors=True)
            self._state_dir = None
        if self._started and self._pid == os.getpid():
            # (A copy inherited by a forked worker must not close that worker's own simulation.)
            self._started = False
            # Closing a simulation that already failed may raise again; it is gone either way.
            with contextlib.suppress(Exception):
                _libsumo().close()
        self._release_process()

    def __del__(self) -> None:
        if getattr(self, "_closed", True) is False:
            self.close()

    def road(self) -> RoadGeometry:
        """Every lane of the network as its centre polyline (read with sumolib, once)."""
        if self._road is None:
            if self._net is None:
                self._net = read_net(self.inputs.net)
            lanes = []
            for edge in self._net.getEdges(withInternal=True):
                for lane in edge.getLanes():
                    points = tuple((float(x), float(y)) for x, y in lane.getShape())
                    lanes.append(Lane(lane.getID(), points, float(lane.getWidth())))
            route = route_polyline(self._net, self.inputs.ego_edges)
            self._road = RoadGeometry(tuple(lanes), route)
        return self._road

    # --- driving -----------------------------------------------------------------------------
    def _insert_ego(self, ls: Any) -> None:
        section = self.section
        edges = self.inputs.ego_edges
        top_speed = section.target_speeds_mps[-1]
        if EGO_TYPE_ID not in ls.vehicletype.getIDList():
            ls.vehicletype.copy("DEFAULT_VEHTYPE", EGO_TYPE_ID)
        ls.vehicletype.setAccel(EGO_TYPE_ID, section.max_accel_mps2)
        ls.vehicletype.setDecel(EGO_TYPE_ID, section.max_decel_mps2)
        ls.vehicletype.setMaxSpeed(EGO_TYPE_ID, top_speed)
        ls.vehicletype.setSpeedFactor(EGO_TYPE_ID, 1.0)
        ls.vehicletype.setSpeedDeviation(EGO_TYPE_ID, 0.0)
        ls.vehicletype.setColor(EGO_TYPE_ID, (230, 30, 30, 255))
        self._ego_class = str(ls.vehicletype.getVehicleClass(EGO_TYPE_ID))
        if EGO_ROUTE_ID not in ls.route.getIDList():
            ls.route.add(EGO_ROUTE_ID, list(edges))
        if section.ego_depart_lane is None:
            depart_lane = "best"
        else:
            lanes = self._lanes_of(ls, edges[0])
            if section.ego_depart_lane >= lanes.count:
                raise ScenarioError(
                    f"{self.scenario.path}: sumo.ego_depart_lane: "
                    f"{section.ego_depart_lane} but edge {edges[0]!r} has "
                    f"{lanes.count} lanes the ego may drive on"
                )
            depart_lane = str(
                next(
                    sumo_index
                    for sumo_index, index in enumerate(lanes.index)
                    if lanes.enters[sumo_index] and index == section.ego_depart_lane
                )
            )
        # SUMO refuses a departure above the first edge's limit (even at it: "max" is the limit).
        limit = float(ls.lane.getMaxSpeed(f"{edges[0]}_0"))
        depart_speed = min(section.ego_depart_speed_mps, limit)
        speeds = self.target_speeds_mps
        self._target_index = min(range(len(speeds)), key=lambda i: abs(speeds[i] - depart_speed))
        ls.vehicle.add(
            EGO_ID,
            EGO_ROUTE_ID,
            typeID=EGO_TYPE_ID,
            depart="now",
            departLane=depart_lane,
            departPos="base",
            departSpeed="max" if depart_speed >= limit else repr(depart_speed),
        )
        deadline_s = ls.simulation.getTime() + INSERT_TIMEOUT_S
        while EGO_ID not in ls.simulation.getDepartedIDList():
            if ls.simulation.getTime() >= deadline_s:
                raise ScenarioError(
                    f"{self.scenario.path}: the ego found no gap to enter edge {edges[0]!r} "
                    f"within {INSERT_TIMEOUT_S:.0f} s after the warm-up (too much traffic "
                    "there, or try another sumo.ego_depart_lane)"
                )
            ls.simulation.step()
        self._depart_time_s = ls.simulation.getTime()
        self._ego_min_gap_m = float(ls.vehicletype.getMinGap(EGO_TYPE_ID))
        last_edge = edges[-1]
        if last_edge not in self._route_edge_lengths:
            self._route_edge_lengths[last_edge] = float(ls.lane.getLength(f"{last_edge}_0"))
        remaining = ls.vehicle.getDrivingDistance(
            EGO_ID, last_edge, self._route_edge_lengths[last_edge]
        )
        self._route_length_m = max(0.0, remaining) if abs(remaining) < _SENTINEL else 0.0
        self._speed_before_mps = float(ls.vehicle.getSpeed(EGO_ID))
        if self.ego_driver == "policy":
            ls.vehicle.setLaneChangeMode(EGO_ID, _LANE_CHANGE_MODE_POLICY)
            ls.vehicle.setSpeedMode(EGO_ID, _SPEED_MODE_POLICY)
            ls.vehicle.setSpeed(EGO_ID, speeds[self._target_index])

    def _apply(self, ls: Any, maneuver: Maneuver, last: TrafficSnapshot) -> None:
        """Issue one maneuver; an unavailable one is IDLE (as in highway-env)."""
        if maneuver not in last.available or maneuver == _IDLE:
            return
        if maneuver in _LANE_CHANGES:
            # (the SUMO lane the snapshot's lane index is of: in a junction, the next edge's)
            side = 1 if maneuver == _LANE_LEFT else -1
            target = self._decision_lane + side
            road, sumo_lane = self._ego_now[0], self._ego_now[1]
            if road.startswith(":") and sumo_lane != self._decision_lane:
                # SUMO takes the index on the edge the ego is on. A junction's lanes are
                # numbered apart from the next edge's where that has lanes no connection
                # leads to (a sidewalk as its lane 0): the next edge's index there named the
                # ego's own junction lane, and the change never came. Where the junction has
                # a lane beside the ego's, that one; else the next edge's (SUMO changes there).
                lanes = self._lanes_of(ls, road)
                beside = sumo_lane + side
                if 0 <= beside < len(lanes.index) and lanes.enters[beside]:
                    target = beside
            ls.vehicle.changeLane(EGO_ID, target, self.scenario.episode.decision_period_s)
            return
        step = 1 if maneuver == _FASTER else -1
        speeds = self.target_speeds_mps
        self._target_index = max(0, min(len(speeds) - 1, self._target_index + step))
        ls.vehicle.setSpeed(EGO_ID, speeds[self._target_index])

    def _hold_acceleration(self, ls: Any, acceleration_mps2: float) -> None:
        """A continuous command's longitudinal part: SUMO holds the acceleration for the
        decision period (``vehicle.setAcceleration``); braking to a stop, never reversing."""
        period_s = self.steps_per_decision * self.section.step_length_s
        speed = self._last.ego.speed_mps if self._last is not None else 0.0
        if speed + acceleration_mps2 * period_s < 0.0:  # stops within the period: no further
            acceleration_mps2 = -speed / period_s
        ls.vehicle.setAcceleration(EGO_ID, acceleration_mps2, period_s)

    def _advance(self, ls: Any) -> _Period:
        """Step SUMO for one decision period, stopping at a crash or when the ego leaves."""
        simulation = ls.simulation
        vehicle = ls.vehicle
        period = _Period()
        road, lane, speed, odometer = self._ego_now  # the last snapshot's: nothing moved since
        self._speed_before_mps = speed
        step_s = self.section.step_length_s
        max_drop = self.section.max_decel_mps2 * step_s + _DECEL_TOLERANCE_MPS
        signal = self._next_tls
        # A stop line farther than the ego can get this period cannot be crossed in it: then
        # the signal is not looked up step by step (most periods, on most roads).
        period_s = self.steps_per_decision * step_s
        reach_m = (speed + self.section.max_accel_mps2 * period_s) * period_s + 1.0
        watch_signal = signal is not None and signal[2] <= reach_m
        # (the calls of every SUMO step bound once, libsumo's compiled functions themselves
        # where its Python wrapper adds nothing: this loop runs 5-10 times a decision). The
        # ego's four values are read with a getter each, not a variable subscription: SUMO
        # would evaluate a subscription after every step and libsumo convert its results
        # (about 20,000 instructions a step, the four getters about 3,000); the same values.
        native = ls.libsumo._libsumo
        sumo_step = native.simulation_step
        if ls._stepManager._stepListeners:  # someone's step listeners: libsumo's own step
            sumo_step = simulation.step
        colliding = native.simulation_getCollidingVehiclesIDList
        teleporting = native.simulation_getStartingTeleportIDList
        # (the count first: an empty list's conversion cost four times the count's call)
        teleports = native.simulation_getStartingTeleportNumber
        road_of, lane_of = native.vehicle_getRoadID, native.vehicle_getLaneIndex
        speed_of, odometer_of = native.vehicle_getSpeed, native.vehicle_getDistance
        last_step = self.steps_per_decision - 1
        for step in range(self.steps_per_decision):
            sumo_step()
            if EGO_ID in colliding():
                hits = [h for h in simulation.getCollisions() if EGO_ID in (h.collider, h.victim)]
                others = [hit.victim if hit.collider == EGO_ID else hit.collider for hit in hits]
                # A contact inside a junction between two links that both hold priority is
                # one SUMO's right of way does not treat as a conflict (overlapping internal
                # lanes of a cluster junction): its own kind, not the driver's collision.
                geometry = bool(hits) and all(self._junction_geometry_contact(ls, h) for h in hits)
                kind = "junction_contact" if geometry else "collision"
                period.crashed = not geometry
                period.events.append(kind + (f" with {others[0]}" if others else ""))
                break
            if teleports() and EGO_ID in teleporting():
                period.events.append("teleported")
                self._ego_gone = True
                break
            try:
                new_road, new_lane, new_speed = road_of(EGO_ID), lane_of(EGO_ID), speed_of(EGO_ID)
                # (the odometer only where a stop line may be crossed, and after the last step)
                new_odometer = odometer_of(EGO_ID) if watch_signal or step == last_step else 0.0
            except ls.TraCIException:  # SUMO knows no ego any more: it left; arrived?
                arrived = EGO_ID in simulation.getArrivedIDList()
                period.events.append("arrived" if arrived else "removed")
                self._ego_gone = True
                break
            left_road = new_road != road
            if not left_road and new_lane != lane:
                period.lane_changed = True
            road, lane = new_road, new_lane
            if speed - new_speed > max_drop:
                period.emergency_brake = True
            speed = new_speed
            if not watch_signal:
                odometer = new_odometer
                continue
            driven_m = new_odometer - odometer
            odometer = new_odometer
            # A stop line crossed: the signal ahead is another one now, the last one was
            # nearer than this step's travel, and the ego's front left the lane it ends (the
            # line is at the lane's end). Its state is the one the ego drove up to. A lane
            # change at the line changes the link, not the side of the line the ego is on.
            upcoming = _next_signal(vehicle.getNextTLS(EGO_ID))
            passed = (
                left_road
                and signal is not None
                and (upcoming is None or upcoming[:2] != signal[:2])
            )
            if passed and signal is not None and signal[2] <= driven_m + 0.5 and signal[3] in "ru":
                period.ran_red_light = True
                period.events.append(f"red light {signal[0]}")
            signal = upcoming
        else:  # a whole period: what the snapshot would read again after the last step
            period.ego_now = (road, lane, speed, odometer)
            if watch_signal:
                period.next_tls, period.next_tls_read = signal, True
        return period

    # --- snapshots -------------------------------------------------------------------------
    def _episode_time_s(self, ls: Any) -> float:
        """Time since the ego was inserted, rounded to SUMO's millisecond clock."""
        return round(ls.simulation.getTime() - self._depart_time_s, 3)

    def _lanes_of(self, ls: Any, edge: str) -> _EdgeLanes:
        """The edge's lanes as the ego's vehicle class may use them, looked up once
        (``lane.getAllowed`` / ``getDisallowed``, ``lane.getChangePermissions``)."""
        found = self._edge_lanes.get(edge)
        if found is None:
            found = self._edge_lanes[edge] = _edge_lanes(ls, edge, self._ego_class)
        return found

    def _lane(self, ls: Any, lane_id: str) -> tuple[float, list[tuple[float, float]], float]:
        """(length, shape, speed limit) of a lane, looked up once."""
        found = self._lanes.get(lane_id)
        if found is None:
            shape = [(float(x), float(y)) for x, y in ls.lane.getShape(lane_id)]
            found = (float(ls.lane.getLength(lane_id)), shape, float(ls.lane.getMaxSpeed(lane_id)))
            self._lanes[lane_id] = found
        return found

    def _lane_heading_rad(self, ls: Any, lane_id: str, position_m: float) -> float:
        """The heading of the lane's shape where the ego is along it (its segments' lengths and
        headings worked out once per lane)."""
        segments = self._lane_segments.get(lane_id)
        if segments is None:
            length_m, shape, _limit = self._lane(ls, lane_id)
            pairs = list(itertools.pairwise(shape))
            total = sum(math.dist(a, b) for a, b in pairs) or 1.0
            pieces = [(math.dist(a, b), math.atan2(b[1] - a[1], b[0] - a[0])) for a, b in pairs]
            segments = self._lane_segments[lane_id] = (total, max(length_m, 1e-9), pieces)
        total, length_m, pieces = segments
        if not pieces:
            return 0.0
        along = position_m * total / length_m  # SUMO lengths may differ from shapes
        for piece, heading in pieces:
            if along <= piece:
                return heading
            along -= piece
        return pieces[-1][1]

    def _lane_after_junction(self, ls: Any, lane_id: str) -> str | None:
        """The first normal lane an internal (junction) lane leads to, looked up once."""
        if lane_id not in self._after_junction:
            found: str | None = None
            current = lane_id
            for _ in range(4):  # internal lanes chain through at most a few via-lanes
                links = ls.lane.getLinks(current)
                if not links:
                    break
                current = links[0][0]
                if not current.startswith(":"):
                    found = current
                    break
            self._after_junction[lane_id] = found
        return self._after_junction[lane_id]

    def _junction_geometry_contact(self, ls: Any, hit: Any) -> bool:
        """Whether a contact is SUMO's junction check (``--collision.check-junctions``) between
        two vehicles inside a junction whose links both hold priority at that moment (``G``,
        or ``M`` without a signal): the right of way lets both go, so it orders no conflict
        between them and the contact is the network's geometry, not a driver's fault. A link
        that had to give way, a red or yellow, or a vehicle not inside the junction: a
        collision. Looked up only when a contact happens."""
        if hit.type != "junction":
            return False
        return all(
            self._link_state(ls, vehicle_id) in _PRIORITY_LINK_STATES
            for vehicle_id in (hit.collider, hit.victim)
        )

    def _link_state(self, ls: Any, vehicle_id: str) -> str | None:
        """The state now (``lane.getLinks``) of the link a vehicle inside a junction drives
        on, found from the edge before the junction; None outside one."""
        lane_id = ls.vehicle.getLaneID(vehicle_id)
        if not lane_id.startswith(":"):
            return None
        route, index = ls.vehicle.getRoute(vehicle_id), ls.vehicle.getRouteIndex(vehicle_id)
        if not 0 <= index < len(route):
            return None
        edge = route[index]  # in a junction, still the edge before it
        for lane_index in range(ls.edge.getLaneNumber(edge)):
            for link in ls.lane.getLinks(f"{edge}_{lane_index}"):
                via = link[4]
                for _ in range(4):  # the link's internal lanes, through its via-lanes
                    if via == lane_id:
                        return str(link[5])
                    if not via.startswith(":"):
                        break
                    onward = ls.lane.getLinks(via)
                    via = onward[0][0] if onward else ""
        return None

    def _is_dead_end(self, ls: Any, lane_id: str, next_edge: str) -> bool:
        key = (lane_id, next_edge)
        dead = self._dead_end.get(key)
        if dead is None:
            targets = {link[0].rsplit("_", 1)[0] for link in ls.lane.getLinks(lane_id)}
            dead = self._dead_end[key] = next_edge not in targets
        return dead

    def _snapshot(
        self, ls: Any, *, events: tuple[str, ...], drawn: bool, period: _Period | None = None
    ) -> TrafficSnapshot:
        period = period or _Period()
        c = ls.constants
        native = ls.libsumo._libsumo  # (libsumo's compiled calls: its wrappers add nothing)
        variables = _context_variables(c)
        pos_v, angle_v, speed_v, lane_v, road_v, length_v, width_v = variables
        radius = self.section.neighbour_radius_m
        # One batched query for the ego and its neighbours, computed now and dropped again, so
        # SUMO does not recompute it on every step in between (a persistent context
        # subscription would be evaluated at every SUMO step of the period).
        native.vehicle_subscribeContext(EGO_ID, c.CMD_GET_VEHICLE_VARIABLE, radius, variables)
        found = native.vehicle_getContextSubscriptionResults(EGO_ID)
        native.vehicle_unsubscribeContext(EGO_ID, c.CMD_GET_VEHICLE_VARIABLE, radius)
        ego_values = found.pop(EGO_ID, None)
        if ego_values is None:
            raise RuntimeError("the ego is missing from its own context subscription")
        edge_lanes = self._edge_lanes
        others: list[VehicleState] = []
        # (the loop's globals and methods bound once: it runs for every vehicle around)
        keep, vehicle, per_degree = others.append, _vehicle, _RADIANS_PER_DEGREE
        high = _SENTINEL
        low = -high
        for vehicle_id, values in found.items():
            x, y = values[pos_v]
            speed = values[speed_v]
            # (chained comparisons: abs(v) < _SENTINEL without the calls; NaN fails both)
            if not (low < x < high and low < y < high and low < speed < high):
                continue
            road = values[road_v]
            lanes = edge_lanes.get(road)
            if lanes is None:
                lanes = self._lanes_of(ls, road)
            index = lanes.index
            sumo_index = values[lane_v]
            lane_index = index[sumo_index] if 0 <= sumo_index < len(index) else 0
            keep(
                vehicle(
                    (
                        vehicle_id,
                        x,
                        y,
                        (90.0 - values[angle_v]) * per_degree,  # math.radians' own product
                        speed,
                        lane_index if lane_index > 0 else 0,
                        values[length_v],
                        values[width_v],
                        0.0,  # acceleration_mps2: VehicleState's default
                    )
                )
            )
        x, y = ego_values[pos_v]
        speed = ego_values[speed_v]
        if not (low < x < high and low < y < high and low < speed < high):  # (abs(v) < _SENTINEL)
            raise RuntimeError("the ego is missing from its own context subscription")
        road = ego_values[road_v]
        sumo_lane = ego_values[lane_v]
        lane_id = f"{road}_{sumo_lane}"
        lanes_road, decision_lane = road, sumo_lane
        in_junction = road.startswith(":")
        if in_junction:
            # Inside a junction the lane is a one-off connector; report the lane it leads to,
            # so lane index and count do not flicker for the observation and the reward.
            leads_to = self._lane_after_junction(ls, lane_id)
            if leads_to is not None:
                next_road, _, next_index = leads_to.rpartition("_")
                lanes_road, decision_lane = next_road, int(next_index)
        # Lane index and count are over the lanes the ego's vehicle class may drive on (a
        # sidewalk or a bus lane beside the road is none of them); a change is available into
        # a lane beside that it may drive on, where the lane it leaves lets it change that way.
        lanes = self._lanes_of(ls, lanes_road)
        if not 0 <= decision_lane < len(lanes.index):
            decision_lane = 0
        self._decision_lane = decision_lane
        lane_count = lanes.count
        lane_index = lanes.index[decision_lane]
        ego_now = period.ego_now
        distance = ego_now[3] if ego_now is not None else native.vehicle_getDistance(EGO_ID)
        # (the context's road, lane and speed are what the getters read: the same functions)
        self._ego_now = (road, sumo_lane, speed, distance)
        position_m = native.vehicle_getLanePosition(EGO_ID)
        length_m, _shape, speed_limit_mps = self._lane(ls, lane_id)
        left_m = length_m - position_m  # of the ego's lane
        # The period's mean acceleration: SUMO's own value is only its last step's.
        acceleration = (speed - self._speed_before_mps) / (
            self.steps_per_decision * self.section.step_length_s
        )
        ego_state = _vehicle(
            (
                "ego",  # vehicle_id
                x,
                y,
                (90.0 - ego_values[angle_v]) * per_degree,  # heading_rad (math.radians)
                speed,
                lane_index,
                ego_values[length_v],
                ego_values[width_v],
                acceleration if low < acceleration < high else 0.0,  # acceleration_mps2
            )
        )
        if not in_junction and left_m < _LANE_END_M:
            edges = self.inputs.ego_edges
            index = native.vehicle_getRouteIndex(EGO_ID)
            if 0 <= index < len(edges) - 1 and self._is_dead_end(ls, lane_id, edges[index + 1]):
                events = (*events, "lane_ended")
        speeds = self.target_speeds_mps
        if self.ego_driver == "simulator":
            available: tuple[Maneuver, ...] = (_IDLE,)
            target_speed = min(speeds[-1], speed_limit_mps)
        else:
            target = self._target_index
            available = _available(
                lanes.to_left[decision_lane],
                lanes.to_right[decision_lane],
                target < len(speeds) - 1,
                target > 0,
            )
            target_speed = speeds[target]
        signal = period.next_tls
        if not period.next_tls_read:
            signal = _next_signal(native.vehicle_getNextTLS(EGO_ID))
        self._next_tls = signal
        signal_ahead = None
        now_s = native.simulation_getTime()
        if signal is not None:
            switch_in_s = max(0.0, native.trafficlight_getNextSwitch(signal[0]) - now_s)
            red_in_s, green_in_s = self._link_changes_s(ls, signal, switch_in_s)
            signal_ahead = SignalAhead(
                distance_m=max(0.0, signal[2]),
                state=_SIGNAL_STATES.get(signal[3], "off"),
                switch_in_s=switch_in_s,
                signal_id=signal[0],
                red_in_s=red_in_s,
                green_in_s=green_in_s,
            )
        reach_m = self._leader_reach_m  # (0: no shield reads it)
        reads_leader = reach_m > 0 and (in_junction or left_m < reach_m)
        return TrafficSnapshot(
            time_s=round(now_s - self._depart_time_s, 3),  # as ``_episode_time_s``
            ego=ego_state,
            others=tuple(others),
            available=available,
            crashed=period.crashed,
            off_road=False,
            route_finished=False,
            lane_count=lane_count,
            distance_m=distance if low < distance < high else 0.0,
            target_speed_mps=target_speed,
            speed_limit_mps=speed_limit_mps,
            lane_heading_rad=self._lane_heading_rad(ls, lane_id, position_m),
            ego_lane_offset_m=(
                float(native.vehicle_getLateralLanePosition(EGO_ID))
                if self._reads_lane_offset
                else 0.0
            ),
            lane_changed=period.lane_changed,
            events=events,
            lanes_ahead=self._lanes_ahead(ls, lane_id, road, position_m),
            signal=signal_ahead,
            # (max(0.0, left_m) written out: the first unless the second is larger)
            junction_distance_m=left_m if not in_junction and left_m > 0.0 else 0.0,
            junction_foes=self._junction_foes(ls, signal_ahead) if self._wants_foes else (),
            route_leader=self._route_leader(native, found, speed_v) if reads_leader else None,
            route_length_m=self._route_length_m,
            ran_red_light=period.ran_red_light,
            emergency_brake=period.emergency_brake,
            signals=self._signal_lights(ls, x, y) if drawn else (),
        )

    def _route_leader(self, native: Any, found: dict[str, Any], speed_v: int) -> RouteLeader | None:
        """The vehicle ahead along the ego's route lanes within ``_leader_reach_m``
        (``vehicle.getLeader``: through the junction, on the internal lane the ego will take),
        or None. SUMO measures its gap from the ego's front bumper plus its minGap."""
        leader_id, gap_m = native.vehicle_getLeader(EGO_ID, self._leader_reach_m)
        if not leader_id or not -_SENTINEL < gap_m < _SENTINEL:
            return None
        values = found.get(leader_id)  # the context's reading, where it is that near
        speed = values[speed_v] if values is not None else native.vehicle_getSpeed(leader_id)
        return RouteLeader(leader_id, gap_m + self._ego_min_gap_m, speed)

    def _lanes_ahead(
        self, ls: Any, lane_id: str, road: str, position_m: float
    ) -> tuple[LaneAhead, LaneAhead, LaneAhead]:
        """Left, own and right lane along the route (``vehicle.getBestLanes``): how far the ego
        can drive in each before it must have left it, and whether that reaches the route's
        end. In a junction the lanes are those of the edge it leads to."""
        in_junction = road.startswith(":")
        if not in_junction:
            # Off junctions the three lanes follow from the lane alone (its ``getBestLanes``,
            # kept): worked out once per lane, only the distance left moves with the ego.
            plan = self._lane_plans.get(lane_id)
            if plan is None:
                plan = self._lane_plans[lane_id] = self._lane_plan(ls, lane_id)
            left, own, right = plan
            # (each written out, not a generator: most plans are three lanes that continue)
            if not isinstance(left, LaneAhead):
                left = LaneAhead(True, False, max(0.0, left[0] - position_m), left[1])
            if not isinstance(own, LaneAhead):
                own = LaneAhead(True, False, max(0.0, own[0] - position_m), own[1])
            if not isinstance(right, LaneAhead):
                right = LaneAhead(True, False, max(0.0, right[0] - position_m), right[1])
            return left, own, right
        best = self._best_lanes_of(ls, lane_id)
        lane_id = self._lane_after_junction(ls, lane_id) or lane_id
        position_m = 0.0
        edge, _, index_text = lane_id.rpartition("_")
        # The lanes that reach farthest are the ones that continue (SUMO looks a few edges or
        # about 3 km ahead; a valid route has at least one lane through).
        farthest_m = max((float(entry[1]) for entry in best.values()), default=0.0)
        found = []
        for offset in (1, 0, -1):  # SUMO's lane index grows to the left
            neighbour = f"{edge}_{int(index_text) + offset}"
            entry = best.get(neighbour)
            if entry is None and not edge.startswith(":"):
                # Inside a junction getBestLanes lists only the lane the connection leads to;
                # the lanes beside it on the next edge are read from the network instead.
                found.append(self._lane_beyond_junction(ls, edge, neighbour))
                continue
            if entry is None:
                found.append(NO_LANE)
                continue
            continues = float(entry[1]) >= farthest_m - 1.0
            left_m = max(0.0, float(entry[1]) - position_m)
            found.append(LaneAhead(True, continues, math.inf if continues else left_m))
        return found[0], found[1], found[2]

    def _best_lanes_of(self, ls: Any, lane_id: str) -> dict[str, Any]:
        """``vehicle.getBestLanes`` by lane, read on the ego's first time in ``lane_id``."""
        best = self._best_lanes.get(lane_id)
        if best is None:
            best = {entry[0]: entry for entry in ls.vehicle.getBestLanes(EGO_ID)}
            self._best_lanes[lane_id] = best
        return best

    def _lane_plan(self, ls: Any, lane_id: str) -> tuple[LaneAhead | tuple[float, int], ...]:
        """Left, own and right lane of ``lane_id`` (not a junction's) as ``_lanes_ahead`` gives
        them: a ``LaneAhead`` where it is the same wherever the ego is on the lane (absent,
        or continuing), else how far that lane reaches along the route [m] and its
        ``changes_beyond`` (how many lanes on, away from the ego, one continues)."""
        best = self._best_lanes_of(ls, lane_id)
        edge, _, index_text = lane_id.rpartition("_")
        farthest_m = max((float(entry[1]) for entry in best.values()), default=0.0)
        enters = self._lanes_of(ls, edge).enters

        def reach_m(index: int) -> float | None:  # None: no lane there the ego may drive on
            entry = best.get(f"{edge}_{index}")
            return None if entry is None or not enters[index] else float(entry[1])

        plan: list[LaneAhead | tuple[float, int]] = []
        for offset in (1, 0, -1):  # SUMO's lane index grows to the left
            index = int(index_text) + offset
            here = reach_m(index)
            if here is None:
                plan.append(NO_LANE)
            elif here >= farthest_m - 1.0:
                plan.append(LaneAhead(True, True, math.inf))
            else:
                beyond = 0
                for step in itertools.count(1) if offset else ():
                    further = reach_m(index + step * offset)
                    if further is None:
                        break
                    if further >= farthest_m - 1.0:
                        beyond = step
                        break
                plan.append((here, beyond))
        return tuple(plan)

    def _junction_foes(self, ls: Any, signal: SignalAhead | None) -> tuple[JunctionFoe, ...]:
        """Vehicles approaching a conflict with the ego's path in the junctions within the
        neighbour radius (``vehicle.getJunctionFoes``): crossing and merging streams, signalised
        or not, the ones the ego's lane slots never show (they come from the side); with
        ``yield_green = "give_way"`` at a green that gives way, the traffic it yields to."""
        found = []
        if (
            self._wants_yield_foes
            and signal is not None
            and signal.state == "yield"
            and signal.distance_m <= self.section.neighbour_radius_m
        ):
            found.extend(self._yield_foes(ls, signal.distance_m))
        native = ls.libsumo._libsumo  # (as _snapshot's calls)
        for foe in native.vehicle_getJunctionFoes(EGO_ID, self.section.neighbour_radius_m):
            foe_id, ego_m, foe_m, ego_exit_m, foe_exit_m = foe[:5]
            ego_yields, foe_yields = bool(foe[7]), bool(foe[8])
            values = (ego_m, foe_m, ego_exit_m, foe_exit_m)
            if any(abs(v) >= _SENTINEL for v in values):
                continue
            if any(f.vehicle_id == foe_id for f in found):
                continue  # listed by both: SUMO's own geometry
            speed = float(native.vehicle_getSpeed(foe_id))
            found.append(
                JunctionFoe(
                    str(foe_id),
                    float(ego_m),
                    float(ego_exit_m),
                    float(foe_m),
                    float(foe_exit_m),
                    speed if abs(speed) < _SENTINEL else 0.0,
                    ego_yields,
                    foe_yields,
                )
            )
        return tuple(found)

    def _yield_foes(self, ls: Any, line_m: float) -> list[JunctionFoe]:
        """The traffic a green that gives way (``g``, ``line_m`` ahead) yields to, which
        ``vehicle.getJunctionFoes`` does not list (SUMO 1.28: at a left turn with an internal
        waiting position, not one oncoming car, docs/generalisation-log.md): the vehicles on the
        internal lanes that cross the ego's connection (``lane.getInternalFoes``) and those about
        to enter one from its incoming lane on a prioritised green (``G``). The conflict area is
        taken whole: for the ego its connection's internal lanes, from the stop line on; for a
        foe its internal lane. The ego gives way to each (``ego_yields``)."""
        link = next(iter(ls.vehicle.getNextLinks(EGO_ID)), None)
        if link is None or link[5] != "g" or not link[4]:
            return []
        via = [str(link[4])]
        while len(via) < 4:  # an internal waiting position splits the connection in parts
            onward = ls.lane.getLinks(via[-1])
            if not onward or not onward[0][4]:
                break
            via.append(str(onward[0][4]))
        ego_exit_m = line_m + sum(self._lane(ls, lane)[0] for lane in via)
        found: list[JunctionFoe] = []
        for incoming, foe_lane in self._feeding(ls, via):
            foe_length_m, length_m = self._lane(ls, foe_lane)[0], self._lane(ls, incoming)[0]
            if not any(o[4] == foe_lane and o[5] == "G" for o in ls.lane.getLinks(incoming)):
                continue  # that stream has no green now (or must give way itself)
            candidates = [
                (v, -float(ls.vehicle.getLanePosition(v)))
                for v in ls.lane.getLastStepVehicleIDs(foe_lane)
            ]
            for vehicle in ls.lane.getLastStepVehicleIDs(incoming):
                ahead = next(iter(ls.vehicle.getNextLinks(vehicle)), None)
                if ahead is not None and ahead[4] == foe_lane:  # it takes that connection
                    distance_m = length_m - float(ls.vehicle.getLanePosition(vehicle))
                    candidates.append((vehicle, distance_m))
            for vehicle, distance_m in candidates:
                if vehicle == EGO_ID or any(f.vehicle_id == vehicle for f in found):
                    continue
                speed = float(ls.vehicle.getSpeed(vehicle))
                found.append(
                    JunctionFoe(
                        str(vehicle),
                        line_m,
                        ego_exit_m,
                        distance_m,
                        distance_m + foe_length_m,
                        speed if abs(speed) < _SENTINEL else 0.0,
                        True,
                        False,
                    )
                )
        return found

    def _feeding(self, ls: Any, via: list[str]) -> tuple[tuple[str, str], ...]:
        """(incoming lane, internal lane) of every connection of the junction whose internal
        lane crosses one of ``via`` (the network's, cached per connection; which of them has a
        green is read when asked)."""
        cached = self._feeders.get(via[0])
        if cached is not None:
            return cached
        crossing = {str(f) for lane in via for f in ls.lane.getInternalFoes(lane)}
        junction = via[0][1:].rsplit("_", 2)[0]  # an internal lane is :JUNCTION_LINK_LANE
        feeders = []
        for edge in ls.junction.getIncomingEdges(junction):
            for index in range(int(ls.edge.getLaneNumber(edge))):
                incoming = f"{edge}_{index}"
                for onward in ls.lane.getLinks(incoming):
                    if str(onward[4]) in crossing:
                        feeders.append((incoming, str(onward[4])))
        self._feeders[via[0]] = tuple(feeders)
        return self._feeders[via[0]]

    def _lane_beyond_junction(self, ls: Any, edge: str, lane_id: str) -> LaneAhead:
        """A lane of the edge after the junction the ego is in: absent, or whether it leads on
        to the route's edge after that one (else it must be left within its length)."""
        index = int(lane_id.rpartition("_")[2])
        lanes = self._lanes_of(ls, edge)
        if not 0 <= index < len(lanes.index) or not lanes.enters[index]:
            return NO_LANE
        edges = self.inputs.ego_edges
        before = ls.vehicle.getRouteIndex(EGO_ID)  # in a junction, still the edge before it
        on_route = 0 <= before < len(edges) - 2 and edges[before + 1] == edge
        if not on_route or not self._is_dead_end(ls, lane_id, edges[before + 2]):
            return LaneAhead(present=True)  # it leads on (or the route ends on this edge)
        return LaneAhead(True, False, self._lane(ls, lane_id)[0])

    def _link_changes_s(
        self, ls: Any, signal: tuple[str, int, float, str], switch_in_s: float
    ) -> tuple[float, float]:
        """Until the ego's link of ``signal`` turns red, and until it shows green ("g" or "G"):
        the rest of the running phase, then the program's phases in order (their default
        durations: an actuated program's may differ) until one is red (green) for the link;
        0 where it is now, inf where no phase is (or there is no program). One pass for both:
        from a red, the program's next switch is often another approach's, to red again."""
        tls, index, _distance, state = signal
        red_in_s = 0.0 if state in "ru" else math.inf
        green_in_s = 0.0 if state in "gG" else math.inf
        phases = self._program_phases(ls, tls)
        current = ls.libsumo._libsumo.trafficlight_getPhase(tls)  # (as _snapshot's calls)
        if not phases or not 0 <= current < len(phases):
            return red_in_s, green_in_s  # a state set from outside (``setRedYellowGreenState``)
        # The walk's course is the program's, the phase's, the link's and its state's: worked
        # out once each (``_walk``); only the running phase's rest (``switch_in_s``) moves, and
        # the sums start from it, the durations added one by one in the walk's order.
        key = (tls, current, index, state)
        walk = self._link_walks.get(key)
        if walk is None or walk[0] is not phases:
            walk = self._link_walks[key] = (phases, *_walk(phases, current, index, state))
        _phases, durations, red_after, green_after = walk
        until_s = switch_in_s
        if red_after == 0:
            red_in_s = until_s
        elif green_after == 0:
            green_in_s = until_s
        for added, duration_s in enumerate(durations, 1):
            until_s += duration_s
            if added == red_after:
                red_in_s = until_s
            elif added == green_after:
                green_in_s = until_s
        return red_in_s, green_in_s

    def _program_phases(self, ls: Any, tls: str) -> list[tuple[float, str]]:
        """(default duration, state) of each phase of the signal's running program, looked up
        once per program."""
        program = ls.libsumo._libsumo.trafficlight_getProgram(tls)  # (as _snapshot's calls)
        key = (tls, program)
        phases = self._programs.get(key)
        if phases is None:
            phases = []
            for logic in ls.trafficlight.getAllProgramLogics(tls):
                if logic.programID == program:
                    phases = [(float(p.duration), str(p.state)) for p in logic.phases]
            self._programs[key] = phases
        return phases

    def _signal_lights(self, ls: Any, x_m: float, y_m: float) -> tuple[SignalLight, ...]:
        """Every signal head within the neighbour radius, at its stop line (for drawing)."""
        if self._signal_heads is None:
            self._signal_heads = {}
            for tls in ls.trafficlight.getIDList():
                heads: dict[str, tuple[int, float, float]] = {}
                for index, links in enumerate(ls.trafficlight.getControlledLinks(tls)):
                    for incoming, _outgoing, _via in links:
                        if incoming not in heads:
                            x, y = ls.lane.getShape(incoming)[-1]
                            heads[incoming] = (index, float(x), float(y))
                if heads:
                    self._signal_heads[tls] = list(heads.values())
                    xs = [h[1] for h in heads.values()]
                    ys = [h[2] for h in heads.values()]
                    self._signal_centres[tls] = (sum(xs) / len(xs), sum(ys) / len(ys))
        radius = self.section.neighbour_radius_m
        lights: list[SignalLight] = []
        state_of = ls.libsumo._libsumo.trafficlight_getRedYellowGreenState  # (as _snapshot's)
        for tls, (cx, cy) in self._signal_centres.items():
            if math.hypot(cx - x_m, cy - y_m) > radius:
                continue
            state = state_of(tls)
            shown = self._lights.get((tls, state))
            if shown is None:  # the heads of one signal in one state, made once
                shown = self._lights[(tls, state)] = tuple(
                    SignalLight(
                        x, y, _SIGNAL_STATES.get(state[i] if i < len(state) else "o", "off")
                    )
                    for i, x, y in self._signal_heads[tls]
                )
            lights += shown
        return tuple(lights)


WARMUPS_PREFIX = "drive-rl-warmups-"
"""A backend's own saved warm-ups live in ``<tmp>/drive-rl-warmups-<pid>-<random>``."""


def warmup_folder() -> str:
    """A new folder for this process's saved warm-ups (removed at ``close``), after removing
    those of processes that are gone: a worker killed with SIGKILL never closes its backend,
    and its folder names its pid, so the next backend to make one can tell it is stale. A pid
    that another process has since taken keeps its folder until that one ends too; folders of
    the older name without a pid are left alone (their owner cannot be told)."""
    root = Path(tempfile.gettempdir())
    for folder in root.glob(f"{WARMUPS_PREFIX}*-*"):
        owner = folder.name[len(WARMUPS_PREFIX) :].partition("-")[0]
        if owner.isdigit() and not _alive(int(owner)):
            shutil.rmtree(folder, ignore_errors=True)
    return tempfile.mkdtemp(prefix=f"{WARMUPS_PREFIX}{os.getpid()}-", dir=root)


def _alive(pid: int) -> bool:
    """Whether process ``pid`` exists (one of another user's counts)."""
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


_PRIORITY_LINK_STATES = ("G", "M")
"""Link states that give way to no one: priority green, and a major link without a signal."""


@dataclasses.dataclass(frozen=True, slots=True)
class _EdgeLanes:
    """An edge's lanes as the ego's vehicle class may use them, by SUMO lane index (0 the
    rightmost). Lane index and count in a snapshot are over the lanes it may drive on: where
    it may drive on none, over all of them."""

    count: int
    """Lanes the ego may drive on (all the edge's, where it may drive on none)."""
    index: tuple[int, ...]
    """drive-rl's lane index of each SUMO lane: how many lanes the ego may drive on lie to its
    left (0 the leftmost; a lane it may not drive on gets that of the first one to its right
    the ego may drive on, else the rightmost's)."""
    enters: tuple[bool, ...]
    """The ego may drive on it (``lane.getAllowed`` / ``getDisallowed``)."""
    to_left: tuple[bool, ...]
    """A change to the left from it is possible: a lane there the ego may drive on, and the
    lane lets the ego's class change left (``lane.getChangePermissions``: SUMO checks the lane
    changed from; a ``changeLeft`` marking)."""
    to_right: tuple[bool, ...]


def _edge_lanes(ls: Any, edge: str, vehicle_class: str) -> _EdgeLanes:
    """What ``_EdgeLanes`` says of ``edge``, read through libsumo."""
    lanes = [f"{edge}_{i}" for i in range(int(ls.edge.getLaneNumber(edge)))]

    def may_enter(lane: str) -> bool:
        allowed = ls.lane.getAllowed(lane)
        if allowed:
            return vehicle_class in allowed
        return vehicle_class not in ls.lane.getDisallowed(lane)

    enters = tuple(may_enter(lane) for lane in lanes)
    if not any(enters):  # not the ego's road (a bus road, a tram line): every lane counts
        enters = (True,) * len(lanes)
        to_left = tuple(i + 1 < len(lanes) for i in range(len(lanes)))
        to_right = tuple(i > 0 for i in range(len(lanes)))
    else:
        to_left = tuple(
            i + 1 < len(lanes)
            and enters[i + 1]
            and vehicle_class in ls.lane.getChangePermissions(lane, 1)
            for i, lane in enumerate(lanes)
        )
        to_right = tuple(
            i > 0 and enters[i - 1] and vehicle_class in ls.lane.getChangePermissions(lane, -1)
            for i, lane in enumerate(lanes)
        )
    count = sum(enters)
    index = tuple(min(count - 1, sum(enters[i + 1 :])) for i in range(len(lanes)))
    return _EdgeLanes(count, index, enters, to_left, to_right)


@dataclasses.dataclass
class _Period:
    """What happened to the ego during one decision period."""

    crashed: bool = False
    lane_changed: bool = False
    ran_red_light: bool = False
    emergency_brake: bool = False
    events: list[str] = dataclasses.field(default_factory=list)
    # read after the period's last step (None: the snapshot reads them itself)
    ego_now: _EgoNow | None = None
    next_tls: tuple[str, int, float, str] | None = None
    next_tls_read: bool = False


_CONTEXT: list[int] = []


def _context_variables(c: Any) -> list[int]:
    """What the snapshot reads of the ego and each neighbour (position, angle, speed, lane
    index, road, length, width), as libsumo's variable ids (looked up once)."""
    if not _CONTEXT:
        names = ("POSITION", "ANGLE", "SPEED", "LANE_INDEX", "ROAD_ID", "LENGTH", "WIDTH")
        _CONTEXT.extend(getattr(c, f"VAR_{name}") for name in names)
    return _CONTEXT


def _available(left: bool, right: bool, faster: bool, slower: bool) -> tuple[Maneuver, ...]:
    """The maneuvers a snapshot offers, in ``Maneuver``'s order (IDLE always): one tuple per
    combination, made once."""
    key = (left, right, faster, slower)
    found = _AVAILABLE.get(key)
    if found is None:
        offered = (left, True, right, faster, slower)
        found = _AVAILABLE[key] = tuple(m for m, ok in zip(Maneuver, offered, strict=True) if ok)
    return found


_AVAILABLE: dict[tuple[bool, bool, bool, bool], tuple[Maneuver, ...]] = {}


def _walk(
    phases: list[tuple[float, str]], current: int, index: int, state: str
) -> tuple[tuple[float, ...], int | None, int | None]:
    """``_link_changes_s``' walk through the program from phase ``current`` for link ``index``
    (now ``state``): the durations it adds, in order, up to the last that counts, and after how
    many of them the link's red and its green come (None: now, or never)."""
    red_set, green_set = state in "ru", state in "gG"
    red_after: int | None = None
    green_after: int | None = None
    added: list[float] = []
    for step in range(1, len(phases)):
        duration_s, states = phases[(current + step) % len(phases)]
        link = states[index] if index < len(states) else ""
        if link and link in "ru" and not red_set:
            red_set, red_after = True, len(added)
        elif link and link in "gG" and not green_set:
            green_set, green_after = True, len(added)
        if red_set and green_set:
            break
        added.append(duration_s)
    last = max(n for n in (red_after, green_after, 0) if n is not None)
    return tuple(added[:last]), red_after, green_after


def _next_signal(upcoming: Any) -> tuple[str, int, float, str] | None:
    """The first of ``vehicle.getNextTLS``: (signal id, link index, distance, state char)."""
    if not upcoming:
        return None
    tls, index, distance, state = upcoming[0]
    return str(tls), int(index), float(distance), str(state)


def route_polyline(net: Any, edges: Sequence[str]) -> tuple[tuple[float, float], ...]:
    """The ego's route as one polyline along lanes it may take: on each edge the lane nearest
    the middle among those with a connection to the route's next edge (and that a car may use),
    then through the junction on that connection's internal lane, so a turn is drawn from the
    lane that makes it (not from lane n // 2, which may be a turn lane the route does not take)."""
    points: list[tuple[float, float]] = []
    for i, edge_id in enumerate(edges):
        edge = net.getEdge(edge_id)
        lanes = edge.getLanes()
        connections = (
            {c.getFromLane().getIndex(): c for c in edge.getConnections(net.getEdge(edges[i + 1]))}
            if i + 1 < len(edges)
            else {}
        )
        usable = [lane.getIndex() for lane in lanes if lane.allows("passenger")]
        candidates = [k for k in usable if k in connections] or list(connections) or usable
        candidates = candidates or [lane.getIndex() for lane in lanes]
        middle = (len(lanes) - 1) / 2
        pick = min(candidates, key=lambda k: (abs(k - middle), -k))  # a tie: n // 2, as before
        points += [(float(x), float(y)) for x, y in lanes[pick].getShape()]
        via = connections[pick].getViaLaneID() if pick in connections else ""
        if via:
            points += [(float(x), float(y)) for x, y in net.getLane(via).getShape()]
    return tuple(points)
