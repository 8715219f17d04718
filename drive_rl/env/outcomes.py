"""How an episode ends: one enumeration of outcomes, and the infractions of one decision.

Both backends report what happened in a snapshot (crashed, ran_red_light, events such as
``lane_ended`` or ``teleported``, route_finished); this module turns that into the names that
``info``, ``metrics.jsonl``, the eval table and its JSON share. Every episode ends with exactly
one outcome:

=================  ================================================================  ========
outcome            when                                                              success
=================  ================================================================  ========
route_completed    the ego reached the end of its route                              yes
collision          physical contact with another vehicle (SUMO: minGap not counted)  no
junction_contact   SUMO: contact in a junction between two links that both had       no
                   priority (the right of way orders no conflict: the network's
                   geometry, not the driver's collision; not an infraction)
red_light          the ego's front crossed a stop line on red (``terminate``)        no
lane_ended         the ego ran out of a lane that does not continue on its route     no
off_road           the ego left the road (highway-env)                               no
teleported         the simulator took the ego away (SUMO's jam teleport, removal)    no
stalled            no progress for ``outcomes.stall_s`` (``terminate``)              no
time_limit         the episode's duration ran out                                    see below
=================  ================================================================  ========

At the time limit the episode is a success only with ``outcomes.success = "distance"``, after
``outcomes.success_distance_m`` and with no infraction on the way (an infraction set to
``"penalty"`` does not end the episode, but it is counted and it spoils success). A SUMO scenario
whose ego has a route is judged by ``"route"`` unless it says otherwise (``config.py`` resolves
the unset key when it reads the file): surviving a corridor is not completing it.
"""

from __future__ import annotations

from dataclasses import dataclass
from enum import StrEnum

from drive_rl.config import OutcomesConfig
from drive_rl.types import TrafficSnapshot


class Outcome(StrEnum):
    ROUTE_COMPLETED = "route_completed"
    COLLISION = "collision"
    JUNCTION_CONTACT = "junction_contact"
    RED_LIGHT = "red_light"
    LANE_ENDED = "lane_ended"
    OFF_ROAD = "off_road"
    TELEPORTED = "teleported"
    STALLED = "stalled"
    TIME_LIMIT = "time_limit"


OUTCOMES = tuple(Outcome)
INFRACTIONS = (Outcome.RED_LIGHT, Outcome.LANE_ENDED, Outcome.STALLED)
"""The outcomes a scenario may turn into a penalty instead of an end (``[outcomes]``)."""
NOT_INFRACTIONS = (Outcome.COLLISION, Outcome.JUNCTION_CONTACT)
"""Outcomes of a step that neither cost ``reward.infraction`` nor count as infractions."""


def infractions(snapshot: TrafficSnapshot, stalled: bool) -> tuple[Outcome, ...]:
    """Everything that went wrong in the period that led to ``snapshot``, worst first."""
    if not (snapshot.crashed or snapshot.events or snapshot.ran_red_light or snapshot.off_road):
        return (Outcome.STALLED,) if stalled else ()  # (most periods: nothing to look through)
    found = []
    if snapshot.crashed:
        found.append(Outcome.COLLISION)
    if any(event.startswith("junction_contact") for event in snapshot.events):
        found.append(Outcome.JUNCTION_CONTACT)
    if snapshot.ran_red_light:
        found.append(Outcome.RED_LIGHT)
    if "lane_ended" in snapshot.events:
        found.append(Outcome.LANE_ENDED)
    if snapshot.off_road and not snapshot.route_finished and "lane_ended" not in snapshot.events:
        gone = any(e in ("teleported", "removed") for e in snapshot.events)
        found.append(Outcome.TELEPORTED if gone else Outcome.OFF_ROAD)
    if stalled:
        found.append(Outcome.STALLED)
    return tuple(found)


def ends_episode(outcome: Outcome, config: OutcomesConfig) -> bool:
    if outcome in INFRACTIONS:
        return getattr(config, outcome.value) == "terminate"
    return True


@dataclass
class StallClock:
    """Time since the ego last made ``stall_distance_m`` of progress."""

    config: OutcomesConfig
    anchor_time_s: float = 0.0
    anchor_distance_m: float = 0.0

    def reset(self, snapshot: TrafficSnapshot) -> None:
        self.anchor_time_s, self.anchor_distance_m = snapshot.time_s, snapshot.distance_m

    def stalled(self, snapshot: TrafficSnapshot) -> bool:
        """Whether the ego has now gone ``stall_s`` without progress (then the clock restarts)."""
        if snapshot.distance_m - self.anchor_distance_m >= self.config.stall_distance_m:
            self.reset(snapshot)
            return False
        if self.config.stall_s > 0 and snapshot.time_s - self.anchor_time_s >= self.config.stall_s:
            self.reset(snapshot)
            return True
        return False


def episode_success(
    outcome: Outcome, distance_m: float, infraction_count: int, config: OutcomesConfig
) -> bool:
    if outcome == Outcome.ROUTE_COMPLETED:
        return infraction_count == 0
    return (
        outcome == Outcome.TIME_LIMIT
        and config.success == "distance"
        and distance_m >= config.success_distance_m
        and infraction_count == 0
    )
