"""highway-env as a :class:`TrafficBackend`: highway, merge and roundabout, returned as snapshots.

highway-env's own observation (a pandas table per step) and reward are not used: drive-rl
computes both from the snapshot in shared env code. So a decision here advances the simulation
through ``AbstractEnv._simulate`` and reads the vehicles, skipping the work whose result would be
thrown away. That private method is the one place this backend leans on highway-env internals;
it has been stable since highway-env 1.0 and ``test_highway`` pins its behaviour.

Frames: highway-env draws y downwards (lane 0 at the top). Snapshots are in a right-handed world
frame (x forward, y to the left), so y and heading change sign here; lane 0 stays the leftmost.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from drive_rl.config import HighwaySection, Scenario
from drive_rl.errors import ScenarioError
from drive_rl.traffic.highway_defaults import highway_defaults, import_highway_env
from drive_rl.traffic.highway_speedups import speed_up
from drive_rl.types import (
    EGO_DRIVERS,
    NO_LANE,
    Lane,
    LaneAhead,
    Maneuver,
    RoadGeometry,
    TrafficSnapshot,
    VehicleState,
)

HIGHWAY_ENV_IDS = ("highway-v0", "highway-fast-v0", "merge-v1", "roundabout-v1")
# Keys drive-rl sets itself: the decision period comes from [episode], the rest is ours.
"""Who drives the ego: the policy's maneuvers, or the simulator's own driver model (baseline)."""
_OWNED_KEYS = {"policy_frequency", "action", "duration", "controlled_vehicles", "observation"}
# highway-env computes its observation on every reset; drive-rl observes from the snapshot, so
# the cheapest observation type (no attributes: an empty dict) saves ~11 ms of pandas per reset.
_NO_OBSERVATION = {"type": "AttributesObservation", "attributes": []}


def validate_highway_config(section: HighwaySection, scenario: Scenario) -> dict[str, Any]:
    """Check ``[highway.config]`` against the env's ``default_config()``; the merged config."""
    where = scenario.path
    if section.env_id not in HIGHWAY_ENV_IDS:
        raise ScenarioError(
            f"{where}: highway.env_id: {section.env_id!r} is not one of "
            + ", ".join(HIGHWAY_ENV_IDS)
        )
    defaults = highway_defaults(section.env_id)
    for key, value in section.config.items():
        if key not in defaults:
            raise ScenarioError(
                f"{where}: unknown key highway.config.{key!r} for "
                f"{section.env_id} (see its default_config())"
            )
        if key in _OWNED_KEYS:
            instead = (
                "use [observation]"
                if key == "observation"
                else "use [episode] decision_period_s and duration_s"
            )
            raise ScenarioError(f"{where}: highway.config.{key} is set by drive-rl ({instead})")
        default = defaults[key]
        if (
            isinstance(default, bool) != isinstance(value, bool)
            or (isinstance(default, int | float) and not isinstance(value, int | float))
            or (isinstance(default, str) and not isinstance(value, str))
        ):
            raise ScenarioError(
                f"{where}: highway.config.{key}: expected a value like {default!r}, got {value!r}"
            )
    config = dict(section.config)
    frequency = 1.0 / scenario.episode.decision_period_s
    sim_frequency = config.get("simulation_frequency", defaults["simulation_frequency"])
    if abs(round(frequency) - frequency) > 1e-9 or sim_frequency % round(frequency) != 0:
        raise ScenarioError(
            f"{where}: episode.decision_period_s: "
            f"{scenario.episode.decision_period_s} must divide 1 s into a whole "
            f"number of decisions that divides simulation_frequency "
            f"({sim_frequency} Hz)"
        )
    config.update(
        policy_frequency=round(frequency),
        action={"type": "DiscreteMetaAction"},
        observation=_NO_OBSERVATION,
        duration=scenario.episode.duration_s + 1.0,  # drive-rl truncates, not highway-env
    )
    return config


class HighwayBackend:
    """One highway-env environment, stepped one decision period at a time."""

    drawn_steps = True  # (its snapshots carry no signal heads either way)

    def __init__(self, scenario: Scenario, ego_driver: str = "policy") -> None:
        assert scenario.highway is not None
        if ego_driver not in EGO_DRIVERS:
            raise ValueError(f"ego_driver must be one of {EGO_DRIVERS}, not {ego_driver!r}")
        self.scenario = scenario
        self.ego_driver = ego_driver
        self._reads_lane_offset = scenario.observation.slot_frame == "lane"
        config = validate_highway_config(scenario.highway, scenario)
        gym = import_highway_env()
        # No env checker: it would refuse the empty observation space that drive-rl never reads.
        self._env = gym.make(scenario.highway.env_id, config=config, disable_env_checker=True)
        self._core: Any = self._env.unwrapped
        self._ids: dict[int, str] = {}
        self._distance_m = 0.0
        self._last_position = np.zeros(2)
        self._last_lane = 0
        self._last_speed = 0.0
        self._frames = int(
            self._core.config["simulation_frequency"] // self._core.config["policy_frequency"]
        )

    # --- the TrafficBackend contract ---------------------------------------------------------
    def reset(self, seed: int) -> TrafficSnapshot:
        self._env.reset(seed=seed)
        self._ids = {}
        if self.ego_driver == "simulator":
            self._hand_ego_to_idm_mobil()
        speed_up(self._core.road)  # a new road and new vehicles every reset
        ego = self._core.vehicle
        self._distance_m = 0.0
        self._last_position = np.array(ego.position, dtype=float)
        self._last_lane = int(ego.lane_index[2])
        self._last_speed = float(ego.speed)
        return self._snapshot(lane_changed=False)

    def step(self, maneuver: Maneuver, acceleration_mps2: float | None = None) -> TrafficSnapshot:
        core = self._core
        core.time += 1.0 / core.config["policy_frequency"]
        if acceleration_mps2 is not None and self.ego_driver == "policy":
            self._simulate_command(maneuver, acceleration_mps2)
        else:
            # The simulator's driver ignores the maneuver; see the module docstring.
            core._simulate(None if self.ego_driver == "simulator" else int(maneuver))
        ego = core.vehicle
        position = np.array(ego.position, dtype=float)
        self._distance_m += float(np.linalg.norm(position - self._last_position))
        self._last_position = position
        lane = int(ego.lane_index[2])
        lane_changed = lane != self._last_lane
        self._last_lane = lane
        return self._snapshot(lane_changed=lane_changed)

    def _simulate_command(self, maneuver: Maneuver, acceleration_mps2: float) -> None:
        """``_simulate``'s frames with the ego holding ``acceleration_mps2``: its speed
        controller (a P-controller on the target speed, gain ``KP_A``) is given, each frame,
        the target speed that makes it ask for exactly that acceleration (never a target
        below 0: the ego brakes to a stop, it does not reverse); the lateral part of
        ``maneuver`` goes to highway-env's lane-change model as a maneuver would."""
        core = self._core
        ego = core.vehicle
        core.action_type.act(int(maneuver))  # the lane change, if any (IDLE: none)
        dt = 1.0 / core.config["simulation_frequency"]
        for _ in range(self._frames):
            ego.target_speed = max(0.0, float(ego.speed) + acceleration_mps2 / ego.KP_A)
            core.road.act()
            core.road.step(dt)
            core.steps += 1
        core.enable_auto_render = False

    def close(self) -> None:
        self._env.close()

    def road(self) -> RoadGeometry:
        from highway_env.road.lane import StraightLane

        lanes = []
        for (start, end, index), lane in _network_lanes(self._core.road.network):
            if isinstance(lane, StraightLane):
                longitudinal = np.array([0.0, lane.length])
            else:
                longitudinal = np.linspace(0.0, lane.length, max(2, math.ceil(lane.length / 2.0)))
            points = tuple(
                (float(p[0]), -float(p[1])) for p in (lane.position(s, 0.0) for s in longitudinal)
            )
            lanes.append(Lane(f"{start}->{end}:{index}", points, float(lane.width_at(0.0))))
        return RoadGeometry(tuple(lanes))

    def _hand_ego_to_idm_mobil(self) -> None:
        """The ``rule`` baseline: highway-env's own IDM + MOBIL driver takes over the ego."""
        from highway_env.vehicle.behavior import IDMVehicle

        core = self._core
        ego = core.vehicle
        driver = IDMVehicle.create_from(ego)
        driver.target_speed = ego.target_speed
        vehicles = core.road.vehicles
        vehicles[vehicles.index(ego)] = driver
        core.controlled_vehicles[0] = driver

    # --- snapshots -------------------------------------------------------------------------
    def _lowest_speed_mps(self, ego: Any) -> float:
        """The lowest target speed a maneuver sets (SLOWER goes no lower); 0 where the ego
        brakes to any speed (a continuous command) or the simulator drives it."""
        speeds = getattr(ego, "target_speeds", None)
        if self.ego_driver != "policy" or self.scenario.action.continuous or speeds is None:
            return 0.0
        return float(speeds[0])

    def _vehicle_id(self, vehicle: Any) -> str:
        """A stable id per vehicle and episode (highway-env vehicles have none of their own)."""
        key = id(vehicle)  # the road keeps every vehicle alive for the whole episode
        if key not in self._ids:
            self._ids[key] = f"v{len(self._ids)}"
        return self._ids[key]

    def _snapshot(self, *, lane_changed: bool) -> TrafficSnapshot:
        core = self._core
        ego = core.vehicle
        dt = self._frames / core.config["simulation_frequency"]
        acceleration = (float(ego.speed) - self._last_speed) / dt if core.time > 0 else 0.0
        self._last_speed = float(ego.speed)
        others = tuple(
            _vehicle_state(v, self._vehicle_id(v)) for v in core.road.vehicles if v is not ego
        )
        # highway-env's lateral coordinate grows to the right of the lane (its y points down);
        # ours to the left, as the backend's negated y and heading
        along_m, lateral_m = (float(c) for c in ego.lane.local_coordinates(ego.position))
        available = (
            (Maneuver.IDLE,)
            if self.ego_driver == "simulator"
            else tuple(Maneuver(a) for a in core.action_type.get_available_actions())
        )
        return TrafficSnapshot(
            time_s=float(core.time),
            ego=_vehicle_state(ego, "ego", acceleration),
            others=others,
            available=available,
            crashed=bool(ego.crashed),
            off_road=not bool(ego.on_road),
            route_finished=False,
            lane_count=len(core.road.network.all_side_lanes(ego.lane_index)),
            distance_m=self._distance_m,
            target_speed_mps=float(ego.target_speed),
            speed_limit_mps=float(ego.lane.speed_limit or ego.target_speeds[-1]),
            lowest_speed_mps=self._lowest_speed_mps(ego),
            lane_heading_rad=-float(ego.lane.heading_at(along_m)),
            ego_lane_offset_m=-lateral_m if self._reads_lane_offset else 0.0,
            lane_changed=lane_changed,
            lanes_ahead=_lanes_ahead(core.road.network, ego),
        )


_LANE_WALK_EDGES = 20  # roads that loop (roundabouts) continue at least this far


def _lanes_ahead(network: Any, ego: Any) -> tuple[LaneAhead, LaneAhead, LaneAhead]:
    """Left, own and right lane: does it run on to the road's end, or end first (merge-v1's
    acceleration lane)? A lane ends where the next road has no lane of its index; the road's
    own end (no road after it) is no lane end. highway-env's lane 0 is the leftmost."""
    start, end, index = ego.lane_index
    s_m = float(ego.lane.local_coordinates(ego.position)[0])
    found = []
    for lane_index in (index - 1, index, index + 1):
        lanes = network.graph[start][end]
        if not 0 <= lane_index < len(lanes):
            found.append(NO_LANE)
            continue
        run_m = float(lanes[lane_index].length) - s_m
        node, ends = end, False
        for _ in range(_LANE_WALK_EDGES):
            onward = network.graph.get(node, {})
            if not onward:
                break  # the road ends for every lane
            nxt = next((to for to, ls in onward.items() if lane_index < len(ls)), None)
            if nxt is None:
                ends = True
                break
            run_m += float(onward[nxt][lane_index].length)
            node = nxt
        found.append(LaneAhead(True, not ends, max(run_m, 0.0) if ends else math.inf))
    return found[0], found[1], found[2]


def _network_lanes(network: Any) -> list[tuple[tuple[str, str, int], Any]]:
    return [
        ((start, end, i), lane)
        for start, ends in network.graph.items()
        for end, lanes in ends.items()
        for i, lane in enumerate(lanes)
    ]


def _vehicle_state(vehicle: Any, vehicle_id: str, acceleration_mps2: float = 0.0) -> VehicleState:
    return VehicleState(
        vehicle_id=vehicle_id,
        x_m=float(vehicle.position[0]),
        y_m=-float(vehicle.position[1]),
        heading_rad=-float(vehicle.heading),
        speed_mps=float(vehicle.speed),
        lane_index=int(vehicle.lane_index[2]),
        length_m=float(vehicle.LENGTH),
        width_m=float(vehicle.WIDTH),
        acceleration_mps2=acceleration_mps2,
    )
