"""One recorded episode's numbers, appended step by step (``EpisodeBuffer``): what the
recording (``recording.py``) sends and the overlays (``overlays.py``) label."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

from drive_rl.agents.base import Action
from drive_rl.types import Maneuver, RoadGeometry, TrafficSnapshot

EXTRA_KEYS = ("q_values", "probs")
"""The per-decision extras of an agent's ActOutput a recording keeps."""


@dataclass
class EpisodeBuffer:
    """One episode's numbers, appended step by step (plain lists: the cheapest append)."""

    scenario_name: str
    episode: int
    road: RoadGeometry
    # per recorded state (reset = step 0, then one per decision)
    time_s: list[float] = field(default_factory=list)
    ego: list[tuple[float, float, float, float, float]] = field(default_factory=list)
    ego_size_m: tuple[float, float] = (5.0, 2.0)
    speed_mps: list[float] = field(default_factory=list)
    ttc_s: list[float] = field(default_factory=list)
    maneuver: list[int] = field(default_factory=list)  # -1 at reset
    vehicle_counts: list[int] = field(default_factory=list)
    vehicles: list[tuple[str, float, float, float, float, float]] = field(default_factory=list)
    signal_counts: list[int] = field(default_factory=list)
    signals: list[tuple[float, float, str]] = field(default_factory=list)
    vehicle_speeds: list[float] = field(default_factory=list)  # beside ``vehicles``
    masks: list[np.ndarray] = field(default_factory=list)  # the maneuvers offered in each state
    picks: list[int] = field(default_factory=list)  # per decision: what the policy picked
    # per decision
    events: list[str] = field(default_factory=list)  # what went wrong, the outcome at the end
    reward: list[float] = field(default_factory=list)
    terms: dict[str, list[float]] = field(default_factory=dict)
    extras: dict[str, list[np.ndarray]] = field(default_factory=dict)
    commands: list[list[float]] = field(default_factory=list)
    """Per decision, a continuous command carried out: (acceleration [m/s2], intent)."""

    @property
    def steps(self) -> int:
        return len(self.reward)

    def trim(self) -> None:
        """Drop what a decision cut short left behind (a stop signal raised between its
        appends): every list back to the last whole decision (``events`` is appended last) and
        the states up to it, so a ``-partial`` recording is as consistent as a whole one."""
        n = len(self.events)
        states = n + 1
        per_state: tuple[list[Any], ...] = (self.time_s, self.ego, self.speed_mps, self.ttc_s,
                                            self.maneuver, self.vehicle_counts, self.masks,
                                            self.signal_counts)  # fmt: skip
        for values in per_state:
            del values[states:]
        del self.vehicles[sum(self.vehicle_counts) :]
        del self.vehicle_speeds[sum(self.vehicle_counts) :]
        del self.signals[sum(self.signal_counts) :]
        del self.reward[n:], self.picks[n:], self.commands[n:]
        for terms in self.terms.values():
            del terms[n:]
        for extras in self.extras.values():
            del extras[n:]

    def add_state(self, info: dict[str, Any], maneuver: int) -> None:
        snapshot: TrafficSnapshot = info["snapshot"]
        ego = snapshot.ego
        self.time_s.append(snapshot.time_s)
        self.ego.append((ego.x_m, ego.y_m, ego.heading_rad, ego.length_m, ego.width_m))
        self.speed_mps.append(float(info["speed_mps"]))
        self.ttc_s.append(float(info["time_to_collision_s"]))
        self.maneuver.append(maneuver)
        others = snapshot.others
        self.vehicle_counts.append(len(others))
        self.vehicles.extend(
            [(v.vehicle_id, v.x_m, v.y_m, v.heading_rad, v.length_m, v.width_m) for v in others]
        )
        self.vehicle_speeds.extend(v.speed_mps for v in others)
        offered = info.get("maneuver_mask", info.get("action_mask", np.ones(len(Maneuver), bool)))
        self.masks.append(np.asarray(offered))
        self.signal_counts.append(len(snapshot.signals))
        self.signals.extend((s.x_m, s.y_m, s.state) for s in snapshot.signals)

    def add_decision(
        self, action: Action, reward: float, info: dict[str, Any], extras: dict[str, np.ndarray]
    ) -> None:
        self.reward.append(float(reward))
        # a continuous command's pick is the maneuver it came to (the env's ``maneuver``)
        self.picks.append(action if isinstance(action, int) else int(info.get("maneuver", 1)))
        # the terms as the scenario weighs them (their shares of the total), and unweighted
        weighted = info.get("rewards_weighted", {})
        for name, value in weighted.items():
            self.terms.setdefault(name, []).append(float(value))
        for name, value in info["rewards"].items():
            self.terms.setdefault(f"raw/{name}", []).append(float(value))
        if "command" in info:
            self.commands.append([float(v) for v in info["command"]])
        for name in EXTRA_KEYS:
            if name in extras:
                self.extras.setdefault(name, []).append(np.asarray(extras[name], dtype=float))
        # What was carried out: a safety shield may have replaced the policy's pick.
        self.add_state(info, int(info.get("maneuver", action)))
        self.events.append(step_events(info))


def step_events(info: dict[str, Any]) -> str:
    """The decision's text line: infractions, an emergency brake, the outcome at the end."""
    parts = [name.replace("_", " ") for name in info.get("infractions", ())]
    if info.get("emergency_brake"):
        parts.append("emergency brake (the simulator forced more than max_decel)")
    if info.get("outcome"):
        verdict = "success" if info.get("success") else "no success"
        parts.append(f"episode ended: {info['outcome'].replace('_', ' ')} ({verdict})")
    return "; ".join(parts)
