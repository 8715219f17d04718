"""The observation: a pure function of a snapshot, shared by every backend.

Layout (flat, float32, every entry in [-1, 1]):
    ego (5):           speed, target speed, lane position (0 leftmost .. 1 rightmost),
                       lane to the left exists, lane to the right exists
    N others (7 each): presence, dx, dy, dvx, dvy, cos dh, sin dh, in the ego's heading frame
                       (x ahead, y to the left), nearest first, absent rows all zero
    lane slots (6 x 4, with ``lane_slots``): the nearest vehicle ahead and behind in the lane
                       to the left, the ego's lane and the lane to the right, in that order; each
                       presence, bumper-to-bumper gap, relative speed, closing rate (1 / time to
                       collision, 1 at 1 s or less). An empty slot reads 0, 1, 0, 0 (free road).
                       Measured in ``slot_frame``: the ego's heading frame (``"ego"``), or the
                       ego lane's heading from its centre line (``"lane"``); the rows above
                       stay in the ego's heading frame either way (what the ego sees).
    road ahead (each part with its ``[observation]`` key, all on by default), along the ego's route:
      route_lanes (3 x 3):  for the lane to the left, the ego's own and the one to the right:
                            present, continues to the route's end, distance the ego can still
                            drive in it before it must have left it (1 = far or no end)
      traffic_signal (6):   next signal on the route: present, distance to its stop line,
                            red, yellow, green (1; 0.5: green that must give way, e.g. a left
                            turn across oncoming traffic), a countdown (/ 60 s; 1 = unknown):
                            with ``signal_countdown = "link"`` (the default) to the next
                            change of the ego's own link between stop and go (red/yellow:
                            until green; green/yield: until red), with ``"next_switch"`` to
                            the program's next switch
      junction (1):         distance to the next junction (1 = none within range)
      speed_limit (1):      the speed limit where the ego is
    trap (4, with ``trap_inputs``, off by default): the slow-leader trap of a lowest target speed
                       (``snapshot.lowest_speed_mps``; 0 on SUMO, where these read "no trap"):
                       how much slower than that lowest speed the own-lane leader drives
                       (0 = not slower, or none), the time until the gap to it closes at the
                       lowest speed (/ 10 s; 1 = 10 s or more, or never), and whether the lane to
                       the left / right is open: present, its leader and follower at least 2 m
                       and 2 s to collision at the current speeds, its leader not itself such a
                       slower one within 10 s at the lowest speed
Distances are normalised by ``range_m`` / ``lateral_range_m`` (road ahead: ``road_range_m``),
speeds by ``max_speed_mps``. highway-env fills the road ahead where it means something (a
merge lane that ends) and reads "open road" elsewhere: lanes that continue, no signal, no junction.

The nearest-vehicle rows change meaning whenever two vehicles swap places in the distance order;
the lane slots do not: slot 1 is always "my leader". That fixed meaning is what lets a small
network learn car following and gap acceptance within a few thousand decisions.
"""

from __future__ import annotations

import functools
import math
import struct
from typing import NamedTuple

import numpy as np

from drive_rl.config import ObservationConfig
from drive_rl.env import ttc_grid
from drive_rl.env.ego_frame import EgoFrame, ego_frame, slot_frame
from drive_rl.spaces import VehicleRows
from drive_rl.types import Maneuver, TrafficSnapshot

EGO_FEATURES = 5
VEHICLE_FEATURES = 7
LANE_SLOTS = 6  # (left, own, right) x (ahead, behind)
SLOT_FEATURES = 4
_FREE_SLOT = (0.0, 1.0, 0.0, 0.0)  # presence, gap, relative speed, closing rate
_FREE_SLOTS = _FREE_SLOT * LANE_SLOTS
_LANE_LEFT, _LANE_RIGHT = Maneuver.LANE_LEFT, Maneuver.LANE_RIGHT  # (an enum class's attribute
# lookup goes through its metaclass's __getattr__ hook: read once, not every decision)


ROUTE_LANE_FEATURES = 9  # (left, own, right) x (present, continues, distance)
SIGNAL_FEATURES = 6
_GREEN_FEATURE = {"green": 1.0, "yield": 0.5}  # the signal block's green entry, by state
_SWITCH_SCALE_S = 60.0
TRAP_FEATURES = 4  # leader's speed below the lowest target, time to close, left open, right open
_TRAP_SCALE_S = 10.0  # the time to close is read over this, and a lane's leader within it traps
_OPEN_GAP_M = 2.0  # a neighbour lane is open with its leader and follower this far at least
_OPEN_TTC_S = 2.0  # ... and this long to collision at the current speeds (highway-teacher's check)


def _road_size(config: ObservationConfig) -> int:
    return (
        ROUTE_LANE_FEATURES * config.route_lanes
        + SIGNAL_FEATURES * config.traffic_signal
        + int(config.junction)
        + int(config.speed_limit)
        + TRAP_FEATURES * config.trap_inputs
    )


@functools.cache
def observation_size(config: ObservationConfig) -> int:
    if config.kind != "kinematics":
        return ttc_grid.state_count(config)  # another kind: refused there
    slots = LANE_SLOTS * SLOT_FEATURES if config.lane_slots else 0
    return EGO_FEATURES + VEHICLE_FEATURES * config.vehicles + slots + _road_size(config)


def vehicle_rows(config: ObservationConfig) -> VehicleRows | None:
    """Where the per-vehicle rows sit in the observation (what the ego-attention body attends
    over); the ego block, the lane slots and the road ahead are the ego's own row."""
    if config.kind != "kinematics":
        return None
    return VehicleRows(EGO_FEATURES, config.vehicles, VEHICLE_FEATURES)


def observe(snapshot: TrafficSnapshot, config: ObservationConfig) -> np.ndarray:
    if config.kind != "kinematics":
        return ttc_grid.observe_ttc_grid(snapshot, config)
    # Built as one list of Python floats and made an array once: numpy's per-call cost on a
    # few dozen values was most of the observation's time. The arithmetic is numpy's own
    # (IEEE doubles, operation by operation); cos, sin and hypot stay numpy's, on arrays.
    ego = snapshot.ego
    v_max = config.max_speed_mps
    lane_count, available = snapshot.lane_count, snapshot.available
    values: list[float] = [
        ego.speed_mps / v_max,
        snapshot.target_speed_mps / v_max,
        ego.lane_index / (lane_count - 1) if lane_count > 1 else 0.0,
        1.0 if _LANE_LEFT in available else 0.0,
        1.0 if _LANE_RIGHT in available else 0.0,
    ]
    slots: list[float] | tuple[float, ...] = _FREE_SLOTS if config.lane_slots else ()
    neighbours: tuple[Neighbour | None, ...] = (None,) * LANE_SLOTS
    kept = 0
    if snapshot.others:
        frame = ego_frame(snapshot)
        dx, dy = frame.dx, frame.dy
        nearest = nearest_within(dx, dy, config.range_m)[: config.vehicles]
        speeds, cos_of, sin_of = frame.speed, frame.cos_dh, frame.sin_dh
        ego_speed, lateral_m, range_m = ego.speed_mps, config.lateral_range_m, config.range_m
        for i in nearest:
            speed, cos_dh, sin_dh = speeds[i], cos_of[i], sin_of[i]
            values += (
                1.0,
                dx[i] / range_m,
                dy[i] / lateral_m,
                (speed * cos_dh - ego_speed) / v_max,  # relative, ego frame
                speed * sin_dh / v_max,
                cos_dh,
                sin_dh,
            )
        kept = len(nearest)
        if config.lane_slots or config.trap_inputs:
            neighbours = lane_neighbours(
                snapshot, config.lane_width_m, config.range_m, config.slot_frame
            )
        if config.lane_slots:
            slots = _lane_slots(neighbours, ego.speed_mps, config)
    if kept < config.vehicles:
        values += _ABSENT_ROW * (config.vehicles - kept)
    values += slots
    values += _road_ahead(snapshot, config)
    if config.trap_inputs:
        values += _trap(snapshot, neighbours, config)
    # Never let a simulator's sentinel or a NaN reach the policy: +-inf clip to +-1, NaN is 0.
    # (The doubles clipped, then rounded to float32: the same values as rounding first and
    # clipping, as this did with np.maximum and np.minimum, rounding being monotonic and +-1
    # exact in float32; NaN fails every comparison. Two numpy calls fewer: called cold, after
    # SUMO's steps, each cost 10-30 us, more than this loop.) The rounding is struct's native
    # "f", C's cast of each double to float as np.array(values, dtype=np.float32) does, at
    # half the cost of numpy's per-element conversion of a list.
    clipped = [1.0 if v > 1.0 else v if v >= -1.0 else -1.0 if v < -1.0 else 0.0 for v in values]
    obs = np.empty(len(clipped), dtype=np.float32)
    _packer(len(clipped)).pack_into(obs, 0, *clipped)  # type: ignore[arg-type]
    return obs


_ABSENT_ROW = (0.0,) * VEHICLE_FEATURES
_NEAR_TIE = 1e-12  # relative: two distances this close may order otherwise by numpy's hypot


def nearest_within(dx: list[float], dy: list[float], range_m: float) -> list[int]:
    """The indices of the vehicles at (``dx``, ``dy``) no farther than ``range_m`` (finite),
    the nearest first, ties in the given order: the order of their ``np.hypot`` distances,
    stably sorted.

    ``math.hypot`` and numpy's (the C library's) differ in the last bit for some pairs, each
    within an ulp of the exact distance, so they order two distances alike unless the two lie
    within a few ulps of each other (or one of them of ``range_m``): only then, or with a NaN,
    are the distances numpy's (an infinite one is infinite in both). Called right after SUMO's
    steps, ``np.hypot`` on two lists cost 17-21 us, more than this loop (docs/benchmarks.md)."""
    hypot = math.hypot
    distance = [hypot(x, y) for x, y in zip(dx, dy, strict=True)]
    near = range_m * (1.0 - _NEAR_TIE)
    far = range_m * (1.0 + _NEAR_TIE)
    kept = []
    for index, d in enumerate(distance):
        if d <= near:
            kept.append(index)
        elif not d > far:  # at the range's edge, or NaN
            return _nearest_by_numpy(dx, dy, range_m)
    kept.sort(key=distance.__getitem__)
    last = -1.0
    for index in kept:
        d = distance[index]
        if d - last <= d * _NEAR_TIE:  # a near tie (d is finite here: d <= near)
            return _nearest_by_numpy(dx, dy, range_m)
        last = d
    return kept


def _nearest_by_numpy(dx: list[float], dy: list[float], range_m: float) -> list[int]:
    """:func:`nearest_within` with numpy's distances throughout."""
    distance = np.hypot(dx, dy).tolist()
    return sorted(
        [i for i, d in enumerate(distance) if math.isfinite(d) and d <= range_m],
        key=distance.__getitem__,
    )


@functools.cache
def _packer(size: int) -> struct.Struct:
    """Packs ``size`` Python floats as native float32 (an observation's length)."""
    return struct.Struct(f"{size}f")


class Neighbour(NamedTuple):
    """The nearest vehicle in one lane slot."""

    gap_m: float  # bumper to bumper, >= 0
    forward_mps: float  # its speed along the ego's heading


_neighbour = functools.partial(tuple.__new__, Neighbour)
"""``Neighbour`` of a (gap, forward speed) tuple, as its ``__new__`` makes it (less the call)."""


def lane_neighbours(
    snapshot: TrafficSnapshot, lane_width_m: float, range_m: float, frame: str = "ego"
) -> tuple[Neighbour | None, ...]:
    """Leader and follower in the lanes to the left, the ego's own and to the right, in that
    order (6 slots, ``None`` where free within ``range_m``). Lanes are told apart by lateral
    offset in ``frame`` (``[observation] slot_frame``: the ego's heading, or its lane's from
    the lane's centre line; :func:`~drive_rl.env.ego_frame.slot_frame`), so this means the same
    on every backend."""
    if not snapshot.others:
        return (None,) * LANE_SLOTS
    key = (lane_width_m, range_m, frame)
    if _last_slots and _last_slots[0][0] is snapshot and _last_slots[0][1] == key:
        return _last_slots[0][2]
    found = _neighbours(slot_frame(snapshot, frame), snapshot.ego.length_m, lane_width_m, range_m)
    _last_slots[:] = [(snapshot, key, found)]
    return found


_last_slots: list[
    tuple[TrafficSnapshot, tuple[float, float, str], tuple[Neighbour | None, ...]]
] = []
"""The last snapshot's lane slots: the observation and the shield read the same ones."""


def lanes_beyond(
    snapshot: TrafficSnapshot, lane_width_m: float, range_m: float, frame: str = "ego"
) -> tuple[Neighbour | None, ...]:
    """Leader and follower two lanes to the left and two lanes to the right, in that order (4
    slots, as :func:`lane_neighbours`, in the same ``frame``): the vehicles that may change into
    the lane beside the ego at the same time as the ego does (the shield's
    ``watch_lane_beyond``)."""
    if not snapshot.others:
        return (None,) * 4
    return _neighbours(
        slot_frame(snapshot, frame), snapshot.ego.length_m, lane_width_m, range_m, _BEYOND_SLOTS
    )


def lane_offset(dy_m: float, lane_width_m: float) -> int:
    """The lane a vehicle ``dy_m`` to the ego's left (its slot frame) is in, counted from the ego's:
    -1 the lane to the left, 0 its own, +1 to the right (rounded half to even, as np.rint)."""
    return round(-dy_m / lane_width_m)


_BESIDE_SLOTS = {-1.0: 0, 0.0: 2, 1.0: 4}  # lane offset: -1 left, 0 own, +1 right; + 1 behind
_BEYOND_SLOTS = {-2.0: 0, 2.0: 2}  # two lanes to the left, two to the right; + 1 behind


def _neighbours(
    frame: EgoFrame,
    ego_length_m: float,
    lane_width_m: float,
    range_m: float,
    slot_of: dict[float, int] = _BESIDE_SLOTS,
) -> tuple[Neighbour | None, ...]:
    # In plain Python over the few vehicles around (the same arithmetic as numpy's: the lane is
    # rounded half to even as np.rint, ties in distance go to the first vehicle as np.argmin).
    best: list[tuple[float, float, float] | None] = [None] * (2 * len(slot_of))  # (|dx|, gap, v)
    isfinite, find_slot = math.isfinite, slot_of.get
    beside = slot_of is _BESIDE_SLOTS
    columns = (frame.dx, frame.dy, frame.length_m, frame.forward_mps)  # (M,) each
    for dx, dy, length, forward in zip(*columns, strict=True):
        offset = -dy / lane_width_m
        distance = abs(dx)
        gap = distance - 0.5 * (length + ego_length_m)  # bumper to bumper
        if not (isfinite(gap) and gap < range_m):
            continue
        # the lane: lane_offset(dy, lane_width_m), round() half to even; beside the ego by
        # comparisons, round()'s own lanes (-1 below -0.5 and above -1.5; 0 from -0.5 to 0.5,
        # both rounding to 0; +1 above 0.5 and below 1.5), which a NaN or an infinite offset
        # fails (round() was never called on those); a builtin's call fewer per vehicle
        if beside:
            if offset < -0.5:
                if not offset > -1.5:
                    continue
                slot = 0
            elif offset <= 0.5:
                slot = 2
            elif offset < 1.5:
                slot = 4
            else:
                continue
        else:
            found_slot = find_slot(round(offset)) if isfinite(offset) else None
            if found_slot is None:
                continue
            slot = found_slot
        if not dx > 0:
            slot += 1
        held = best[slot]
        if held is None or distance < held[0]:
            best[slot] = (distance, gap, forward)
    # (max(gap, 0.0) written out, and the tuple made as Neighbour's __new__ makes it: the
    # builtins' and a Python-level __new__'s call costs were most of this loop's)
    found: list[Neighbour | None] = []
    for held in best:
        if held is None:
            found.append(None)
        else:
            gap = held[1]
            found.append(_neighbour((0.0 if gap < 0.0 else gap, held[2])))
    return tuple(found)


def _lane_slots(
    neighbours: tuple[Neighbour | None, ...], ego_speed_mps: float, config: ObservationConfig
) -> list[float]:
    """The (6 x 4) lane-slot block, flattened."""
    out: list[float] = []
    for slot, neighbour in enumerate(neighbours):
        if neighbour is None:
            out += _FREE_SLOT
            continue
        ahead = slot % 2 == 0
        gap, forward = neighbour
        relative = forward - ego_speed_mps  # > 0: it pulls away / comes up
        closing = -relative if ahead else relative
        out += (
            1.0,
            gap / config.range_m,
            relative / config.max_speed_mps,
            # 1/s: 1 = a collision within 1 s (max(closing, 0) / max(gap, 1), written out)
            (0.0 if closing < 0.0 else closing) / (1.0 if gap < 1.0 else gap),
        )
    return out


def _road_ahead(snapshot: TrafficSnapshot, config: ObservationConfig) -> list[float]:
    """The road-ahead block (route lanes, signal, junction, speed limit), as configured."""
    # (min(x, 1.0), max(x, 0.0) and float(flag) written out as conditionals, with the builtins'
    # own choices: min keeps x unless 1.0 < x, max keeps x unless 0.0 > x, NaN stays; their
    # call costs were most of this block's)
    far = config.road_range_m
    parts: list[float] = []
    if config.route_lanes:
        for lane in snapshot.lanes_ahead:
            if lane.present:
                near = lane.distance_m / far
                parts += (1.0, 1.0 if lane.continues else 0.0, 1.0 if near > 1.0 else near)
            else:
                parts += (0.0, 0.0, 0.0)
    if config.traffic_signal:
        signal = snapshot.signal
        if signal is None:
            parts += (0.0, 1.0, 0.0, 0.0, 0.0, 1.0)
        else:
            state, distance_m, switch_in_s = signal.state, signal.distance_m, signal.switch_in_s
            if config.signal_countdown == "link":
                stops = state == "red" or state == "yellow"
                switch_in_s = signal.green_in_s if stops else signal.red_in_s
            near = (0.0 if distance_m < 0.0 else distance_m) / far
            switch = (0.0 if switch_in_s < 0.0 else switch_in_s) / _SWITCH_SCALE_S
            parts += (
                1.0,
                1.0 if near > 1.0 else near,
                1.0 if state == "red" else 0.0,
                1.0 if state == "yellow" else 0.0,
                _GREEN_FEATURE.get(state, 0.0),
                1.0 if switch > 1.0 else switch,
            )
    if config.junction:
        junction_m = snapshot.junction_distance_m
        near = (0.0 if junction_m < 0.0 else junction_m) / far
        parts.append(1.0 if near > 1.0 else near)
    if config.speed_limit:
        parts.append(snapshot.speed_limit_mps / config.max_speed_mps)
    return parts


def _trap(
    snapshot: TrafficSnapshot, neighbours: tuple[Neighbour | None, ...], config: ObservationConfig
) -> list[float]:
    """The trap block (see the module's docstring): what a policy needs to leave a lane before a
    leader slower than the ego's lowest target speed boxes it in (issue 27)."""
    lowest, speed = snapshot.lowest_speed_mps, snapshot.ego.speed_mps
    leader = neighbours[2]
    deficit, closes = 0.0, 1.0
    if leader is not None and leader.forward_mps < lowest:
        deficit = (lowest - leader.forward_mps) / config.max_speed_mps
        closes = min(leader.gap_m / (lowest - leader.forward_mps) / _TRAP_SCALE_S, 1.0)
    out = [deficit, closes]
    for maneuver, lead in ((Maneuver.LANE_LEFT, 0), (Maneuver.LANE_RIGHT, 4)):
        ahead, behind = neighbours[lead], neighbours[lead + 1]
        open_ = maneuver in snapshot.available
        if ahead is not None:
            open_ = open_ and _keeps_clear(ahead.gap_m, speed - ahead.forward_mps)
            if ahead.forward_mps < lowest:  # a slower one there too: reached at the lowest speed?
                open_ = open_ and ahead.gap_m >= (lowest - ahead.forward_mps) * _TRAP_SCALE_S
        if behind is not None:
            open_ = open_ and _keeps_clear(behind.gap_m, behind.forward_mps - speed)
        out.append(float(open_))
    return out


def _keeps_clear(gap_m: float, closing_mps: float) -> bool:
    return gap_m >= _OPEN_GAP_M and (closing_mps <= 0.0 or gap_m / closing_mps >= _OPEN_TTC_S)
