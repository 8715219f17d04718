"""The ground floor: scenario files read with ``tomllib`` into frozen, validated dataclasses.

Every layer imports its config from here (``traffic/scenario.py`` only finds scenario files by
name). A scenario is ``scenarios/NAME.toml`` or a folder ``scenarios/NAME/scenario.toml`` (SUMO
ones, beside their SUMO files). Every key is checked where the file is read: an unknown key, a wrong
type or a value out of range raises :class:`ScenarioError` naming the file and the dotted key
(highway-env's shallow ``config.update()`` silently dropped keys, issue 723; we refuse instead).

This module imports no simulator: ``drive-rl scenario list`` stays fast.
"""

from __future__ import annotations

import dataclasses
import itertools
import math
import os
import tomllib
import types
import typing
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from drive_rl.errors import ScenarioError


def _range(lo: float | None = None, hi: float | None = None, *, open_lo: bool = False) -> dict:
    """Field metadata: the allowed range of a number (``open_lo``: strictly above ``lo``)."""
    return {"lo": lo, "hi": hi, "open_lo": open_lo}


@dataclass(frozen=True)
class EpisodeConfig:
    decision_period_s: float = field(default=1.0, metadata=_range(0.0, 60.0, open_lo=True))
    """Time between two decisions of the policy [s]."""
    duration_s: float = field(default=30.0, metadata=_range(0.0, 86400.0, open_lo=True))
    """Episode time limit [s]; reaching it truncates the episode."""

    @property
    def max_decisions(self) -> int:
        return max(1, round(self.duration_s / self.decision_period_s))


@dataclass(frozen=True)
class ObservationConfig:
    vehicles: int = field(default=5, metadata=_range(1, 64))
    """Number of nearest other vehicles in the observation."""
    range_m: float = field(default=100.0, metadata=_range(0.0, 1000.0, open_lo=True))
    """Longitudinal normalisation and the radius beyond which vehicles are not seen [m]."""
    lateral_range_m: float = field(default=12.0, metadata=_range(0.0, 100.0, open_lo=True))
    """Lateral normalisation [m] (about three lanes)."""
    max_speed_mps: float = field(default=40.0, metadata=_range(0.0, 100.0, open_lo=True))
    """Speed normalisation [m/s]."""
    lane_slots: bool = True
    """Add the leader and follower in the ego's lane and in each neighbour lane (gap, relative
    speed, closing rate): the six-vehicle state of the lane-change literature, in fixed slots."""
    lane_width_m: float = field(default=4.0, metadata=_range(0.0, 20.0, open_lo=True))
    """Lateral spacing that sorts other vehicles into the ego's lane and its neighbours [m]."""
    route_lanes: bool = True
    """Add, for the lane to the left, the ego's own and the one to the right: present, whether it
    continues along the ego's route, and how far the ego can drive on in it before it must have
    left it (a lane drop, a turn lane the route does not take)."""
    traffic_signal: bool = True
    """Add the next traffic signal on the route: present, distance to its stop line, red, yellow,
    green, and a countdown (``signal_countdown``)."""
    signal_countdown: str = "link"
    """What the signal block's countdown (its 6th input, / 60 s, clipped to 1) counts down to:
    ``link`` (the default), the next change of the ego's own link between stop and go: from a
    red or yellow until it shows green, from a green (or a green that gives way) until it shows
    red, along the program's phases; ``next_switch``, the signal program's next switch,
    whichever approach it changes (from a red it often leads to red again: checkpoints trained
    before the default changed)."""
    junction: bool = True
    """Add the distance to the next junction on the route."""
    speed_limit: bool = True
    """Add the speed limit where the ego is."""
    trap_inputs: bool = False
    """Add the slow-leader trap (4 inputs, env/observation.py): how much slower than the ego's
    lowest target speed its leader drives, the time until that gap closes at the lowest speed,
    and whether each neighbour lane is open. Off: every layout stays as it was."""
    road_range_m: float = field(default=200.0, metadata=_range(0.0, 5000.0, open_lo=True))
    """Normalisation of the distances to a lane's end, a stop line, a junction [m]; farther
    reads 1."""
    slot_frame: str = "ego"
    """The frame the lane slots, the lanes beyond, the trap inputs and what reads them (the
    shield, a continuous command's limit) measure the other vehicles in: ``ego``, the ego's
    heading (a heading of 0.034 rad during a lane change puts a car 70 m ahead in the ego's lane
    2.4 m to the side, in the next lane's slot); ``lane``, the heading of the ego's lane where
    the ego is, lateral offsets from that lane's centre line. The per-vehicle rows stay in the
    ego's heading frame either way."""
    kind: str = "kinematics"
    """``kinematics``: the vector above (env/observation.py). ``ttc_grid``: a finite state for
    tabular agents (env/ttc_grid.py), one-hot: the time-to-collision bin of the lane to the left,
    the ego's and the one to the right, times the ego's speed index."""
    ttc_horizon_s: float = field(default=8.0, metadata=_range(0.0, 60.0, open_lo=True))
    """ttc_grid: times to collision beyond this read as a free lane [s]."""
    ttc_bins: int = field(default=4, metadata=_range(1, 16))
    """ttc_grid: equal bins of time to collision over the horizon, per lane (plus one: free)."""
    ttc_speeds_mps: tuple[float, ...] = (20.0, 25.0, 30.0)
    """ttc_grid: the ego's target speeds; its speed index is that of the nearest [m/s]."""


@dataclass(frozen=True)
class RewardConfig:
    """Weights of the named reward terms; the terms are in ``info["rewards"]``."""

    collision: float = -1.0
    """Weight of the step with a collision (term 1 then)."""
    high_speed: float = 0.4
    """Weight of the forward speed, mapped by ``speed_range_mps`` to 0..1."""
    right_lane: float = 0.1
    """Weight of the lane position: 0 leftmost .. 1 rightmost."""
    lane_change: float = 0.0
    """Weight of a step with a lane change (a negative weight discourages them)."""
    progress: float = 0.0
    """Weight of the distance driven in the step over ``speed_range_mps[1]`` x the period."""
    infraction: float = -1.0
    """Weight of a step with an infraction other than a collision (a red light run, a lane run
    out of, stalled), whether it ends the episode or only costs; like ``collision`` it is the
    worst case of the normalisation."""
    overspeed: float = 0.0
    """Weight of the step's speed above the limit where the ego is, over ``overspeed_mps``
    (term 0 within the limit, 1 at ``overspeed_mps`` above it or more): the driving score's
    speed-limit factor (env/score.py) as a reward; 0: not rewarded."""
    overspeed_mps: float = field(default=2.23, metadata=_range(0.0, 50.0, open_lo=True))
    """Overspeed that takes the overspeed term to 1 (the score's ``max_overspeed_mps``) [m/s]."""
    short_headway: float = 0.0
    """Weight of a short time gap to the leader in the ego's lane: term ``1 - gap / (speed x
    short_headway_s)`` where that is positive (gap bumper to bumper, the ego's speed), 0 when
    standing; a cost before the rear-end, where the collision term comes too late. 0: not
    rewarded."""
    short_headway_s: float = field(default=1.0, metadata=_range(0.0, 10.0, open_lo=True))
    """Time gap to the leader below which the short_headway term is above 0 [s]."""
    discomfort: float = 0.0
    """Weight of a step outside the driving score's comfort bounds (env/score.py, nuPlan's: the
    ego's acceleration in [-4.05, 2.40] m/s^2 and its change over the step within 4.13 m/s^3):
    term 1 then, else 0; 0: not rewarded."""
    standing: float = 0.0
    """Weight of standing or driving slowly where the way ahead is free: term ``1 - speed /
    standing_mps`` where that is positive, but 0 while the next signal ahead is red or yellow
    (at any distance), or a vehicle is ahead in the ego's lane within ``standing_free_m``, or a
    give-way signal has its stop line that close, or a junction foe the ego must give way to is
    listed, or the ego's lane ends that close; a cost of waiting now, where the stall
    (``outcomes.stall_s``) comes a minute or more later. 0: not rewarded."""
    standing_mps: float = field(default=5.0, metadata=_range(0.0, 50.0, open_lo=True))
    """Speed at and above which the standing term is 0 [m/s]."""
    standing_free_m: float = field(default=30.0, metadata=_range(0.0, 1000.0, open_lo=True))
    """How far ahead the way must be free (of a vehicle, a give-way stop line, its lane's end)
    for the standing term to count [m]."""
    speed_range_mps: tuple[float, float] = (20.0, 30.0)
    """Forward speeds mapped linearly to a high_speed term of 0 and 1 [m/s]."""
    normalize: bool = True
    """Map the weighted sum to [0, 1] between the worst and best step (highway-env's rule)."""


@dataclass(frozen=True)
class SafetyConfig:
    """A rule-based safety shield over the policy's maneuvers (off unless ``shield = true``).

    A maneuver passes when, in the lane it keeps or moves to, the leader is at least
    ``min_gap_m`` ahead (bumper to bumper) and ``ttc_s`` away at the current closing speed, and,
    for a lane change, the follower there is as far behind by the same two measures; keeping
    the lane at speed (IDLE, FASTER) also needs ``headway_s`` of time gap to the leader. Failing
    maneuvers leave the action mask, so masking agents never pick them; an unmasked pick is
    replaced by the fallback (SLOWER, else IDLE, else a passing lane change) and counted.
    """

    shield: bool = False
    """Turn the shield on."""
    min_gap_m: float = field(default=2.0, metadata=_range(0.0, 200.0))
    """Smallest bumper-to-bumper gap to the leader, and for a lane change to the follower [m]."""
    ttc_s: float = field(default=3.0, metadata=_range(0.0, 60.0))
    """Smallest time to collision at the current speeds to the same vehicles [s]."""
    headway_s: float = field(default=0.8, metadata=_range(0.0, 10.0))
    """Smallest time gap (gap / ego speed) to the own-lane leader for IDLE and FASTER [s]."""
    faster_gain_mps: float = field(default=0.0, metadata=_range(0.0, 50.0))
    """FASTER is checked as if the ego already drove this much faster (0: at its speed now;
    a target-speed step, 5 m/s on highway-env, checks where FASTER leads) [m/s]."""
    signal_decel_mps2: float = field(default=0.0, metadata=_range(0.0, 20.0))
    """Stop lines: > 0 checks that the ego, keeping its speed (IDLE, a lane change) or speeding
    up (FASTER) for ``signal_reaction_s``, can still stop before a red stop line braking at this
    deceleration (and before a yellow one it can still stop for, and before a green that turns
    red before the ego would cross it); where it cannot stop for a yellow any more, it must
    cross before red (the signal's ``red_in_s``); 0: signals are not checked.
    Plan below the ego's ``max_decel_mps2``: SLOWER steps down one target speed a decision
    [m/s^2]."""
    signal_reaction_s: float = field(default=1.0, metadata=_range(0.0, 10.0))
    """Time the ego keeps its speed before it brakes, in the stop-line check: a decision [s]."""
    signal_margin_m: float = field(default=2.0, metadata=_range(0.0, 50.0))
    """Distance left before the stop line when stopped, in the stop-line check [m]."""
    signal_accel_mps2: float = field(default=1.5, metadata=_range(0.1, 20.0))
    """The acceleration the stop-line check assumes where the ego speeds up to its target
    speed, to tell when it crosses the line (before a red to come, or not) [m/s^2]."""
    lane_change_headway_s: float = field(default=0.0, metadata=_range(0.0, 10.0))
    """Smallest time gap for a lane change: to the target lane's leader at the ego's speed, and
    of the follower there to the ego at the follower's speed (0: not checked) [s]."""
    brake_decel_mps2: float = field(default=0.0, metadata=_range(0.0, 20.0))
    """A braking leader, for a lane change: the vehicle behind (the ego behind the new leader,
    the follower behind the ego) reacts after ``lane_change_headway_s`` and brakes at this
    deceleration; the gap must still hold if the vehicle ahead brakes at ``leader_decel_mps2``
    (RSS's safe distance, Shalev-Shwartz et al. 2017); 0: not checked [m/s^2]."""
    leader_decel_mps2: float = field(default=8.0, metadata=_range(0.1, 20.0))
    """How hard the vehicle ahead may brake, in the braking-leader check [m/s^2]."""
    watch_lane_beyond: bool = False
    """A lane change also needs the nearest leader and follower in the lane beyond the target
    lane (two lanes over) to pass the target lane's checks, as if they were in it already: a
    driver there may change into the same lane at the same time (highway-env's drivers give way
    only to a car changing into it ahead of them, not to an ego coming up from behind), and the
    ego meets it in the middle lane."""
    junction_gap_s: float = field(default=0.0, metadata=_range(0.0, 30.0))
    """Crossing and merging traffic in the junctions ahead (with ``signal_decel_mps2`` > 0): a
    maneuver passes if the ego, at the speed it leads to, leaves the conflict area this long
    before a vehicle it must give way to (or one already in it) arrives, or arrives this long
    after it has left; else the ego must still be able to stop before the conflict area, as
    before a red stop line; 0: not checked [s]."""
    yield_green: str = "stop"
    """A green that must give way (SUMO's ``g``, e.g. a left turn across oncoming traffic), in
    the stop-line check: "stop" judges it as red (the ego waits for a protected phase, which a
    generated grid's left turns may never get: the ego then waits until it stalls); "give_way"
    judges it as green, so the junction check (``junction_gap_s`` > 0, which it needs) decides
    by the traffic the ego must give way to."""
    lane_end_m: float = field(default=0.0, metadata=_range(0.0, 5000.0))
    """A lane change into a lane that does not continue on the ego's route and ends within this
    distance fails (it leads to a lane-ended outcome); 0: not checked [m]."""
    lane_keep_s: float = field(default=1.0, metadata=_range(0.1, 10.0))
    """With ``lane_end_m`` > 0: in an own lane that does not continue on the route, beside a
    lane the ego may change to that does, keeping the lane (IDLE, FASTER, SLOWER) fails once
    the lane left is shorter than twice this long at the speed the maneuver leads to, plus
    ``min_gap_m``: one more period in the lane, then one for the lane change, so the last
    chance to change is not missed (the lane-change check alone passed IDLE to the lane's end);
    and, while the change into the lane that continues passes every check, once it is shorter
    than that at the lane's speed limit (a standing ego needed only ``min_gap_m``); three
    times, not twice, where two changes are needed (an outer lane of three, the route turning
    off on the far side: the change into the middle lane passes the lane-end check then);
    a decision period [s]."""
    trap_horizon_s: float = field(default=0.0, metadata=_range(0.0, 60.0))
    """Look ahead for the slow-leader trap: an own-lane leader slower than the lowest speed the
    ego keeps by choice (highway-env: its lowest target speed; SLOWER goes no lower), whose gap
    would close to ``min_gap_m`` within this time at the ego's speed (at least that lowest one),
    ends in a collision once the lanes beside are taken. While a lane change passes every check
    into a lane that is no such trap itself (at the lowest speed), every maneuver but those lane
    changes fails (SLOWER too), so the judge marks the approach, not only the last decisions
    where nothing avoids it; 0: not checked [s]."""
    mask: bool = True
    """true: failing maneuvers leave the action mask, so masking agents never pick them.
    false: the mask stays the simulator's; a failing pick is still replaced by the fallback,
    and costs ``intervention_penalty``: the agent learns what the shield forbids, to train a
    policy that then drives without it (Saunders et al. 2018, "Trial without error")."""
    intervention_penalty: float = field(default=0.0, metadata=_range(0.0, 10.0))
    """Subtracted from the reward of a step where the shield replaced the maneuver."""
    intervene: bool = True
    """false: the shield only judges. It masks nothing and replaces nothing (``mask`` and
    ``intervention_penalty`` then do nothing), so the traffic is the scenario's as if no shield
    were there, and each step still reports which available maneuvers fail the checks
    (``info["unsafe_mask"]``). A learner that keeps to that judgement (dqn ``shield_margin``,
    ppo ``shield_coef``) is then taught on the states its own policy reaches, not only on those
    a shield lets it reach: the expert labels the learner's states, as in DAgger (Ross et al.
    2011)."""

    teacher_fade: str = "none"
    """The shield as a teacher that steps back (``env/teacher.py``): while training, each step
    the shield intervenes (masks, replaces) only with a probability that fades from
    ``teacher_p0`` to 0 over ``teacher_fade_share`` of the decision budget: "linear",
    "exponential", or "none" (it always intervenes). Where it does not, it only judges (as
    ``intervene = false``: ``info["unsafe_mask"]`` for ``shield_margin`` / ``shield_coef``).
    Evaluation is never faded: ``drive-rl eval --shield off`` gives the figures without it."""
    teacher_p0: float = field(default=1.0, metadata=_range(0.0, 1.0))
    """The probability that the shield intervenes at a step, at the start of training."""
    teacher_fade_share: float = field(default=0.5, metadata=_range(0.0, 1.0, open_lo=True))
    """The share of the training budget after which the shield no longer intervenes."""

    @property
    def intervenes(self) -> bool:
        """Whether a shield is on that masks or replaces maneuvers (not only judges them)."""
        return self.shield and self.intervene

    @property
    def fades(self) -> bool:
        """Whether training fades the shield's interventions out (``teacher_fade``)."""
        return self.intervenes and self.teacher_fade != "none"


INFRACTION_ACTIONS = ("terminate", "penalty")
TEACHER_FADES = ("none", "linear", "exponential")
YIELD_GREENS = ("stop", "give_way")
SLOT_FRAMES = ("ego", "lane")
SIGNAL_COUNTDOWNS = ("next_switch", "link")
SUCCESS_RULES = ("distance", "route")


ACTION_KINDS = ("maneuvers", "continuous")


@dataclass(frozen=True)
class ActionConfig:
    """What the policy picks each decision (``[action]``)."""

    kind: str = "maneuvers"
    """``maneuvers``: one of the five discrete maneuvers (the default). ``continuous``: a command
    of two numbers, a target acceleration [m/s2] in [-max_decel_mps2, max_accel_mps2] held for
    the decision period, and a lane-change intent in [-1, 1] (negative: to the left) that starts
    a lane change past ``lane_change_threshold``; the lateral motion stays the backend's
    lane-change model."""
    max_accel_mps2: float = field(default=2.0, metadata=_range(0.0, 10.0, open_lo=True))
    """The largest acceleration a continuous command asks for [m/s2]."""
    max_decel_mps2: float = field(default=4.0, metadata=_range(0.0, 10.0, open_lo=True))
    """The hardest braking a continuous command asks for [m/s2] (a positive number)."""
    lane_change_threshold: float = field(default=0.5, metadata=_range(0.0, 1.0, open_lo=True))
    """|intent| beyond which a lane change towards its side starts."""
    lane_change_release: float = field(default=0.25, metadata=_range(0.0, 1.0))
    """Hysteresis: after a change, the next one waits until |intent| fell below this, so an
    intent held past the threshold changes lane once."""

    @property
    def continuous(self) -> bool:
        return self.kind == "continuous"


@dataclass(frozen=True)
class OutcomesConfig:
    """How an episode ends and what counts as success (see ``env/outcomes.py``).

    An infraction either ends the episode (``"terminate"``) or costs ``reward.infraction`` and
    the episode goes on (``"penalty"``); either way it is counted and the episode is no success.
    A collision always ends the episode.
    """

    red_light: str = "terminate"
    """The ego's front crossed a stop line on red: "terminate" or "penalty"."""
    lane_ended: str = "terminate"
    """The ego reached the end of a lane that does not continue on its route."""
    stalled: str = "terminate"
    """The ego made no progress (``stall_distance_m``) for ``stall_s``."""
    stall_s: float = field(default=60.0, metadata=_range(0.0, 86400.0))
    """Time without progress that counts as stalled [s]; 0: never."""
    stall_distance_m: float = field(default=1.0, metadata=_range(0.0, 1000.0))
    """Progress that resets the stall clock [m]."""
    success: str | None = None
    """"route": only a completed route is a success. "distance": also reaching the time limit
    after ``success_distance_m`` without infraction (an open road). Unset: "route" on a SUMO
    scenario whose ego has a route (``ego_route``, ``ego_edges``, or ``ego_start_edge`` with
    ``ego_end_edge``), "distance" elsewhere; the run's ``config.toml`` shows which."""
    success_distance_m: float = field(default=0.0, metadata=_range(0.0, 1e6))
    """With ``success = "distance"``: what the ego must have driven by the time limit [m]."""


@dataclass(frozen=True)
class HighwaySection:
    env_id: str = "highway-fast-v0"
    """The highway-env environment id: highway-v0, highway-fast-v0, merge-v1, roundabout-v1."""
    config: dict[str, Any] = field(default_factory=dict)
    """Overrides of that environment's ``default_config()``; keys are checked against it."""


GENERATED_KINDS = ("grid", "spider", "rand")
SIGNAL_TYPES = ("static", "actuated", "delay_based")
TLS_LAYOUTS = ("opposites", "incoming")


@dataclass(frozen=True)
class GenerateConfig:
    """``[sumo.generate]``: a new road network per map, built with SUMO's own tools
    (``netgenerate``, ``randomTrips.py``; see ``traffic/generated.py``), instead of files.

    Every map is a pure function of its map seed and these keys: each range is drawn from per
    map. Training episodes drive on the map seeds ``0 .. maps - 1``, evaluation (held-out)
    episodes on ``HELD_OUT_MAP_SEED + 0 .. held_out_maps - 1``: the two never share a map.
    """

    kinds: tuple[str, ...] = ("grid",)
    """Network kinds, one drawn per map: ``grid``, ``spider``, ``rand`` (netgenerate's)."""
    maps: int = field(default=64, metadata=_range(1, 2**20))
    """Training maps: map seeds 0 .. maps - 1, the episode seed picks one."""
    held_out_maps: int = field(default=16, metadata=_range(1, 2**20))
    """Held-out maps for evaluation episodes (seeds below 2^31), never trained on."""
    lanes: tuple[int, int] = (1, 3)
    """Lanes per direction on the streets, drawn from this range (inclusive)."""
    turn_lanes: tuple[int, int] = (0, 1)
    """Extra left-turn lanes before each junction, drawn from this range (inclusive)."""
    turn_lane_m: float = field(default=40.0, metadata=_range(5.0, 500.0))
    """Length of the generated turn lanes [m]."""
    speed_limits_mps: tuple[float, ...] = (11.11, 13.89, 16.67)
    """Speed limits of the streets, one drawn per map [m/s]."""
    junctions: tuple[int, int] = (3, 5)
    """Grid: junctions per side; spider: circles; rand: a size, drawn from this range."""
    block_m: tuple[float, float] = (150.0, 250.0)
    """Distance between neighbouring junctions, drawn from this range [m]."""
    signal_types: tuple[str, ...] = SIGNAL_TYPES
    """Signal program types, one drawn per map: ``static``, ``actuated``, ``delay_based``."""
    cycle_s: tuple[int, int] = (60, 120)
    """Signal cycle, drawn from this range [s]."""
    signal_offsets: bool = True
    """Shift half the signals by half a cycle and a quarter by a quarter (drawn per map)."""
    trip_period_s: tuple[float, float] = (1.0, 4.0)
    """Seconds between two departures of the background traffic (randomTrips ``-p``), drawn
    log-uniformly from this range: lower is denser [s]."""
    route_signals: int = field(default=3, metadata=_range(1, 64))
    """The ego's route crosses at least this many signalised junctions."""
    green_s: tuple[int, int] | None = None
    """Signal green time, drawn from this range per map (netgenerate's ``--tls.green.time``,
    in place of ``cycle_s``: the cycle is then what the program's phases add up to) [s];
    unset, the greens fill the drawn ``cycle_s``."""
    tls_layouts: tuple[str, ...] = ()
    """Signal phase layouts, one drawn per map (netgenerate's ``--tls.layout``): ``opposites``
    (opposite approaches go together, with a left-turn phase where there are turn lanes),
    ``incoming`` (each approach has a phase of its own); empty: netgenerate's default
    (``opposites``)."""


@dataclass(frozen=True)
class SumoSection:
    """SUMO files (paths relative to the scenario folder) and how the ego is placed."""

    sumocfg: str | None = None
    """A ``.sumocfg``: its net, route and additional files and options (outputs are dropped)."""
    net: str | None = None
    """A ready ``.net.xml`` (instead of ``sumocfg`` or ``nodes`` + ``edges``)."""
    routes: tuple[str, ...] = ()
    """Route files (``.rou.xml``): the traffic; with ``sumocfg``, added to its own."""
    nodes: str | None = None
    """Plain node file (``.nod.xml``), compiled with ``edges`` by netconvert (cached)."""
    edges: str | None = None
    """Plain edge file (``.edg.xml``), with ``nodes``."""
    connections: str | None = None
    """Plain connection file (``.con.xml``) for netconvert, optional."""
    types: str | None = None
    """Plain edge-type file (``.typ.xml``) for netconvert, optional."""
    generate: GenerateConfig | None = None
    """``[sumo.generate]``: generated networks, one per map seed, instead of files (the ego's
    route is then chosen on each map)."""
    signal_shift: bool = True
    """Shift every signal program by the same time, drawn from the episode seed within the
    longest cycle, at each reset: episodes meet the signals at different phases (the signals
    keep their offsets to each other, a green wave stays one)."""
    additional: tuple[str, ...] = ()
    """Additional files: signal programs (``<tlLogic>``), stops; files that write outputs are
    refused."""
    ego_route: str | None = None
    """A route id from the route files."""
    ego_edges: tuple[str, ...] = ()
    """The ego's route as a list of edges."""
    ego_start_edge: str | None = None
    """A start edge; with ``ego_end_edge`` SUMO's router finds the route."""
    ego_end_edge: str | None = None
    """With ``ego_start_edge``: the route's last edge (unset: straight on to the road's end)."""
    ego_depart_lane: int | None = field(default=None, metadata=_range(0, 16))
    """The ego's start lane, 0 = leftmost (drive-rl's convention); unset: SUMO's "best" lane."""
    ego_depart_speed_mps: float = field(default=20.0, metadata=_range(0.0, 100.0))
    """The ego's speed when inserted (at most its first edge's speed limit); its first target
    speed is the nearest target speed [m/s]."""
    begin_s: float | None = field(default=None, metadata=_range(0.0, 1e7))
    """SUMO's start time [s]; unset: the ``.sumocfg``'s ``<begin>``, else 0. Real-city demand often
    starts in the morning (e.g. 25200)."""
    warmup_s: float = field(default=60.0, metadata=_range(0.0, 86400.0))
    """Simulated time from ``begin_s`` before the ego is inserted, so traffic is present [s]."""
    warmup_states: int = field(default=16, metadata=_range(0, 1024))
    """Distinct warm-ups kept as saved SUMO states: a reset loads one (episode seed modulo this)
    instead of simulating the warm-up again, then runs 0-9 s more traffic by the seed. 0: every
    reset simulates its own warm-up."""
    step_length_s: float = field(default=0.1, metadata=_range(0.0, 10.0, open_lo=True))
    """SUMO's simulation step; a decision period is a whole number of them [s]."""
    target_speeds_mps: tuple[float, ...] = (20.0, 25.0, 30.0)
    """The ego's target speeds, stepped by FASTER and SLOWER [m/s]."""
    can_stop: bool = True
    """SLOWER from the lowest target speed brings the ego to a standstill (a target of 0 below
    the others), within ``max_decel_mps2``; FASTER pulls away again."""
    max_accel_mps2: float = field(default=2.6, metadata=_range(0.0, 20.0, open_lo=True))
    """The ego's acceleration towards a higher target speed [m/s^2]."""
    max_decel_mps2: float = field(default=4.5, metadata=_range(0.0, 20.0, open_lo=True))
    """The ego's deceleration towards a lower target speed [m/s^2]."""
    traffic_vph_per_lane: float = field(default=0.0, metadata=_range(0.0, 10000.0))
    """Traffic made as flows when the scenario has no route files [vehicles/h/lane]."""
    neighbour_radius_m: float = field(default=150.0, metadata=_range(0.0, 2000.0, open_lo=True))
    """Vehicles within this distance of the ego are in the snapshot [m]."""
    extra_args: tuple[str, ...] = ()
    """More ``sumo`` command-line options (output options are refused)."""


@dataclass(frozen=True)
class Scenario:
    name: str
    backend: str
    path: Path
    """The scenario file; SUMO paths are relative to its folder."""
    description: str = ""
    episode: EpisodeConfig = field(default_factory=EpisodeConfig)
    observation: ObservationConfig = field(default_factory=ObservationConfig)
    reward: RewardConfig = field(default_factory=RewardConfig)
    safety: SafetyConfig = field(default_factory=SafetyConfig)
    outcomes: OutcomesConfig = field(default_factory=OutcomesConfig)
    action: ActionConfig = field(default_factory=ActionConfig)
    highway: HighwaySection | None = None
    sumo: SumoSection | None = None
    mix: tuple[MixMember, ...] = ()
    """A mix (``[mix]``): its scenarios and their weights; each episode plays one of them, drawn
    from the episode's seed (``traffic/maps.py``). Its own sections are its first member's; the
    members share the observation layout and the decision period."""

    @property
    def folder(self) -> Path:
        return self.path.parent

    def resolve(self, relative: str, key: str) -> Path:
        """A path of the scenario, refused where it leaves the scenario's folder."""
        return resolve_inside(self.folder, relative, self.path, key)


@dataclass(frozen=True)
class MixMember:
    """One scenario of a mix, and how often an episode plays it (relative weight)."""

    scenario: Scenario
    weight: float


TRAIN_SEED_BASE = 2**31
"""Training episodes reset with seeds in [2^31, 2^32); evaluation seeds lie below: disjoint
(``training/seeds.py`` plans them; generated maps and mixes are drawn from them)."""
HELD_OUT_MAP_SEED = 2**20
"""Generated maps of evaluation episodes have map seeds from here on; training maps lie below."""


def observation_mismatch(
    trained: ObservationConfig, other: ObservationConfig, where: str = ""
) -> str | None:
    """The first observation setting in which ``other`` differs from ``trained`` (a policy's
    inputs would mean something else), as ``observation.KEY: A here, B in WHERE``; else None."""
    for item in dataclasses.fields(ObservationConfig):
        a, b = getattr(trained, item.name), getattr(other, item.name)
        if a != b:
            shown = lambda v: list(v) if isinstance(v, tuple) else v  # noqa: E731
            return f"observation.{item.name}: {shown(b)!r} here, {shown(a)!r} in {where}".rstrip()
    return None


def decision_mismatch(
    trained_period_s: float,
    trained: ActionConfig,
    period_s: float,
    other: ActionConfig,
    where: str = "",
) -> str | None:
    """The first decision setting in which a scenario (``period_s``, ``other``) differs from
    what a policy was trained with: the decision period (a maneuver or a command is held that
    long, its returns discounted per decision) and the action (its kind, a command's bounds), as
    ``KEY: A here, B in WHERE``; else None."""
    if period_s != trained_period_s:
        return f"episode.decision_period_s: {period_s} here, {trained_period_s} in {where}".rstrip()
    for item in dataclasses.fields(ActionConfig):
        a, b = getattr(trained, item.name), getattr(other, item.name)
        if a != b:
            return f"action.{item.name}: {b!r} here, {a!r} in {where}".rstrip()
    return None


def make_mix(
    name: str, path: Path, description: str, members: list[tuple[Scenario, float]]
) -> Scenario:
    """A mix of scenarios as one :class:`Scenario`; refused where a member is itself a mix, or
    differs from the first in its observation layout, its action or its decision period."""
    if not members:
        raise ScenarioError(f"{path}: mix.scenarios: give at least one scenario")
    first = members[0][0]
    for scenario, weight in members:
        if scenario.mix:
            raise ScenarioError(f"{path}: mix.scenarios: {scenario.name} is itself a mix")
        if not (weight > 0.0 and math.isfinite(weight)):
            raise ScenarioError(f"{path}: mix.weights: {weight!r} must be above 0")
        differs = observation_mismatch(first.observation, scenario.observation, first.name)
        if differs is not None:
            raise ScenarioError(f"{path}: mix: scenario {scenario.name}: {differs}")
        differs = decision_mismatch(
            first.episode.decision_period_s,
            first.action,
            scenario.episode.decision_period_s,
            scenario.action,
            first.name,
        )
        if differs is not None:
            raise ScenarioError(f"{path}: mix: scenario {scenario.name}: {differs}")
    backend = "sumo" if any(s.backend == "sumo" for s, _ in members) else "highway"
    return Scenario(
        name=name,
        backend=backend,
        path=path,
        description=description,
        episode=first.episode,
        observation=first.observation,
        reward=first.reward,
        safety=first.safety,
        outcomes=first.outcomes,
        action=first.action,
        mix=tuple(MixMember(s, float(w)) for s, w in members),
    )


def with_safety(scenario: Scenario, **changes: Any) -> Scenario:
    """The scenario with these ``[safety]`` settings changed, in each member of a mix too (an
    episode of a mix applies its member's)."""
    mix = tuple(MixMember(with_safety(m.scenario, **changes), m.weight) for m in scenario.mix)
    safety = dataclasses.replace(scenario.safety, **changes)
    return dataclasses.replace(scenario, safety=safety, mix=mix)


MemberLoader = typing.Callable[[str, Path], Scenario]
"""(a mix's scenario entry, the mix file) -> that scenario (``traffic/scenario.py`` finds it)."""


def parse_mix(data: dict[str, Any], path: Path, load_member: MemberLoader) -> Scenario:
    """A mix file: ``name``, ``description``, ``[mix]`` with ``scenarios`` (names or paths
    relative to the file) and optional ``weights`` (default: equal)."""
    for key in data:
        if key not in ("name", "description", "mix"):
            raise ScenarioError(
                f"{path}: unknown key {key!r} in a mix file (known: name, description, [mix])"
            )
    table = data["mix"]
    if not isinstance(table, dict):
        raise ScenarioError(f"{path}: mix: expected a table, got {table!r}")
    for key in table:
        if key not in ("scenarios", "weights"):
            raise ScenarioError(f"{path}: unknown key mix.{key!r} (known: scenarios, weights)")
    if "scenarios" not in table:
        raise ScenarioError(f"{path}: missing key mix.scenarios")
    names = _coerce(table["scenarios"], tuple[str, ...], f"{path}: mix.scenarios")
    weights = _coerce(
        table.get("weights", [1.0] * len(names)), tuple[float, ...], f"{path}: mix.weights"
    )
    if len(weights) != len(names):
        raise ScenarioError(
            f"{path}: mix.weights: {len(weights)} weights for {len(names)} scenarios"
        )
    members = []
    for i, (entry, weight) in enumerate(zip(names, weights, strict=True)):
        try:
            members.append((load_member(entry, path), weight))
        except ScenarioError as error:
            raise ScenarioError(f"{path}: mix.scenarios[{i}]: {error}") from None
    name = _coerce(data.get("name", path.stem), str, f"{path}: name")
    description = _coerce(data.get("description", ""), str, f"{path}: description")
    return make_mix(name, path, description, members)


BACKENDS = ("highway", "sumo")
_SECTIONS: dict[str, type] = {
    "episode": EpisodeConfig,
    "observation": ObservationConfig,
    "reward": RewardConfig,
    "safety": SafetyConfig,
    "outcomes": OutcomesConfig,
    "action": ActionConfig,
    "highway": HighwaySection,
    "sumo": SumoSection,
}


def resolve_inside(folder: Path, relative: str, source: Path, key: str) -> Path:
    if os.path.isabs(relative):
        raise ScenarioError(f"{source}: {key}: absolute path {relative!r}; paths are relative")
    root = folder.resolve()
    target = (root / relative).resolve()
    if not target.is_relative_to(root):
        raise ScenarioError(f"{source}: {key}: path {relative!r} leaves the scenario folder")
    return target


def _type_name(tp: Any) -> str:
    return getattr(tp, "__name__", str(tp).replace("typing.", ""))


def _coerce(value: Any, tp: Any, where: str) -> Any:
    """Check ``value`` against the annotation ``tp``; return it in that type (lists -> tuples)."""
    origin = typing.get_origin(tp)
    if origin in (typing.Union, types.UnionType):
        options = typing.get_args(tp)
        errors = []
        for option in options:
            if option is type(None):
                continue
            try:
                return _coerce(value, option, where)
            except ScenarioError as error:
                errors.append(error)
        raise errors[0]
    if tp is float:
        if isinstance(value, bool) or not isinstance(value, int | float):
            raise ScenarioError(f"{where}: expected a number, got {value!r}")
        if not math.isfinite(value):
            raise ScenarioError(f"{where}: expected a finite number, got {value!r}")
        return float(value)
    if tp is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise ScenarioError(f"{where}: expected an integer, got {value!r}")
        return value
    if tp is bool:
        if not isinstance(value, bool):
            raise ScenarioError(f"{where}: expected true or false, got {value!r}")
        return value
    if tp is str:
        if not isinstance(value, str):
            raise ScenarioError(f"{where}: expected a string, got {value!r}")
        return value
    if origin is tuple:
        args = typing.get_args(tp)
        if not isinstance(value, list | tuple):
            raise ScenarioError(f"{where}: expected a list, got {value!r}")
        if len(args) == 2 and args[1] is Ellipsis:
            return tuple(_coerce(v, args[0], f"{where}[{i}]") for i, v in enumerate(value))
        if len(value) != len(args):
            raise ScenarioError(f"{where}: expected a list of {len(args)}, got {value!r}")
        pairs = enumerate(zip(value, args, strict=True))
        return tuple(_coerce(v, a, f"{where}[{i}]") for i, (v, a) in pairs)
    if origin is dict:
        if not isinstance(value, dict):
            raise ScenarioError(f"{where}: expected a table, got {value!r}")
        return dict(value)
    raise TypeError(f"unsupported annotation {tp!r} at {where}")  # a bug of ours, not the user's


def _check_range(value: Any, meta: typing.Mapping[str, Any], where: str) -> None:
    lo, hi, open_lo = meta.get("lo"), meta.get("hi"), meta.get("open_lo", False)
    if lo is not None and (value <= lo if open_lo else value < lo):
        bound = f"> {lo}" if open_lo else f">= {lo}"
        raise ScenarioError(f"{where}: {value!r} is out of range (must be {bound})")
    if hi is not None and value > hi:
        raise ScenarioError(f"{where}: {value!r} is out of range (must be <= {hi})")


def _table_type(tp: Any) -> type | None:
    """The dataclass of an annotation ``X`` or ``X | None`` that is one, else None."""
    union = typing.get_origin(tp) in (typing.Union, types.UnionType)
    options = typing.get_args(tp) if union else (tp,)
    found = [o for o in options if dataclasses.is_dataclass(o) and isinstance(o, type)]
    return found[0] if found else None


def build_dataclass(cls: type, data: Any, source: Path, prefix: str) -> Any:
    """Validate a TOML table into the frozen dataclass ``cls``; errors name file and key."""
    where = f"{source}: {prefix}" if prefix else str(source)
    if not isinstance(data, dict):
        raise ScenarioError(f"{where}: expected a table, got {data!r}")
    hints = typing.get_type_hints(cls)
    fields = {f.name: f for f in dataclasses.fields(cls) if f.init}
    for key in data:
        if key not in fields:
            known = ", ".join(sorted(fields))
            raise ScenarioError(
                f"{source}: unknown key {prefix}{'.' if prefix else ''}{key!r} (known: {known})"
            )
    kwargs = {}
    for name, value in data.items():
        key = f"{prefix}.{name}" if prefix else name
        table = _table_type(hints[name])
        if table is not None:  # a nested table, such as [sumo.generate]
            kwargs[name] = build_dataclass(table, value, source, key)
            continue
        coerced = _coerce(value, hints[name], f"{source}: {key}")
        _check_range(coerced, fields[name].metadata, f"{source}: {key}")
        kwargs[name] = coerced
    return cls(**kwargs)


def parse_scenario(data: dict[str, Any], path: Path) -> Scenario:
    path = Path(path)
    top = {k: v for k, v in data.items() if k not in _SECTIONS}
    for key in top:
        if key not in ("name", "backend", "description"):
            raise ScenarioError(
                f"{path}: unknown key {key!r} (known: backend, description, name, "
                + ", ".join(f"[{s}]" for s in _SECTIONS)
                + ")"
            )
    for key in ("name", "backend"):
        if key not in top:
            raise ScenarioError(f"{path}: missing key {key!r}")
    name = _coerce(top["name"], str, f"{path}: name")
    backend = _coerce(top["backend"], str, f"{path}: backend")
    if backend not in BACKENDS:
        raise ScenarioError(f"{path}: backend: {backend!r} is not one of {', '.join(BACKENDS)}")
    sections = {
        s: build_dataclass(cls, data[s], path, s) for s, cls in _SECTIONS.items() if s in data
    }
    other = "sumo" if backend == "highway" else "highway"
    if other in sections:
        raise ScenarioError(f"{path}: section [{other}] does not belong to backend {backend!r}")
    sections.setdefault(backend, _SECTIONS[backend]())
    reward = sections.get("reward", RewardConfig())
    lo, hi = reward.speed_range_mps
    if not lo < hi:
        raise ScenarioError(
            f"{path}: reward.speed_range_mps: {list(reward.speed_range_mps)} must be increasing"
        )
    outcomes = sections.get("outcomes", OutcomesConfig())
    for key in ("red_light", "lane_ended", "stalled"):
        value = getattr(outcomes, key)
        if value not in INFRACTION_ACTIONS:
            raise ScenarioError(
                f"{path}: outcomes.{key}: {value!r} is not one of {', '.join(INFRACTION_ACTIONS)}"
            )
    if outcomes.success is None:  # the default: a routed SUMO scenario is judged by its route
        routed = backend == "sumo" and _routed(sections["sumo"])
        outcomes = dataclasses.replace(outcomes, success="route" if routed else "distance")
        sections["outcomes"] = outcomes
    safety = sections.get("safety", SafetyConfig())
    if safety.teacher_fade not in TEACHER_FADES:
        raise ScenarioError(
            f"{path}: safety.teacher_fade: {safety.teacher_fade!r} is not one of "
            + ", ".join(TEACHER_FADES)
        )
    if safety.yield_green not in YIELD_GREENS:
        raise ScenarioError(
            f"{path}: safety.yield_green: {safety.yield_green!r} is not one of "
            + ", ".join(YIELD_GREENS)
        )
    if safety.yield_green == "give_way" and not (
        safety.junction_gap_s > 0 and safety.signal_decel_mps2 > 0
    ):
        raise ScenarioError(
            f"{path}: safety.yield_green: 'give_way' needs the junction check "
            "(safety.junction_gap_s > 0 and safety.signal_decel_mps2 > 0) to judge who goes first"
        )
    observation = sections.get("observation", ObservationConfig())
    for key, allowed in (("slot_frame", SLOT_FRAMES), ("signal_countdown", SIGNAL_COUNTDOWNS)):
        value = getattr(observation, key)
        if value not in allowed:
            raise ScenarioError(
                f"{path}: observation.{key}: {value!r} is not one of " + ", ".join(allowed)
            )
    action = sections.get("action", ActionConfig())
    if action.kind not in ACTION_KINDS:
        raise ScenarioError(
            f"{path}: action.kind: {action.kind!r} is not one of {', '.join(ACTION_KINDS)}"
        )
    if action.lane_change_release >= action.lane_change_threshold:
        raise ScenarioError(
            f"{path}: action.lane_change_release: {action.lane_change_release} must be below "
            f"lane_change_threshold ({action.lane_change_threshold})"
        )
    if outcomes.success not in SUCCESS_RULES:
        raise ScenarioError(
            f"{path}: outcomes.success: {outcomes.success!r} is not one of "
            + ", ".join(SUCCESS_RULES)
        )
    if backend == "sumo":
        _check_sumo(sections["sumo"], path)
    return Scenario(
        name=name,
        backend=backend,
        path=path,
        description=_coerce(top.get("description", ""), str, f"{path}: description"),
        **sections,
    )


def _routed(sumo: SumoSection) -> bool:
    """Whether the ego has a route with an end it can complete (not only a start edge)."""
    return sumo.ego_route is not None or bool(sumo.ego_edges) or sumo.ego_end_edge is not None


def _check_sumo(sumo: SumoSection, path: Path) -> None:
    forms = [
        sumo.sumocfg is not None,
        sumo.net is not None,
        sumo.nodes is not None or sumo.edges is not None,
        sumo.generate is not None,
    ]
    if sum(forms) != 1:
        raise ScenarioError(
            f"{path}: [sumo] needs exactly one of sumocfg, net, nodes + edges, or [sumo.generate]"
        )
    if (sumo.nodes is None) != (sumo.edges is None):
        raise ScenarioError(f"{path}: [sumo] nodes and edges go together")
    ego_forms = [sumo.ego_route is not None, bool(sumo.ego_edges), sumo.ego_start_edge is not None]
    if sumo.generate is not None:
        _check_generate(sumo, path)
    elif sum(ego_forms) != 1:
        raise ScenarioError(
            f"{path}: [sumo] needs exactly one of ego_route, ego_edges or ego_start_edge"
        )
    if sumo.ego_end_edge is not None and sumo.ego_start_edge is None:
        raise ScenarioError(f"{path}: sumo.ego_end_edge needs sumo.ego_start_edge")
    speeds = sumo.target_speeds_mps
    if not speeds or any(b <= a for a, b in itertools.pairwise(speeds)) or speeds[0] < 0:
        raise ScenarioError(
            f"{path}: sumo.target_speeds_mps: {list(speeds)} must be "
            "non-empty, non-negative and increasing"
        )
    for name in ("sumocfg", "net", "nodes", "edges", "connections", "types"):
        value = getattr(sumo, name)
        if value is not None:
            resolve_inside(path.parent, value, path, f"sumo.{name}")
    for name in ("routes", "additional"):
        for i, value in enumerate(getattr(sumo, name)):
            resolve_inside(path.parent, value, path, f"sumo.{name}[{i}]")


def _check_generate(sumo: SumoSection, path: Path) -> None:
    generate = sumo.generate
    assert generate is not None
    keys = ("ego_route", "ego_edges", "ego_start_edge", "ego_end_edge", "routes", "additional")
    for key in keys:
        if getattr(sumo, key):
            raise ScenarioError(
                f"{path}: sumo.{key}: not with [sumo.generate] (each generated map has its own "
                "traffic and ego route)"
            )
    for key, allowed in (
        ("kinds", GENERATED_KINDS),
        ("signal_types", SIGNAL_TYPES),
        ("tls_layouts", TLS_LAYOUTS),
    ):
        values = getattr(generate, key)
        if not values and key != "tls_layouts":  # (no layout drawn: netgenerate's default)
            raise ScenarioError(f"{path}: sumo.generate.{key}: give at least one")
        for i, value in enumerate(values):
            if value not in allowed:
                raise ScenarioError(
                    f"{path}: sumo.generate.{key}[{i}]: {value!r} is not one of "
                    + ", ".join(allowed)
                )
    limits: dict[str, tuple[float, float]] = {
        "lanes": (1, 4),
        "turn_lanes": (0, 2),
        "junctions": (2, 8),
        "block_m": (50.0, 1000.0),
        "cycle_s": (20, 300),
        "trip_period_s": (0.1, 60.0),
        "green_s": (4, 180),
    }
    for key, (lo, hi) in limits.items():
        if getattr(generate, key) is None:
            continue  # an optional range not given (green_s)
        low, high = getattr(generate, key)
        if not lo <= low <= high <= hi:
            raise ScenarioError(
                f"{path}: sumo.generate.{key}: {[low, high]} must be a range within "
                f"[{lo}, {hi}], lowest first"
            )
    if not generate.speed_limits_mps or not all(
        3.0 <= v <= 40.0 for v in generate.speed_limits_mps
    ):
        raise ScenarioError(
            f"{path}: sumo.generate.speed_limits_mps: {list(generate.speed_limits_mps)} must "
            "be one or more speeds within [3, 40] m/s"
        )


def load_scenario_file(path: Path, load_member: MemberLoader | None = None) -> Scenario:
    """A scenario file; a mix file (``[mix]``) needs ``load_member`` to find its scenarios."""
    from drive_rl.user_files import read_user_text

    path = Path(path)
    text = read_user_text(path, "scenario file", error=ScenarioError)  # no FIFO, bounded
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as error:
        raise ScenarioError(f"{path}: invalid TOML: {error}") from None
    if "mix" in data:
        if load_member is None:
            raise ScenarioError(f"{path}: a mix file: load it with traffic.scenario.load_scenario")
        return parse_mix(data, path, load_member)
    return parse_scenario(data, path)
