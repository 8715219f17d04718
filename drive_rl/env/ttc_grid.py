"""The time-to-collision grid: a finite state for tabular agents, a pure function of a snapshot.

As highway-env's ``TimeToCollisionObservation`` (and the finite MDP rl-agents solves on it): per
lane (the one to the left, the ego's own, the one to the right) the time until the ego, driving
at its target speed, would reach the nearest vehicle that it closes on (a leader it is faster
than, or a follower faster than it), binned over a horizon; times the ego's speed index. So
``(bins + 1)^3 * speeds`` states, the state index one-hot::

    state = ((speed * (bins + 1) + left) * (bins + 1) + own) * (bins + 1) + right
    lane bin b < bins: time to collision in [b, b + 1) * horizon / bins;  b = bins: free
    a lane that does not exist reads 0, as a vehicle alongside does (highway-env pads the grid
    with obstacles there); the action mask says which of the two it is

Lanes are told apart by lateral offset in the ego's heading frame, as the lane slots of
``observation.py`` are, so the grid means the same on highway-env and SUMO.

Why one-hot and not a ``Discrete`` space: the loop, the replay buffer and the recordings carry
observations as float vectors ``(B, D)``, and every agent reads one; a one-hot vector is the
state index to a tabular agent (its argmax) and a lookup table to a network (DQN on it is
linear function approximation over the same states), so one scenario serves the whole ladder.
"""

from __future__ import annotations

import numpy as np

from drive_rl.config import ObservationConfig
from drive_rl.env.ego_frame import ego_frame
from drive_rl.errors import ScenarioError
from drive_rl.types import TrafficSnapshot

LANES = 3  # left, own, right


def state_count(config: ObservationConfig) -> int:
    """The number of states (the one-hot vector's length)."""
    if config.kind != "ttc_grid":
        raise ScenarioError(f"observation.kind: {config.kind!r} is not kinematics or ttc_grid")
    if not config.ttc_speeds_mps:
        raise ScenarioError("observation.ttc_speeds_mps: needs at least one speed")
    return (config.ttc_bins + 1) ** LANES * len(config.ttc_speeds_mps)


def speed_index(snapshot: TrafficSnapshot, config: ObservationConfig) -> int:
    """The index of the target speed nearest the ego's (its speed where none is given)."""
    speed = snapshot.target_speed_mps or snapshot.ego.speed_mps
    return int(np.argmin(np.abs(np.asarray(config.ttc_speeds_mps) - speed)))


def lane_times_to_collision(snapshot: TrafficSnapshot, config: ObservationConfig) -> np.ndarray:
    """(3,) time to collision [s] in the lanes to the left, own, to the right (inf: none closes;
    0 for a lane that does not exist or a vehicle alongside)."""
    ego = snapshot.ego
    ttc = np.full(LANES, np.inf)
    if ego.lane_index <= 0:
        ttc[0] = 0.0
    if ego.lane_index >= snapshot.lane_count - 1:
        ttc[2] = 0.0
    if not snapshot.others:
        return ttc
    frame = ego_frame(snapshot)
    dx, dy = np.array(frame.dx), np.array(frame.dy)  # (M,) each
    length, forward = np.array(frame.length_m), np.array(frame.forward_mps)
    ego_speed = snapshot.target_speed_mps or ego.speed_mps
    lane = np.rint(-dy / config.lane_width_m)  # -1 left, 0 own, +1 right
    gap = np.abs(dx) - 0.5 * (length + ego.length_m)  # bumper to bumper [m]
    ahead = dx > 0
    closing = np.where(ahead, ego_speed - forward, forward - ego_speed)
    with np.errstate(divide="ignore", invalid="ignore"):
        times = np.where(gap <= 0, 0.0, np.where(closing > 0, gap / closing, np.inf))
    times = np.where(np.isfinite(gap), times, np.inf)  # a sentinel position never counts
    for slot, offset in enumerate((-1.0, 0.0, 1.0)):
        in_lane = times[lane == offset]
        if in_lane.size:
            ttc[slot] = min(ttc[slot], float(in_lane.min()))
    return ttc


def state_index(snapshot: TrafficSnapshot, config: ObservationConfig) -> int:
    """The snapshot's state in ``[0, state_count(config))``."""
    ttc = lane_times_to_collision(snapshot, config)
    width_s = config.ttc_horizon_s / config.ttc_bins
    with np.errstate(invalid="ignore"):
        bins = np.minimum(np.floor(ttc / width_s), config.ttc_bins)  # inf -> free
    left, own, right = (int(b) for b in bins)
    base = config.ttc_bins + 1
    return ((speed_index(snapshot, config) * base + left) * base + own) * base + right


def decode(state: int, config: ObservationConfig) -> tuple[int, int, int, int]:
    """(speed index, left bin, own bin, right bin) of a state index (for tests and docs)."""
    base = config.ttc_bins + 1
    state, right = divmod(state, base)
    state, own = divmod(state, base)
    speed, left = divmod(state, base)
    return speed, left, own, right


def observe_ttc_grid(snapshot: TrafficSnapshot, config: ObservationConfig) -> np.ndarray:
    """The one-hot observation, float32 of length ``state_count(config)``."""
    obs = np.zeros(state_count(config), np.float32)
    obs[state_index(snapshot, config)] = 1.0
    return obs
