"""A rule-based safety shield: which maneuvers are safe now, from the snapshot alone.

The automated-driving RL literature keeps the learned policy inside a safety envelope rather
than hoping it learns one (Mirchevska et al. 2018, "High-level decision making for safe and
reasonable autonomous lane changing using reinforcement learning"; Alshiekh et al. 2018,
"Safe reinforcement learning via shielding"). This shield is the simple, explainable kind: a
gap and time-to-collision check per maneuver, on the lane slots of ``env/observation.py``.

    keep lane (IDLE, FASTER):  own-lane leader  gap >= min_gap + headway_s * speed,  TTC >= ttc_s
                               (FASTER at speed + faster_gain_mps); and the same for the
                               leader along the route's lanes where the slots miss it (a turn
                               places the car ahead beside the ego: ``snapshot.route_leader``)
    SLOWER:                    passes (the longitudinal fallback; but see the trap below)
    change lane to the side:   that lane's leader and follower, both checks each, and a gap
                               >= min_gap + lane_change_headway_s * the rear one's speed, plus
                               (``brake_decel_mps2`` > 0) the braking-leader distance of RSS;
                               with ``watch_lane_beyond`` the leader and follower two lanes
                               over too, as if already in the target lane (they may change
                               into it at the same time, as highway-env's drivers do)
    stop lines (``signal_decel_mps2`` > 0), for every maneuver but SLOWER: at the speed it
                               leads to, kept for ``signal_reaction_s``, the ego can still stop
                               before a red stop line (a yellow one: if it can stop for it now,
                               else it must cross before red; a green that must give way counts
                               as red unless ``yield_green = "give_way"``; a green that turns
                               red before the ego would cross: it must still be able to stop)
    lane ends (``lane_end_m`` > 0): no lane change into a lane that ends on the route within it;
                               in an own lane that ends, beside one that continues, no keep
                               (IDLE, FASTER, SLOWER) once less than min_gap + 2 x
                               ``lane_keep_s`` at its speed is left (the last chance to change),
                               nor, while the change into the lane that continues passes
                               every check, once less than that at the lane's speed limit
                               is left (a standing ego's missed gap); where more changes are
                               needed (an outer lane of three, an inner one of four, the route
                               off the far side), the change toward the lane that continues
                               passes and each chance comes one ``lane_keep_s`` earlier per
                               further change
    slow-leader trap (``trap_horizon_s`` > 0): an own-lane leader slower than the ego's lowest
                               speed (``snapshot.lowest_speed_mps``), reached within that time
                               at the ego's speed (at least that lowest one): only the passing
                               lane changes into a lane without such a leader (reached within it
                               at the lowest speed) pass, if there is one (SLOWER fails then too)
    junctions (``junction_gap_s`` > 0): a vehicle that has the right of way over the ego's path
                               ahead (or is on it already): the ego clears the conflict area
                               that long before it, comes that long after it, or can still stop

It is a pure function of a snapshot (shared by every backend, like observation and reward).
``DrivingEnv`` narrows ``info["action_mask"]`` to the passing maneuvers, so masking agents
(DQN, actor-critic) never choose a failing one, and replaces a failing maneuver that an
unmasked policy (random, Stable-Baselines3) picks by :func:`fallback`, the post-posed shield.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

from drive_rl.config import ObservationConfig, SafetyConfig
from drive_rl.env.ego_frame import slot_frame
from drive_rl.env.observation import Neighbour, lane_neighbours, lane_offset, lanes_beyond
from drive_rl.types import (
    N_MANEUVERS,
    JunctionFoe,
    LaneAhead,
    Maneuver,
    SignalAhead,
    TrafficSnapshot,
)

_LEFT, _OWN, _RIGHT = 0, 2, 4  # slot index of each lane's leader; its follower is the next one


def _ttc_s(gap_m: float, closing_mps: float) -> float:
    return gap_m / closing_mps if closing_mps > 1e-6 else math.inf


def _clear_ahead(leader: Neighbour | None, ego_speed: float, config: SafetyConfig) -> bool:
    if leader is None:
        return True
    closing = ego_speed - leader.forward_mps
    return leader.gap_m >= config.min_gap_m and _ttc_s(leader.gap_m, closing) >= config.ttc_s


def _clear_behind(follower: Neighbour | None, ego_speed: float, config: SafetyConfig) -> bool:
    if follower is None:
        return True
    closing = follower.forward_mps - ego_speed
    return follower.gap_m >= config.min_gap_m and _ttc_s(follower.gap_m, closing) >= config.ttc_s


def _keeps_distance(gap_m: float, rear_mps: float, front_mps: float, config: SafetyConfig) -> bool:
    """The lane-change gap rule: ``lane_change_headway_s`` of time gap at the rear vehicle's
    speed, and with ``brake_decel_mps2`` RSS's safe distance: the rear one reacts for that
    headway, then brakes; the front one brakes at once, harder (``leader_decel_mps2``)."""
    # (max() written out here and below: the builtin's call cost more than these checks; each
    # conditional makes max's own choice, the first argument unless the second is larger)
    rear = 0.0 if rear_mps < 0.0 else rear_mps
    front = 0.0 if front_mps < 0.0 else front_mps
    needed = config.min_gap_m + rear * config.lane_change_headway_s
    if config.brake_decel_mps2 > 0:
        stopping = rear**2 / (2.0 * config.brake_decel_mps2)
        margin = stopping - front**2 / (2.0 * config.leader_decel_mps2)
        needed += margin if margin > 0.0 else 0.0  # max(0.0, margin)
    return gap_m >= needed


def _clear_to_change(
    leader: Neighbour | None, follower: Neighbour | None, ego_speed: float, config: SafetyConfig
) -> bool:
    """The target lane of a lane change: gap and TTC both ways, then the gap rule both ways."""
    if not (_clear_ahead(leader, ego_speed, config) and _clear_behind(follower, ego_speed, config)):
        return False
    if leader is not None and not _keeps_distance(
        leader.gap_m, ego_speed, leader.forward_mps, config
    ):
        return False
    return follower is None or _keeps_distance(
        follower.gap_m, follower.forward_mps, ego_speed, config
    )


def safe_mask(
    snapshot: TrafficSnapshot, config: SafetyConfig, observation: ObservationConfig
) -> np.ndarray:
    """The snapshot's available maneuvers that pass the checks, as a (5,) bool mask.

    Never empty: where nothing passes, the available longitudinal fallback stays (SLOWER,
    else IDLE), since braking is the best a behaviour planner can still ask for."""
    return np.array(safe_maneuvers(snapshot, config, observation), dtype=bool)


def available_flags(available: tuple[Maneuver, ...]) -> tuple[bool, ...]:
    """Whether each of the five maneuvers is in ``available``, as a (5,) tuple (made once per
    tuple of maneuvers: a snapshot offers one of a few)."""
    flags = _FLAGS.get(available)
    if flags is None:
        flags = _FLAGS[available] = tuple(m in available for m in range(N_MANEUVERS))
    return flags


_FLAGS: dict[tuple[Maneuver, ...], tuple[bool, ...]] = {}

_LANE_LEFT, _IDLE, _LANE_RIGHT, _FASTER, _SLOWER = Maneuver  # (an enum class's attribute lookup
# goes through its metaclass's __getattr__ hook: read once, not in every check)
_CHANGES = ((_LANE_LEFT, _LEFT), (_LANE_RIGHT, _RIGHT))  # each lane change and its leader's slot
_KEEPS = (_IDLE, _FASTER, _SLOWER)


def safe_maneuvers(
    snapshot: TrafficSnapshot, config: SafetyConfig, observation: ObservationConfig
) -> tuple[bool, ...]:
    """:func:`safe_mask` as a (5,) tuple of bools (what the env keeps between decisions)."""
    # (plain Python bools over the five maneuvers: numpy's per-element reads and writes on a
    # (5,) array cost more than the checks themselves)
    available = available_flags(snapshot.available)
    frame = observation.slot_frame
    slots = lane_neighbours(snapshot, observation.lane_width_m, observation.range_m, frame)
    speed = snapshot.ego.speed_mps
    own = slots[_OWN]
    leaders = (own, _route_leader_missed(snapshot, observation.lane_width_m, frame))
    passes = [False] * N_MANEUVERS
    passes[_IDLE] = _keeps_lane(leaders, speed, config)
    passes[_FASTER] = _keeps_lane(leaders, speed + config.faster_gain_mps, config)
    passes[_SLOWER] = True
    for maneuver, lead in _CHANGES:
        passes[maneuver] = _clear_to_change(slots[lead], slots[lead + 1], speed, config)
    if config.watch_lane_beyond:  # they may change into the same lane now: judged as if there
        beyond = lanes_beyond(snapshot, observation.lane_width_m, observation.range_m, frame)
        for maneuver, lead in ((_LANE_LEFT, 0), (_LANE_RIGHT, 2)):
            if passes[maneuver]:
                passes[maneuver] = _clear_to_change(beyond[lead], beyond[lead + 1], speed, config)
    ways_out: tuple[tuple[Maneuver, int], ...] = ()
    if config.lane_end_m > 0:
        left, own_lane, right = snapshot.lanes_ahead
        for maneuver, target, other in ((_LANE_LEFT, left, right), (_LANE_RIGHT, right, left)):
            if not (
                target.continues
                or target.distance_m > config.lane_end_m
                or _toward_the_route(own_lane, target, other)
            ):
                passes[maneuver] = False
        ways_out = _ways_out(snapshot)
        if ways_out:  # (none: an own lane that continues, most decisions; nothing to check)
            for maneuver in _keeps_past_the_last_change(snapshot, available, config, ways_out):
                passes[maneuver] = False
    # Every maneuver but SLOWER keeps the target speed (FASTER raises it): the ego gets there,
    # so that is the speed it must be able to stop from, or clear a line or a junction at. (The
    # checks are pure functions of that speed: worked out once for the three that keep it.)
    keep_mps = snapshot.target_speed_mps
    faster_mps = keep_mps + config.faster_gain_mps
    signal = snapshot.signal
    if config.signal_decel_mps2 > 0 and signal is not None:
        if not _signal_allows(signal, speed, keep_mps, config):
            passes[_IDLE] = passes[_LANE_LEFT] = passes[_LANE_RIGHT] = False
        if not _signal_allows(signal, speed, faster_mps, config):
            passes[_FASTER] = False
    foes = snapshot.junction_foes
    if config.junction_gap_s > 0 and config.signal_decel_mps2 > 0 and foes:
        if not _gives_way_to_all(foes, speed, keep_mps, config):
            passes[_IDLE] = passes[_LANE_LEFT] = passes[_LANE_RIGHT] = False
        if not _gives_way_to_all(foes, speed, faster_mps, config):
            passes[_FASTER] = False
    if ways_out and _way_out_open(snapshot, available, passes, config, ways_out):
        for maneuver in _KEEPS:
            passes[maneuver] = False
    lowest = snapshot.lowest_speed_mps
    if config.trap_horizon_s > 0 and _trap_ahead(own, max(speed, lowest), lowest, config):
        escapes = [
            maneuver
            for maneuver, lead in _CHANGES
            if available[maneuver]
            and passes[maneuver]
            and not _trap_ahead(slots[lead], lowest, lowest, config)
        ]
        if escapes:  # leave while a lane is open: later nothing avoids the leader
            passes = [m in escapes for m in range(N_MANEUVERS)]
    mask = [a and p for a, p in zip(available, passes, strict=True)]
    if not any(mask):
        for maneuver in (_SLOWER, _IDLE):
            if available[maneuver]:
                mask[maneuver] = True
                break
        else:
            return available
    return tuple(mask)


def _gives_way_to_all(
    foes: tuple[JunctionFoe, ...], speed_mps: float, target_mps: float, config: SafetyConfig
) -> bool:
    """``gives_way`` to each of ``foes`` (a loop: all() of a generator costs more)."""
    for foe in foes:  # noqa: SIM110
        if not gives_way(foe, speed_mps, target_mps, config):
            return False
    return True


def _keeps_lane(
    leaders: tuple[Neighbour | None, ...], speed_mps: float, config: SafetyConfig
) -> bool:
    """IDLE's and FASTER's check at ``speed_mps``: gap and time to collision to each leader, and
    ``min_gap_m`` plus ``headway_s`` at that speed."""
    for leader in leaders:
        if leader is not None and not (
            _clear_ahead(leader, speed_mps, config)
            and leader.gap_m >= config.min_gap_m + config.headway_s * speed_mps
        ):
            return False
    return True


def _keeps_past_the_last_change(
    snapshot: TrafficSnapshot,
    available: tuple[bool, ...],
    config: SafetyConfig,
    ways_out: tuple[tuple[Maneuver, int], ...],
) -> tuple[Maneuver, ...]:
    """The keeps (IDLE, FASTER, SLOWER) that leave too little of an own lane that does not
    continue on the route to change into a lane beside it that does (one the ego may change to):
    the lane left is shorter than ``min_gap_m`` plus twice ``lane_keep_s`` at the speed the
    keep leads to (one more period in the lane, then one to change; three times where two
    changes are needed, and so on, :func:`_ways_out`). The lane-change check alone passed IDLE
    to the lane's end: a lane's end was the policy's to avoid."""
    changes = min([n for m, n in ways_out if available[m]], default=0)  # (ways_out: _ways_out's)
    if changes == 0:
        return ()
    own = snapshot.lanes_ahead[1]
    speed = snapshot.ego.speed_mps
    target = snapshot.target_speed_mps
    keep = target if target > speed else speed  # max(speed, target)
    leads_to = ((_IDLE, keep), (_FASTER, keep + config.faster_gain_mps), (_SLOWER, speed))
    return tuple(
        maneuver
        for maneuver, mps in leads_to
        if own.distance_m < config.min_gap_m + (1 + changes) * mps * config.lane_keep_s
    )


def _way_out_open(
    snapshot: TrafficSnapshot,
    available: tuple[bool, ...],
    passes: list[bool],
    config: SafetyConfig,
    ways_out: tuple[tuple[Maneuver, int], ...],
) -> bool:
    """Whether the ego, in an own lane that does not continue on the route, is nearer its end
    than the last chance at the lane's speed limit (``min_gap_m`` plus twice ``lane_keep_s``
    at ``speed_limit_mps``) while a change into a lane beside it that continues passes every
    check (gaps, stop line, junction): then no keep passes. The last chance at the ego's own
    speed (:func:`_keeps_past_the_last_change`) asks a standing ego for ``min_gap_m`` only: it
    stood 16 m before a lane's end beside a free lane until that lane filled. A change that
    fails a check leaves the keeps alone (no change into an unsafe gap, or off a red line)."""
    own = snapshot.lanes_ahead[1]
    limit_m = snapshot.speed_limit_mps * config.lane_keep_s
    return any(  # (ways_out: _ways_out's)
        available[m] and passes[m] and own.distance_m < config.min_gap_m + (1 + changes) * limit_m
        for m, changes in ways_out
    )


def _ways_out(snapshot: TrafficSnapshot) -> tuple[tuple[Maneuver, int], ...]:
    """Out of an own lane that does not continue on the route: each lane change toward a lane
    that does, with the lane changes it takes to get there (1 into a lane that continues, 1 +
    its ``changes_beyond`` into one that leads toward the route, :func:`_toward_the_route`;
    2 where that is not known)."""
    left, own, right = snapshot.lanes_ahead
    if not own.present or own.continues:
        return ()
    found = []
    for maneuver, target, other in ((_LANE_LEFT, left, right), (_LANE_RIGHT, right, left)):
        if target.present and target.continues:
            found.append((maneuver, 1))
        elif _toward_the_route(own, target, other):
            found.append((maneuver, 1 + max(1, target.changes_beyond)))
    return tuple(found)


def _toward_the_route(own: LaneAhead, target: LaneAhead, other: LaneAhead) -> bool:
    """A lane that ends, the way to the route all the same: the own lane does not continue
    either and ends no later, and a lane beyond the target continues (its ``changes_beyond``),
    or, where that is not known, no lane lies on the other side, so the lanes that continue (a
    valid route has one) lie beyond the target. The outer lane of three whose route turns off
    on the far side needs two changes: refusing the middle lane (it ends too) left the ego in
    the outer lane to its end; on four lanes the second lane, with a lane on either side, was
    left so."""
    return (
        own.present
        and not own.continues
        and target.present
        and (target.changes_beyond > 0 or not other.present)
        and target.distance_m >= own.distance_m
    )


def _route_leader_missed(
    snapshot: TrafficSnapshot, lane_width_m: float, slot_frame_kind: str
) -> Neighbour | None:
    """The leader along the ego's route lanes (``snapshot.route_leader``) where the lane slots
    miss it, else None. The slots tell lanes apart in their frame (the ego's heading by
    default), so in a turn a car ahead on the same path (25-43 degrees into a left turn at
    ``sumo-arterial``'s junction) sits a lane or more to the side: beside the ego, and IDLE
    passed 6 m behind it. Where the slots place it ahead in the own lane, the own slot holds it
    or a nearer car: nothing to add."""
    leader = snapshot.route_leader
    if leader is None:
        return None
    frame = slot_frame(snapshot, slot_frame_kind)
    for index, other in enumerate(snapshot.others):
        if other.vehicle_id == leader.vehicle_id:
            if frame.dx[index] > 0 and lane_offset(frame.dy[index], lane_width_m) == 0:
                return None
            break
    gap = leader.gap_m
    return Neighbour(0.0 if gap < 0.0 else gap, leader.speed_mps)  # max(gap, 0.0)


def _trap_ahead(
    leader: Neighbour | None, speed_mps: float, lowest_mps: float, config: SafetyConfig
) -> bool:
    """Whether ``leader`` is slower than the lowest speed the ego keeps, and the gap would close
    to ``min_gap_m`` within ``trap_horizon_s`` at ``speed_mps``: the ego's speed now in its own
    lane (an ego still faster closes sooner, and braking down to the lowest speed takes
    decisions; SLOWER steps one target speed a decision), the lowest speed in a lane it
    would change to (it can slow down there first)."""
    if leader is None or leader.forward_mps >= lowest_mps:
        return False
    closing = speed_mps - leader.forward_mps
    return leader.gap_m - config.min_gap_m < closing * config.trap_horizon_s


def _stopping_m(speed_mps: float, config: SafetyConfig) -> float:
    """Reaction distance plus braking distance from ``speed_mps``, and the margin."""
    braking = speed_mps**2 / (2.0 * config.signal_decel_mps2)
    return speed_mps * config.signal_reaction_s + braking + config.signal_margin_m


def _signal_allows(
    signal: SignalAhead, speed_mps: float, target_mps: float, config: SafetyConfig
) -> bool:
    """Whether a maneuver heading for ``target_mps`` keeps the stop line of ``signal``.

    Red (and a green that must give way, with ``yield_green = "stop"``: it waits for a
    protected phase; with "give_way" such a green is judged as green, and the junction check
    judges the traffic it gives way to): it must still be able to stop before the line. Yellow: if
    the ego can still stop comfortably at its speed now it must stop; if not, it must cross
    the line before red (``red_in_s``). Green with a red to come: it must cross before that
    red, or else still be able to stop; so the ego does not drive into the yellow's dilemma
    (too near to stop, too far to cross in time)."""
    top_mps = target_mps if target_mps > speed_mps else speed_mps  # max(speed_mps, target_mps)
    if top_mps <= 1e-6:
        return True  # standing, and staying: it crosses nothing (even within the margin)
    can_stop_later = signal.distance_m >= _stopping_m(top_mps, config)
    if signal.state == "red" or (signal.state == "yield" and config.yield_green == "stop"):
        return can_stop_later
    if signal.state == "yellow":
        braking_m = speed_mps**2 / (2.0 * config.signal_decel_mps2) + config.signal_margin_m
        if signal.distance_m >= braking_m:
            return can_stop_later
        return _time_to_line_s(signal.distance_m, speed_mps, target_mps, config) < signal.red_in_s
    if signal.state in ("green", "yield") and math.isfinite(signal.red_in_s):
        crosses = _time_to_line_s(signal.distance_m, speed_mps, target_mps, config)
        return crosses < signal.red_in_s or can_stop_later
    return True


def gives_way(foe: JunctionFoe, speed_mps: float, target_mps: float, config: SafetyConfig) -> bool:
    """Whether a maneuver heading for ``target_mps`` keeps clear of ``foe``'s path: a vehicle
    the ego must give way to, or one that is already in the conflict area, has it first. The
    ego passes before it (out of the area ``junction_gap_s`` before it arrives), after it
    (arriving that long after it has left), or can still stop before the area."""
    if not foe.ego_yields and foe.foe_distance_m > 0:
        return True  # it gives way to the ego (or neither must: a merge it has not reached)
    if foe.ego_distance_m <= 0:
        return True  # the ego is in the conflict area (or past it): braking there helps nobody
    top_mps = target_mps if target_mps > speed_mps else speed_mps  # max(speed_mps, target_mps)
    if top_mps <= 1e-6:
        return True  # standing, and staying
    foe_mps = 0.0 if foe.foe_speed_mps < 0.0 else foe.foe_speed_mps  # max(..., 0.0)
    foe_m = 0.0 if foe.foe_distance_m < 0.0 else foe.foe_distance_m
    foe_arrives_s = foe_m / foe_mps if foe_mps > 1e-6 else math.inf
    if foe.foe_distance_m <= 0 or foe_mps > 1e-6:
        foe_leaves_s = foe.foe_exit_m / foe_mps if foe_mps > 1e-6 else math.inf
    else:
        foe_leaves_s = math.inf
    gap = config.junction_gap_s
    ego_leaves_s = _time_to_line_s(foe.ego_exit_m, speed_mps, target_mps, config)
    ego_arrives_s = _time_to_line_s(foe.ego_distance_m, speed_mps, target_mps, config)
    if ego_leaves_s + gap <= foe_arrives_s or ego_arrives_s >= foe_leaves_s + gap:
        return True
    return foe.ego_distance_m >= _stopping_m(top_mps, config)


def _time_to_line_s(
    distance_m: float, speed_mps: float, target_mps: float, config: SafetyConfig
) -> float:
    """When the ego's front reaches a line ``distance_m`` ahead: speeding up to ``target_mps``
    at ``signal_accel_mps2`` if it is faster, else at the lower of the two speeds (inf: it
    would stop first)."""
    if distance_m <= 0:
        return 0.0  # there already (the ego's front is past the line or in the area)
    v0 = 0.0 if speed_mps < 0.0 else speed_mps  # max(speed_mps, 0.0)
    v1 = 0.0 if target_mps < 0.0 else target_mps
    if v1 <= v0:
        return distance_m / v1 if v1 > 1e-6 else math.inf
    accel = config.signal_accel_mps2
    ramp_m = (v1**2 - v0**2) / (2.0 * accel)
    if distance_m <= ramp_m:
        return (math.sqrt(v0**2 + 2.0 * accel * distance_m) - v0) / accel
    return (v1 - v0) / accel + (distance_m - ramp_m) / v1


def fallback(mask: np.ndarray | Sequence[bool]) -> Maneuver:
    """What the shield does instead of a maneuver outside ``mask``: brake, else keep going,
    else the first passing lane change."""
    for maneuver in (_SLOWER, _IDLE, _LANE_LEFT, _LANE_RIGHT):
        if mask[maneuver]:
            return maneuver
    return Maneuver(int(np.flatnonzero(mask)[0]))
