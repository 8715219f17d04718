"""The continuous action (``[action] kind = "continuous"``): a command of two numbers, turned into
what a backend carries out. Pure functions of the command and a snapshot, shared by every backend.

    command = (longitudinal command [-1, 1], lane-change intent [-1, 1])

* The longitudinal command is a fraction of the bounds: 1 asks for ``max_accel_mps2``, -1 for
  ``max_decel_mps2`` of braking, 0 holds the speed, linear in between (the space stays the
  normalised, symmetric Box that gymnasium's checker and the learners want). The acceleration
  [m/s2] it gives is held for the decision period (``TrafficBackend.step``'s
  ``acceleration_mps2``): the backend's own speed model carries it out.
* The intent starts a lane change past ``lane_change_threshold`` (negative: left, positive:
  right), once: the :class:`IntentLatch` re-arms only when |intent| fell below
  ``lane_change_release``. The lateral motion is the backend's lane-change model, so the ego
  never leaves the road or spins; a change towards a lane that is missing, or masked by the
  shield, keeps the lane (and stays armed).
* With a shield, :func:`acceleration_limit` clips the acceleration to what keeps the gap to the
  own-lane leader at the end of the period (``min_gap_m + headway_s * speed``, the leader
  keeping its speed) and, with stop-line checks, what still stops before a red stop line
  (a green that must give way as the maneuver shield judges it, ``yield_green``), and with the
  junction check what keeps clear of the traffic the ego gives way to.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import gymnasium as gym
import numpy as np

from drive_rl.config import ActionConfig, ObservationConfig, SafetyConfig
from drive_rl.env.observation import lane_neighbours
from drive_rl.env.safety import gives_way
from drive_rl.errors import UserError
from drive_rl.types import Maneuver, TrafficSnapshot

_OWN_LEADER = 2  # lane_neighbours' slot of the own-lane leader


def command_space(config: ActionConfig) -> gym.spaces.Box:
    """The Box of a continuous command: (longitudinal command, lane-change intent), both in
    [-1, 1]."""
    return gym.spaces.Box(-1.0, 1.0, (2,), dtype=np.float32)


def read_command(action: object, config: ActionConfig, scenario: str) -> tuple[float, float]:
    """(acceleration [m/s2], intent) of an action clipped to the space, the longitudinal
    command scaled to the bounds; anything but two
    finite numbers (a maneuver of a rule-based baseline, a NaN) is refused in one line."""
    values = np.asarray(action, np.float64).reshape(-1)
    if values.shape != (2,) or not np.all(np.isfinite(values)):
        raise UserError(
            f"scenario {scenario!r} takes a continuous command (acceleration, lane-change "
            f"intent), got {np.asarray(action).tolist()!r}: maneuver policies and baselines "
            "drive the other scenarios"
        )
    longitudinal = float(np.clip(values[0], -1.0, 1.0))
    bound = config.max_accel_mps2 if longitudinal >= 0 else config.max_decel_mps2
    return longitudinal * bound, float(np.clip(values[1], -1.0, 1.0))


@dataclass
class IntentLatch:
    """The lane-change intent's hysteresis: armed, an intent past the threshold starts one
    change and disarms; |intent| below the release re-arms."""

    armed: bool = True

    def lateral(
        self, intent: float, config: ActionConfig, allowed: np.ndarray | Sequence[bool]
    ) -> Maneuver:
        """The lateral maneuver for ``intent``: a lane change where armed, past the threshold
        and ``allowed`` (the env's (5,) mask of available, shield-passing maneuvers), else IDLE."""
        if abs(intent) < config.lane_change_release:
            self.armed = True
        if not self.armed or abs(intent) < config.lane_change_threshold:
            return Maneuver.IDLE
        wanted = Maneuver.LANE_LEFT if intent < 0 else Maneuver.LANE_RIGHT
        if not allowed[wanted]:
            return Maneuver.IDLE  # no lane there, or the shield forbids it: keep the lane
        self.armed = False
        return wanted


def _travel_m(speed_mps: float, acceleration_mps2: float, period_s: float) -> tuple[float, float]:
    """(distance [m], end speed [m/s]) over the period at a constant acceleration, stopping at 0."""
    end = speed_mps + acceleration_mps2 * period_s
    if end >= 0.0:
        return speed_mps * period_s + 0.5 * acceleration_mps2 * period_s**2, end
    return speed_mps**2 / (2.0 * -acceleration_mps2), 0.0


def acceleration_limit(
    snapshot: TrafficSnapshot,
    safety: SafetyConfig,
    observation: ObservationConfig,
    action: ActionConfig,
    period_s: float,
) -> float:
    """The largest acceleration in [-max_decel, max_accel] that keeps the gap to the own-lane
    leader and (with ``signal_decel_mps2``) the stop line at the end of the period; -max_decel
    where even that does not (braking hardest is what is left)."""
    speed = snapshot.ego.speed_mps
    leader = lane_neighbours(
        snapshot, observation.lane_width_m, observation.range_m, observation.slot_frame
    )[_OWN_LEADER]
    signal = snapshot.signal
    # a green that must give way stops the ego as a red does unless ``yield_green = "give_way"``,
    # where the junction check below judges the traffic it gives way to (as the maneuver shield)
    stops_at = ("red", "yellow", "yield") if safety.yield_green == "stop" else ("red", "yellow")
    must_stop = safety.signal_decel_mps2 > 0 and signal is not None and signal.state in stops_at
    foes = (
        snapshot.junction_foes if safety.junction_gap_s > 0 and safety.signal_decel_mps2 > 0 else ()
    )

    def keeps(acceleration: float) -> bool:
        travelled, end_speed = _travel_m(speed, acceleration, period_s)
        if leader is not None:
            gap = leader.gap_m + leader.forward_mps * period_s - travelled
            if gap < safety.min_gap_m + safety.headway_s * end_speed:
                return False
        if must_stop and signal is not None:
            braking = end_speed**2 / (2.0 * safety.signal_decel_mps2)
            # a yellow the ego can no longer stop for (braking now) is driven through
            if signal.state == "yellow" and signal.distance_m < speed**2 / (
                2.0 * safety.signal_decel_mps2
            ):
                return True
            if travelled + braking + safety.signal_margin_m > signal.distance_m:
                return False
        # the maneuver shield's junction rule at the speed the period ends at; not monotone in
        # the acceleration (passing before a foe needs speed), but the bisection below keeps a
        # passing lower bound, so what it returns passes
        return all(gives_way(foe, speed, end_speed, safety) for foe in foes)

    low, high = -action.max_decel_mps2, action.max_accel_mps2
    if keeps(high):
        return high
    if not keeps(low):
        return low
    for _ in range(40):  # keeps() is monotone in the acceleration: bisect its edge
        middle = 0.5 * (low + high)
        low, high = (middle, high) if keeps(middle) else (low, middle)
    return low
