"""What highway-env can simulate: a range for every ``[highway.config]`` override drive-rl accepts.

``traffic/highway.py`` checks an override's key and type against the env's ``default_config()``;
this table adds the values. Outside it highway-env fails in ways no user can read, or not at all:
``lanes_count = 0`` is a numpy ``ValueError`` in a worker, ``lanes_count = 100000`` builds roads
for minutes, ``vehicles_count = 1e9`` never finishes its first reset (and ignores SIGTERM while
it runs), ``vehicles_count = -3`` trains on an empty road without a word. Each bound is what
highway-env's own defaults and shipped envs use, widened to what it still simulates at a usable
speed on one core (50 vehicles at 15 Hz run at about 6 decisions/s, ``DESIGN.md``; 100 at
2.5 and 200 at 0.5, measured).

A key highway-env adds later is refused until it has a row here: a value we cannot bound is
not passed on. The checks run in the parent, before a run directory or a worker exists.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from drive_rl.errors import ScenarioError
from drive_rl.traffic.highway_defaults import highway_defaults


@dataclass(frozen=True)
class Bound:
    """The values one ``[highway.config]`` key may take."""

    kind: str
    """``int``, ``float``, ``bool``, ``str`` or ``pair`` (two increasing numbers)."""
    lo: float | None = None
    hi: float | None = None
    open_lo: bool = False
    """Strictly above ``lo``."""
    choices: tuple[Any, ...] = ()
    """The only values allowed (for strings and booleans drive-rl fixes)."""
    why: str = ""
    """Said with the error: what the key does, or why only these values."""


_BEHAVIOURS = tuple(
    f"highway_env.vehicle.behavior.{name}"
    for name in ("IDMVehicle", "LinearVehicle", "AggressiveVehicle", "DefensiveVehicle")
)
_REWARD = Bound("float", -100.0, 100.0, why="highway-env's own reward, unused by drive-rl")

HIGHWAY_LIMITS: dict[str, Bound] = {
    # the road and its traffic
    "lanes_count": Bound("int", 1, 10, why="lanes of the road"),
    "vehicles_count": Bound(
        "int", 0, 100, why="other vehicles; 100 at 15 Hz run at about 2.5 decisions/s"
    ),
    "initial_lane_id": Bound("int", 0, 9, why="the ego's start lane, 0 = leftmost"),
    "ego_spacing": Bound("float", 0.0, 10.0, open_lo=True, why="gap ahead of the ego, x default"),
    "vehicles_density": Bound("float", 0.0, 10.0, open_lo=True, why="traffic density, x default"),
    "other_vehicles_type": Bound(
        "str", choices=_BEHAVIOURS, why="highway-env's driver models, imported by class path"
    ),
    "incoming_vehicle_destination": Bound("int", 0, 2, why="roundabout exit of the first car"),
    "neighbour_vehicles_connected_lanes": Bound("bool"),
    # time
    "simulation_frequency": Bound("int", 1, 100, why="simulation steps per second [Hz]"),
    # highway-env's reward terms (drive-rl computes its own from [reward]; kept finite)
    "collision_reward": _REWARD,
    "right_lane_reward": _REWARD,
    "high_speed_reward": _REWARD,
    "lane_change_reward": _REWARD,
    "merging_speed_reward": _REWARD,
    "reward_speed_range": Bound("pair", 0.0, 100.0, why="speeds [m/s]"),
    "normalize_reward": Bound("bool"),
    "offroad_terminal": Bound("bool"),
    # rendering (highway-env's own viewer; drive-rl records with Rerun)
    "screen_width": Bound("int", 1, 4096, why="[px]"),
    "screen_height": Bound("int", 1, 4096, why="[px]"),
    "scaling": Bound("float", 0.0, 100.0, open_lo=True, why="[px/m]"),
    "centering_position": Bound("pair", 0.0, 1.0, why="fractions of the screen"),
    "show_trajectories": Bound("bool"),
    "render_agent": Bound("bool"),
    "offscreen_rendering": Bound("bool"),
    "real_time_rendering": Bound("bool"),
    "manual_control": Bound(
        "bool", choices=(False,), why="true hands the ego to the keyboard: the policy drives"
    ),
}


def _range_text(bound: Bound) -> str:
    low = "" if bound.lo is None else (f"> {bound.lo:g}" if bound.open_lo else f">= {bound.lo:g}")
    high = "" if bound.hi is None else f"<= {bound.hi:g}"
    return " and ".join(part for part in (low, high) if part)


def check_value(key: str, value: Any, where: str) -> None:
    """One override against its row; a :class:`ScenarioError` naming ``where`` and the key."""
    bound = HIGHWAY_LIMITS.get(key)
    name = f"highway.config.{key}"
    if bound is None:
        raise ScenarioError(
            f"{where}: {name}: drive-rl has no range for this key of highway-env "
            "(see drive_rl/traffic/highway_limits.py), so it is not accepted"
        )
    why = f" ({bound.why})" if bound.why else ""  # appended to each message
    if bound.kind == "pair":
        if (
            not isinstance(value, list | tuple)
            or len(value) != 2
            or not all(isinstance(v, int | float) and not isinstance(v, bool) for v in value)
        ):
            raise ScenarioError(f"{where}: {name}: expected two numbers, got {value!r}{why}")
        for item in value:
            _check_number(item, bound, f"{where}: {name}", value, why)
        if not value[0] < value[1]:
            raise ScenarioError(f"{where}: {name}: {list(value)} must be increasing{why}")
        return
    if bound.kind == "bool" and not isinstance(value, bool):
        raise ScenarioError(f"{where}: {name}: expected true or false, got {value!r}")
    if bound.kind == "str" and not isinstance(value, str):
        raise ScenarioError(f"{where}: {name}: expected a string, got {value!r}")
    if bound.kind == "int" and (isinstance(value, bool) or not isinstance(value, int)):
        raise ScenarioError(f"{where}: {name}: expected an integer, got {value!r}{why}")
    if bound.kind == "float" and (isinstance(value, bool) or not isinstance(value, int | float)):
        raise ScenarioError(f"{where}: {name}: expected a number, got {value!r}{why}")
    if bound.choices and value not in bound.choices:
        allowed = ", ".join(
            repr(c).lower() if isinstance(c, bool) else repr(c) for c in bound.choices
        )
        shown = str(value).lower() if isinstance(value, bool) else repr(value)
        raise ScenarioError(f"{where}: {name}: {shown} is not allowed (one of: {allowed}){why}")
    if bound.kind in ("int", "float"):
        _check_number(value, bound, f"{where}: {name}", value, why)


def _check_number(number: Any, bound: Bound, where: str, shown: Any, why: str) -> None:
    if isinstance(number, float) and not math.isfinite(number):
        raise ScenarioError(f"{where}: expected a finite number, got {shown!r}{why}")
    lo, hi = bound.lo, bound.hi
    below = lo is not None and (number <= lo if bound.open_lo else number < lo)
    if below or (hi is not None and number > hi):
        raise ScenarioError(
            f"{where}: {shown!r} is out of range: must be {_range_text(bound)}{why}"
        )


def check_highway_limits(config: dict[str, Any], env_id: str, source: Path) -> None:
    """Every override within its range, and the ones that depend on each other consistent."""
    where = str(source)
    defaults = highway_defaults(env_id)
    for key, value in config.items():
        check_value(key, value, where)
    lane = config.get("initial_lane_id")
    if lane is not None and "lanes_count" in defaults:
        lanes = config.get("lanes_count", defaults["lanes_count"])
        if lane >= lanes:
            raise ScenarioError(
                f"{where}: highway.config.initial_lane_id: {lane} but the road has {lanes} "
                f"lane{'s' if lanes != 1 else ''} (0 to {lanes - 1}, 0 = leftmost)"
            )
