"""A rule-based safety shield: which maneuvers are safe now, from the snapshot alone.

The automated-driving RL literature keeps the learned policy inside a safety envelope rather
than hoping it learns one (Mirchevska et al. 2018, "High-level decision making for safe and
reasonable autonomous lane changing using reinforcement learning"; Alshiekh et al. 2018,
"Safe reinforcement learning via shielding"). This shield is the simple, explainable kind: a
gap and time-to-collision check per maneuver, on the lane slots of ``env/observation.py``.

    keep lane (IDLE, FASTER):  own-lane leader  gap >= min_gap + headway_s * speed,  TTC >= ttc_s
                               (FASTER at speed + faster_gain_mps)
    SLOWER:                    always passes (the longitudinal fallback)
    change lane to the side:   that lane's leader and follower, both checks each
    stop lines (``signal_decel_mps2`` > 0), for every maneuver but SLOWER: at the speed it
                               leads to, kept for ``signal_reaction_s``, the ego can still stop
                               before a red stop line (a yellow one: if it can stop for it now;
                               a green that must give way counts as red)
    lane ends (``lane_end_m`` > 0): no lane change into a lane that ends on the route within it

It is a pure function of a snapshot (shared by every backend, like observation and reward).
``DrivingEnv`` narrows ``info["action_mask"]`` to the passing maneuvers, so masking agents
(DQN, actor-critic) never choose a failing one, and replaces a failing maneuver that an
unmasked policy (random, Stable-Baselines3) picks by :func:`fallback`, the post-posed shield.
"""

from __future__ import annotations

import math

import numpy as np

from drive_rl.config import ObservationConfig, SafetyConfig
from drive_rl.env.observation import Neighbour, lane_neighbours
from drive_rl.types import N_MANEUVERS, Maneuver, TrafficSnapshot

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


def safe_mask(
    snapshot: TrafficSnapshot, config: SafetyConfig, observation: ObservationConfig
) -> np.ndarray:
    """The snapshot's available maneuvers that pass the checks, as a (5,) bool mask.

    Never empty: where nothing passes, the available longitudinal fallback stays (SLOWER,
    else IDLE), since braking is the best a behaviour planner can still ask for."""
    available = snapshot.action_mask()
    slots = lane_neighbours(snapshot, observation.lane_width_m, observation.range_m)
    speed = snapshot.ego.speed_mps
    own = slots[_OWN]

    def keep_lane_at(v: float) -> bool:
        return _clear_ahead(own, v, config) and (
            own is None or own.gap_m >= config.min_gap_m + config.headway_s * v
        )

    passes = np.zeros(N_MANEUVERS, dtype=bool)
    passes[Maneuver.IDLE] = keep_lane_at(speed)
    passes[Maneuver.FASTER] = keep_lane_at(speed + config.faster_gain_mps)
    passes[Maneuver.SLOWER] = True
    for maneuver, lead in ((Maneuver.LANE_LEFT, _LEFT), (Maneuver.LANE_RIGHT, _RIGHT)):
        passes[maneuver] = _clear_ahead(slots[lead], speed, config) and _clear_behind(
            slots[lead + 1], speed, config
        )
    if config.lane_end_m > 0:
        for maneuver, lane in ((Maneuver.LANE_LEFT, 0), (Maneuver.LANE_RIGHT, 2)):
            target = snapshot.lanes_ahead[lane]
            passes[maneuver] &= target.continues or target.distance_m > config.lane_end_m
    if config.signal_decel_mps2 > 0 and _must_stop(snapshot, config):
        # Every maneuver but SLOWER keeps the target speed (FASTER raises it): the ego gets
        # there, so that is the speed to be able to stop from.
        keep = max(speed, snapshot.target_speed_mps)
        for maneuver in (Maneuver.IDLE, Maneuver.LANE_LEFT, Maneuver.LANE_RIGHT):
            passes[maneuver] &= _stops_before_line(snapshot, keep, config)
        passes[Maneuver.FASTER] &= _stops_before_line(
            snapshot, keep + config.faster_gain_mps, config
        )
    mask = available & passes
    if not mask.any():
        for maneuver in (Maneuver.SLOWER, Maneuver.IDLE):
            if available[maneuver]:
                mask[maneuver] = True
                break
        else:
            mask = available.copy()
    return mask


def _stopping_m(speed_mps: float, config: SafetyConfig) -> float:
    """Reaction distance plus braking distance from ``speed_mps``, and the margin."""
    braking = speed_mps**2 / (2.0 * config.signal_decel_mps2)
    return speed_mps * config.signal_reaction_s + braking + config.signal_margin_m


def _must_stop(snapshot: TrafficSnapshot, config: SafetyConfig) -> bool:
    """A red stop line ahead, or a yellow one the ego can still stop for at its speed now. A
    green that must give way (a left turn across oncoming traffic) counts as red: the shield
    sees no vehicles inside a junction, so it waits for a protected phase."""
    signal = snapshot.signal
    if signal is None or signal.state not in ("red", "yellow", "yield"):
        return False
    if signal.state in ("red", "yield"):
        return True
    speed = snapshot.ego.speed_mps
    return signal.distance_m >= speed**2 / (2.0 * config.signal_decel_mps2) + config.signal_margin_m


def _stops_before_line(snapshot: TrafficSnapshot, speed_mps: float, config: SafetyConfig) -> bool:
    assert snapshot.signal is not None
    return snapshot.signal.distance_m >= _stopping_m(speed_mps, config)


def fallback(mask: np.ndarray) -> Maneuver:
    """What the shield does instead of a maneuver outside ``mask``: brake, else keep going,
    else the first passing lane change."""
    for maneuver in (Maneuver.SLOWER, Maneuver.IDLE, Maneuver.LANE_LEFT, Maneuver.LANE_RIGHT):
        if mask[maneuver]:
            return maneuver
    return Maneuver(int(np.flatnonzero(mask)[0]))
