"""The plain data that crosses layers: maneuvers, vehicle states, traffic snapshots.

Every backend turns its simulator into these frozen records (SI units, world frame), so nothing
above ``traffic/`` ever touches a simulator API (SMARTS' ``Provider -> ProviderState`` pattern).
"""

from __future__ import annotations

import math
import operator
from dataclasses import dataclass, field, fields
from enum import IntEnum
from typing import NamedTuple, Protocol, TypeVar

import numpy as np

_T = TypeVar("_T")


class Maneuver(IntEnum):
    """A behavior-planning decision; highway-env's meta-action order, so its mapping is identity."""

    LANE_LEFT = 0
    IDLE = 1
    LANE_RIGHT = 2
    FASTER = 3
    SLOWER = 4


N_MANEUVERS = len(Maneuver)


def _pickled_by_values(cls: type[_T]) -> type[_T]:
    """Pickle ``cls`` as (class, field values): the dataclass's own pickling of a slots class
    looks its fields up by name (``dataclasses.fields``) for every object on both sides, most of
    what a step info carrying a snapshot cost the pool's pipes (a worker sends one per decision
    where a recorder may want it). The object unpickled is the same: ``cls(*values)``."""
    names = [f.name for f in fields(cls)]  # type: ignore[arg-type]
    if len(names) < 2:  # attrgetter of one name gives the value, not a tuple of values
        raise TypeError(f"{cls.__name__}: pickled by values needs two fields or more")
    values = operator.attrgetter(*names)

    def __reduce__(self: _T) -> tuple[type[_T], tuple]:
        return cls, values(self)

    cls.__reduce__ = __reduce__  # type: ignore[assignment, method-assign]
    return cls


EGO_DRIVERS = ("policy", "simulator")
"""Who drives the ego: the policy's maneuvers, or the simulator's own driver model (the ``rule``
baseline: IDM + MOBIL in highway-env, SUMO's car-following and lane-change models)."""


class VehicleState(NamedTuple):
    """One vehicle in the world frame.

    A named tuple, not a frozen dataclass like the other records: a backend makes one per
    vehicle near the ego every decision, and a frozen dataclass sets each of its nine fields
    through ``object.__setattr__`` (about 3.5 times a tuple's cost). The fields, defaults,
    keyword construction, repr, immutability and pickling by values are the same; unlike the
    dataclass it also compares equal to a plain tuple of the same values."""

    vehicle_id: str
    x_m: float
    y_m: float
    heading_rad: float  # 0 along +x, counter-clockwise positive
    speed_mps: float
    lane_index: int  # 0 = leftmost lane of its road (highway-env's convention)
    length_m: float = 5.0
    width_m: float = 2.0
    acceleration_mps2: float = 0.0

    @property
    def velocity_mps(self) -> tuple[float, float]:
        return (
            self.speed_mps * float(np.cos(self.heading_rad)),
            self.speed_mps * float(np.sin(self.heading_rad)),
        )


@_pickled_by_values
@dataclass(frozen=True, slots=True)
class LaneAhead:
    """A lane beside the ego (or its own) as the ego's route sees it."""

    present: bool = False
    continues: bool = True
    """It runs along the ego's route to the route's end (no lane drop, no turn it cannot make)."""
    distance_m: float = math.inf
    """How far the ego can drive on in it along its route before it must have left it [m]."""
    changes_beyond: int = 0
    """A lane beside the ego that does not continue: the lane changes from it, on away from the
    ego, to the nearest lane beyond it that does (0: it continues, none beyond does, or not
    known: highway-env, and inside a SUMO junction)."""


NO_LANE = LaneAhead()
OPEN_LANE = LaneAhead(present=True)


@_pickled_by_values
@dataclass(frozen=True, slots=True)
class SignalAhead:
    """The next traffic signal on the ego's route, as its driver sees it."""

    distance_m: float  # from the ego's front bumper to the stop line
    state: str  # for the ego's link: "red", "yellow", "green", or "yield" (green, give way)
    switch_in_s: float = math.inf  # until its next switch (inf: not known)
    signal_id: str = ""
    red_in_s: float = math.inf
    """Until the ego's link shows red, along the signal's program: the rest of this phase plus
    the phases before red, a yellow's length included (0: red now; inf: not known, or no red
    in the program) [s]."""
    green_in_s: float = math.inf
    """Until the ego's link shows green ("g" or "G"), along the signal's program as
    ``red_in_s`` (0: green now; inf: not known, no program, or no green in it) [s]. From a red
    this is not the program's next switch (``switch_in_s``), which is often another approach's."""


@_pickled_by_values
@dataclass(frozen=True, slots=True)
class JunctionFoe:
    """A vehicle whose path crosses or merges with the ego's in a junction ahead (SUMO's
    ``vehicle.getJunctionFoes``): where each of the two enters and leaves the conflict area,
    measured along its own path from its front bumper [m], and who gives way there."""

    vehicle_id: str
    ego_distance_m: float  # until the ego enters the conflict area
    ego_exit_m: float  # until the ego has left it
    foe_distance_m: float  # until the foe enters it (<= 0: it is in it)
    foe_exit_m: float
    foe_speed_mps: float
    ego_yields: bool  # the ego must give way to it (it comes on a prioritised link)
    foe_yields: bool  # it must give way to the ego


@_pickled_by_values
@dataclass(frozen=True, slots=True)
class RouteLeader:
    """The vehicle ahead of the ego along the lanes its route takes (SUMO's
    ``vehicle.getLeader``), through a junction included: where a turn bends both paths, the
    ego's heading frame (the lane slots of ``env/observation.py``) can place it beside the ego."""

    vehicle_id: str
    gap_m: float  # the ego's front bumper to its rear bumper, along the ego's lanes [m]
    speed_mps: float  # along its own lane


@_pickled_by_values
@dataclass(frozen=True, slots=True)
class SignalLight:
    """One signal head (a controlled link's stop line) near the ego, for drawing."""

    x_m: float
    y_m: float
    state: str  # "red", "yellow", "green", "yield" or "off"


@_pickled_by_values
@dataclass(frozen=True, slots=True)
class TrafficSnapshot:
    """What a backend reports after reset or after one decision period."""

    time_s: float
    ego: VehicleState
    others: tuple[VehicleState, ...]
    available: tuple[Maneuver, ...]  # maneuvers the ego may take now
    crashed: bool = False
    off_road: bool = False
    route_finished: bool = False
    lane_count: int = 1  # lanes on the ego's current road
    distance_m: float = 0.0  # distance travelled along the road since reset
    target_speed_mps: float = 0.0
    speed_limit_mps: float = 30.0
    lowest_speed_mps: float = 0.0  # the lowest speed the ego keeps by choice; 0: it can stop
    lane_heading_rad: float = 0.0  # heading of the ego's lane where the ego is
    ego_lane_offset_m: float = 0.0
    """The ego's lateral offset to the left of its lane's centre line [m], read by a backend only
    where ``[observation] slot_frame = "lane"`` measures from it (0.0 otherwise)."""
    lane_changed: bool = False  # the ego completed or started a lane change this period
    events: tuple[str, ...] = field(default=())  # e.g. "teleported", "removed"
    # --- the road ahead along the ego's route (neutral values where a backend has none) ---
    lanes_ahead: tuple[LaneAhead, LaneAhead, LaneAhead] = (NO_LANE, OPEN_LANE, NO_LANE)
    """The lane to the ego's left, its own lane, the lane to its right."""
    signal: SignalAhead | None = None
    junction_distance_m: float = math.inf  # to the next junction on the route [m]
    junction_foes: tuple[JunctionFoe, ...] = ()  # vehicles crossing the ego's path ahead
    route_leader: RouteLeader | None = None
    """The leader along the route's lanes, where a backend reads one (SUMO: in a junction or
    approaching one, for the shield); None: none there, or not read."""
    route_length_m: float = 0.0  # the ego's route from where it entered; 0: an open road
    # --- what happened during the period ---
    ran_red_light: bool = False  # the ego's front crossed a stop line on red
    emergency_brake: bool = False  # a speed drop beyond max_decel (forced by the simulator)
    signals: tuple[SignalLight, ...] = ()  # signal heads near the ego, for drawing
    # (a step's are left out where no step info of the episode is drawn: ``drawn_steps``)

    def action_mask(self) -> np.ndarray:
        mask = _MASKS.get(self.available)
        if mask is None:
            mask = _MASKS[self.available] = np.zeros(N_MANEUVERS, dtype=bool)
            mask[[int(m) for m in self.available]] = True
        return mask.copy()


_MASKS: dict[tuple[Maneuver, ...], np.ndarray] = {}
"""The mask of each tuple of available maneuvers, made once (a snapshot hands out copies)."""


@_pickled_by_values
@dataclass(frozen=True, slots=True)
class Lane:
    """A lane centre line as a polyline in the world frame, for drawing."""

    lane_id: str
    points_m: tuple[tuple[float, float], ...]
    width_m: float = 4.0


@_pickled_by_values
@dataclass(frozen=True, slots=True)
class RoadGeometry:
    lanes: tuple[Lane, ...]
    route_m: tuple[tuple[float, float], ...] = ()  # the ego's route as a polyline, if it has one


class TrafficBackend(Protocol):
    """A traffic simulator as seen by drive-rl: three methods and the road to draw."""

    drawn_steps: bool
    """Whether anything draws the step snapshots of this episode (their ``signals``, which
    only drawing reads, may be left out otherwise); set by the env, True unless it says."""

    def reset(self, seed: int) -> TrafficSnapshot: ...

    def step(self, maneuver: Maneuver, acceleration_mps2: float | None = None) -> TrafficSnapshot:
        """One decision period. ``acceleration_mps2`` (a continuous command): the ego holds
        that acceleration for the period instead of the maneuver's speed change; the maneuver
        is then only its lateral part (a lane change, or IDLE)."""
        ...

    def close(self) -> None: ...

    def road(self) -> RoadGeometry: ...
