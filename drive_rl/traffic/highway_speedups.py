"""Faster highway-env frames with bit-identical results, installed on one road at a time.

A highway-fast-v0 decision is five frames of IDM + MOBIL for about twenty vehicles, ~10 ms of
Python. Four costs in it do not need to be paid, and removing them changes no number:

* ``neighbour_vehicles``: every vehicle asks the road for its leader and follower in up to three
  lanes at every frame; highway-env answers by projecting every vehicle onto the lane in a Python
  loop (O(N) ``local_coordinates`` calls per query, O(N^2) per frame). Here all vehicles are
  projected at once, once per lane and frame, for the common case (straight lanes, no obstacles,
  no connected-lane search); anything else goes to highway-env's own method.
* ``StraightLane.local_coordinates``: asked ~900 times per decision, often several times for
  the same lane and position within a frame; each lane remembers its answers by exact position.
* ``RoadNetwork.get_closest_lane_index``: every vehicle looks for its lane after every frame
  (~110 searches per decision), and highway-env's search goes through four method calls per lane
  and an ``np.argmin`` over a list. On a network of straight lanes only, the same sums are done
  inline, the heading difference once per lane heading, and the first minimum is kept as
  ``np.argmin`` keeps it; a NaN distance, a missing heading or a curved lane go to highway-env.
* ``np.clip`` on one number: numpy's dispatch costs ~5 us for what is two comparisons, and the
  controllers call it ~800 times per decision. The vehicles of the road get copies of
  highway-env's own ``act``, ``acceleration`` and ``steering_control`` (the same code objects)
  whose ``np.clip`` compares in Python and returns the np.float64 numpy would have returned.

Nothing is patched globally: a raw highway-env env in the same process is untouched. The
float arithmetic is highway-env's own (no np.dot rewritten as products: numpy's dot uses fused
multiply-adds and would round differently). ``tests/test_highway_env.py`` compares vehicle
states of whole rollouts with and without these.
"""

from __future__ import annotations

import functools
import math
import types
from typing import Any

import numpy as np


def speed_up(road: Any) -> None:
    """Install the speed-ups on this road, its lanes and its vehicles (after every reset)."""
    floats = _floats_match_numpy()
    if floats:
        _prefilter_collisions(road)  # before: the neighbour search counts this road.step's calls
    _vectorise_neighbour_search(road)
    if floats:
        frames = _float_lane_coordinates(road.network)
    else:
        _remember_lane_coordinates(road.network)
    _inline_closest_lane_search(road.network)  # after: it calls the lanes' new local_coordinates
    for vehicle in road.vehicles:
        _scalar_clip(vehicle)
    if floats:
        _float_frame(road, frames)


# --- lane coordinates -------------------------------------------------------------------------
_REMEMBERED = 4096  # positions per lane before the memory starts again
_FLOAT64 = np.dtype(np.float64)


def _remember_lane_coordinates(network: Any) -> None:
    """Each straight lane of this network remembers ``local_coordinates`` by exact position.

    One frame asks a lane for the same position's coordinates several times (following the
    road, steering, the lane search after moving, gaps to other vehicles): ~900 calls per
    decision, each two np.dot. The function is pure (a straight lane never changes), and the
    key is the position's bytes, so -0.0 and 0.0 stay apart: the answer is the one computed."""
    from highway_env.road.lane import StraightLane

    for ends in network.graph.values():
        for lanes in ends.values():
            for lane in lanes:
                # (a network kept across resets would otherwise be wrapped again each time)
                if type(lane) is StraightLane and "local_coordinates" not in vars(lane):
                    lane.local_coordinates = _remembering(lane.local_coordinates)


def _remembering(local_coordinates: Any) -> Any:
    memory: dict[bytes, tuple[float, float]] = {}

    def remembered(position: Any) -> tuple[float, float]:
        # (an equal dtype that is not numpy's own float64 object only skips the memory)
        if type(position) is not np.ndarray or position.dtype is not _FLOAT64:
            return local_coordinates(position)
        key = position.tobytes()
        found = memory.get(key)
        if found is None:
            if len(memory) >= _REMEMBERED:
                memory.clear()
            found = memory[key] = local_coordinates(position)
        return found

    return remembered


# --- closest lane search ---------------------------------------------------------------------
_LANE_METHODS = ("distance_with_heading", "local_angle", "heading_at")  # what the search inlines
_HEADINGS = (float, np.float64, int)  # plain numbers; None, arrays and others: highway-env's


def _inline_closest_lane_search(network: Any) -> None:
    """Give this network (only this one) a ``get_closest_lane_index`` that computes highway-env's
    ``distance_with_heading`` inline for straight lanes: the same operations on the same operands
    (``lane.local_coordinates``, ``wrap_to_pi``, the sum in its order), hence the same floats.

    Installed only where every lane is a plain ``StraightLane`` (no curved lane, no lane with its
    own methods). The graph is read at every call, as highway-env reads it, so a lane added later
    is searched too, and one that is not straight sends the search to highway-env's method."""
    from highway_env.road.lane import StraightLane
    from highway_env.road.road import RoadNetwork
    from highway_env.utils import wrap_to_pi

    if "get_closest_lane_index" in vars(network) or (
        type(network).get_closest_lane_index is not RoadNetwork.get_closest_lane_index
    ):
        return
    lanes = [lane for ends in network.graph.values() for row in ends.values() for lane in row]
    if not lanes or any(
        type(lane) is not StraightLane or any(name in vars(lane) for name in _LANE_METHODS)
        for lane in lanes
    ):
        return
    original = network.get_closest_lane_index  # the bound method of highway-env's RoadNetwork

    def get_closest_lane_index(position: Any, heading: Any = None) -> Any:
        if type(heading) not in _HEADINGS:
            return original(position, heading)  # None: the distance without heading
        best = best_index = None
        # per lane heading: equal headings give equal angles (0.0 and -0.0 are one key, and
        # ``heading - h`` then differs at most in a zero's sign, which ``x + np.pi`` loses)
        angles: dict[Any, Any] = {}
        # the position's floats, for lanes whose local_coordinates are _float_local_coordinates
        xy = (
            position.tolist()
            if type(position) is np.ndarray
            and position.dtype is _FLOAT64
            and position.shape == _SHAPE2
            else None
        )
        for _from, ends in network.graph.items():
            for _to, row in ends.items():
                for _id, lane in enumerate(row):
                    if type(lane) is not StraightLane:
                        return original(position, heading)
                    frame = getattr(lane.local_coordinates, "frame", None)
                    if frame is not None and xy is not None:
                        d0, d1 = xy[0] - frame[1], xy[1] - frame[2]
                        s = 0.0 + ((0.0 + d0 * frame[3]) + d1 * frame[4])
                        r = 0.0 + ((0.0 + d0 * frame[5]) + d1 * frame[6])
                    else:
                        s, r = lane.local_coordinates(position)
                    h = lane.heading  # StraightLane.heading_at(s)
                    angle = angles.get(h)
                    if angle is None:  # abs() of a numpy float is np.abs
                        angle = angles[h] = abs(wrap_to_pi(heading - h))
                    d = abs(r) + max(s - lane.length, 0) + max(0 - s, 0) + 1.0 * angle
                    if d != d:
                        return original(position, heading)  # np.argmin's NaN rule, by itself
                    if best is None or d < best:  # strict: the first minimum, as np.argmin
                        best, best_index = d, (_from, _to, _id)
        return best_index if best_index is not None else original(position, heading)

    network.get_closest_lane_index = get_closest_lane_index


# --- neighbour search -------------------------------------------------------------------------
def _vectorise_neighbour_search(road: Any) -> None:
    """Give this road (only this one) a numpy ``neighbour_vehicles`` with the same result: the
    same vehicles, the same tie-breaking (the front one is the last of equals in road order, the
    rear one the first)."""
    from highway_env.road.lane import StraightLane

    original = road.neighbour_vehicles  # the bound method of highway-env's Road
    installed = "neighbour_vehicles" in vars(road)
    if road.neighbour_vehicles_connected_lanes or road.objects or installed:
        return

    step = road.step
    frame = [0]  # road.step calls so far: positions change only there
    projected: dict[tuple[Any, int], Any] = {}  # this frame's positions and per-lane projections

    def counted_step(dt: float) -> None:
        step(dt)
        frame[0] += 1
        projected.clear()

    def project(lane: Any, n: int) -> list[tuple[float, int]]:
        """The vehicles on ``lane``: (longitudinal coordinate, index in road order), road order."""
        key = (id(lane), n)  # the road's lanes live as long as the road
        if key not in projected:
            if ("positions", n) not in projected:
                projected["positions", n] = np.array([v.position for v in road.vehicles])
            delta = projected["positions", n] - lane.start  # (N, 2), road order
            s_v = delta @ lane.direction  # (N,)
            on = (np.abs(delta @ lane.direction_lateral) <= lane.width / 2 + 1) & (
                (s_v >= -lane.VEHICLE_LENGTH) & (s_v < lane.length + lane.VEHICLE_LENGTH)
            )
            # plain floats (exact copies of the float64s): a query then compares a few numbers
            # in Python instead of paying numpy's dispatch on (N,) arrays
            projected[key] = [(float(s_v[i]), int(i)) for i in np.flatnonzero(on)]
        return projected[key]

    def neighbour_vehicles(vehicle: Any, lane_index: Any = None) -> tuple[Any, Any]:
        lane_index = lane_index or vehicle.lane_index
        if not lane_index:
            return None, None
        lane = road.network.get_lane(lane_index)
        vehicles = road.vehicles
        if type(lane) is not StraightLane or road.objects or len(vehicles) < 2:
            return original(vehicle, lane_index)
        on_lane = project(lane, len(vehicles))
        # the querying vehicle's own coordinate as highway-env computes it (one np.dot; the
        # lane's float local_coordinates computes the same where it is installed)
        local = lane.local_coordinates
        if hasattr(local, "frame"):
            s = local(vehicle.position)[0]
        else:
            s = float(np.dot(vehicle.position - lane.start, lane.direction))
        front = rear = None
        s_front, s_rear = np.inf, -np.inf
        for s_i, i in on_lane:  # road order; identity, not equality (``vehicles.index`` compares)
            other = vehicles[i]
            if other is vehicle:
                continue
            if s_i >= s:
                if s_i <= s_front and s_i != np.inf:  # <=: the last of equals, as highway-env
                    s_front, front = s_i, other
            elif s_i < s and s_i > s_rear:  # >: the first of equals (a NaN s: neither)
                s_rear, rear = s_i, other
        return front, rear

    road.step = counted_step
    road.neighbour_vehicles = neighbour_vehicles


# --- scalar clip --------------------------------------------------------------------------------
_REAL = (float, int, np.float64)


def _clip(x: Any, low: Any, high: Any) -> Any:
    """``np.clip`` for a float between two plain bounds, without numpy's dispatch; anything
    else (arrays, integers, other dtypes) goes to ``np.clip``."""
    if (type(x) is float or type(x) is np.float64) and type(low) in _REAL and type(high) in _REAL:
        # NaN compares false both ways and comes back as NaN, as from np.clip
        return np.float64(low if x < low else high if x > high else x)
    return np.clip(x, low, high)


class _NumpyWithScalarClip:
    """The numpy module as highway-env's controllers see it, with ``clip`` replaced."""

    clip = staticmethod(_clip)

    def __getattr__(self, name: str) -> Any:
        value = getattr(np, name)
        setattr(self, name, value)  # found in the instance from now on
        return value


_CLONES: dict[Any, types.FunctionType] = {}


def _clone(function: types.FunctionType) -> types.FunctionType:
    """``function`` with its module's globals, except ``np``."""
    if function not in _CLONES:
        module_globals = dict(function.__globals__)
        module_globals["np"] = _NumpyWithScalarClip()
        clone = types.FunctionType(
            function.__code__,
            module_globals,
            function.__name__,
            function.__defaults__,
            function.__closure__,
        )
        clone.__kwdefaults__ = function.__kwdefaults__
        _CLONES[function] = clone
    return _CLONES[function]


_METHODS = ("act", "acceleration", "steering_control")


def _scalar_clip(vehicle: Any) -> None:
    """Bind clones of the vehicle's own methods to it (only this vehicle: instance attributes)."""
    for name in _METHODS:
        function = getattr(type(vehicle), name, None)
        if isinstance(function, types.FunctionType) and function.__module__.startswith(
            "highway_env."
        ):
            setattr(vehicle, name, types.MethodType(_clone(function), vehicle))


# --- the frame in Python floats ------------------------------------------------------------------
# highway-env computes a frame with numpy on 2-vectors and single numbers: each np.cos, np.dot
# or small array costs ~0.5-2 us of dispatch for a few nanoseconds of arithmetic. Below, the
# same operations on the same operands in Python floats: +, -, *, / and comparisons are IEEE
# double either way; np.sqrt is exactly rounded; np.power(x, 2) is numpy's x * x; np.dot of two
# 2-vectors is BLAS's sum from 0.0, plus numpy's own sum from 0.0 (``_dot2``); np.cos, np.sin,
# np.tan, np.arctan, np.arcsin and np.power(x, DELTA) are the C library's functions, as math's
# are, where numpy has no SIMD loop of its own for float64 (no AVX512_SKX / SVML). That last
# part and the absence of fused multiply-adds in BLAS's dot depend on the build and the CPU, so
# ``_floats_match_numpy`` checks them once per process on values where a difference would show,
# and the frame is installed only where every check agrees.

_SHAPE2 = (2,)


def _dot2(a0: float, a1: float, b0: float, b1: float) -> float:
    """``np.dot`` of (a0, a1) and (b0, b1): ``0.0 + ((0.0 + a0 * b0) + a1 * b1)``."""
    return 0.0 + ((0.0 + a0 * b0) + a1 * b1)


def _wrap_to_pi(x: float) -> float:
    """highway-env's ``utils.wrap_to_pi`` (numpy's float ``%`` is Python's: fmod, then the
    divisor's sign)."""
    return ((x + math.pi) % (2 * math.pi)) - math.pi


def _not_zero(x: float, eps: float = 1e-2) -> float:
    """highway-env's ``utils.not_zero``."""
    if abs(x) > eps:
        return x
    elif x >= 0:
        return eps
    else:
        return -eps


@functools.cache
def _floats_match_numpy() -> bool:
    """Do the float versions give numpy's numbers in this process (build, BLAS, CPU)?"""
    from highway_env.utils import wrap_to_pi

    rng = np.random.default_rng(20261220)
    values = [
        *rng.uniform(-4.0, 4.0, 400).tolist(),
        *rng.normal(0.0, 0.05, 200).tolist(),
        *rng.uniform(-1e-3, 1e-3, 100).tolist(),
        *(0.0, -0.0, 1.0, -1.0, 0.5, math.pi / 4),
    ]
    for x in values:
        x64 = np.float64(x)
        if (
            float(np.cos(x)) != math.cos(x)
            or float(np.sin(x64)) != math.sin(x)
            or float(np.tan(x)) != math.tan(x)
            or float(np.arctan(x64)) != math.atan(x)
            or float(np.arcsin(max(-1.0, min(1.0, x)))) != math.asin(max(-1.0, min(1.0, x)))
            or float(np.power(abs(x), 4.0)) != abs(x) ** 4.0
            or float(np.power(abs(x), 3.7)) != abs(x) ** 3.7
            or float(np.power(x64, 2)) != x * x
            or float(wrap_to_pi(x64 * 3.0)) != _wrap_to_pi(x * 3.0)
            or float(np.linalg.norm(np.array([x, 3.0 * x + 1.0])))
            != math.sqrt(_dot2(x, 3.0 * x + 1.0, x, 3.0 * x + 1.0))
        ):
            return False
    pairs = rng.normal(0.0, 20.0, (300, 4)).tolist()
    pairs += [
        [0.0, -0.0, 1.0, 0.0],
        [-0.0, -0.0, 1.0, 1.0],
        [-0.0, 0.0, -1.0, 0.0],
        [3.0, 0.0, 0.0, 1.0],
    ]
    for a0, a1, b0, b1 in pairs:
        found = float(np.dot(np.array([a0, a1]), np.array([b0, b1])))
        if found != _dot2(a0, a1, b0, b1) or math.copysign(1.0, found) != math.copysign(
            1.0, _dot2(a0, a1, b0, b1)
        ):
            return False
    return True


_Frame = tuple[Any, float, float, float, float, float, float]
"""A straight lane and its floats: (lane, start x, y, direction x, y, lateral direction x, y)."""


def _float_lane_coordinates(network: Any) -> dict[int, _Frame]:
    """Each plain straight lane of this network computes ``local_coordinates`` in floats; the
    lanes' floats by ``id(lane)`` (a start of ints: the doubles numpy's subtraction makes)."""
    from highway_env.road.lane import StraightLane

    frames: dict[int, _Frame] = {}
    for ends in network.graph.values():
        for lanes in ends.values():
            for lane in lanes:
                own = vars(lane)
                if type(lane) is not StraightLane or "heading_at" in own:
                    continue
                installed = getattr(own.get("local_coordinates"), "frame", None)
                if installed is not None:  # a network kept across resets: installed once
                    frames[id(lane)] = installed
                elif "local_coordinates" not in own:
                    (s0, s1), (u0, u1) = lane.start.tolist(), lane.direction.tolist()
                    l0, l1 = lane.direction_lateral.tolist()
                    frame = (lane, float(s0), float(s1), float(u0), float(u1), float(l0), float(l1))
                    frames[id(lane)] = frame
                    lane.local_coordinates = _float_local_coordinates(lane.local_coordinates, frame)
    return frames


def _float_frame(road: Any, frames: dict[int, _Frame]) -> None:
    """Install the float versions on this road's plain vehicles."""
    from highway_env.vehicle.behavior import IDMVehicle
    from highway_env.vehicle.controller import ControlledVehicle
    from highway_env.vehicle.kinematics import Vehicle
    from highway_env.vehicle.objects import RoadObject

    network = road.network
    slow_acceleration = _clone(IDMVehicle.acceleration)  # what _scalar_clip binds
    slow_steering = _clone(ControlledVehicle.steering_control)

    def plain(vehicle: Any) -> bool:
        """A highway-env Vehicle read as one: its velocity, direction, lane distance."""
        kind = type(vehicle)
        return (
            isinstance(vehicle, Vehicle)
            and kind.velocity is Vehicle.velocity
            and kind.direction is RoadObject.direction
            and kind.lane_distance_to is RoadObject.lane_distance_to
        )

    plain_types: dict[type, bool] = {}

    def lane_s(lane: Any, position: Any) -> float:
        """``lane.local_coordinates(position)[0]``."""
        frame = frames.get(id(lane))
        if frame is None or frame[0] is not lane or type(position) is not np.ndarray:
            return lane.local_coordinates(position)[0]
        p0, p1 = position.tolist()
        return _dot2(p0 - frame[1], p1 - frame[2], frame[3], frame[4])

    def acceleration(
        self: Any, ego_vehicle: Any, front_vehicle: Any = None, rear_vehicle: Any = None
    ) -> Any:
        """``IDMVehicle.acceleration`` (and ``desired_gap``, projected) in floats."""
        if not ego_vehicle:
            return 0
        kind = type(ego_vehicle)
        known = plain_types.get(kind)
        if known is None:
            known = plain_types[kind] = plain(ego_vehicle)
        if not known:  # (not a Vehicle at all: highway-env's answer, 0)
            return slow_acceleration(self, ego_vehicle, front_vehicle, rear_vehicle)
        if front_vehicle is not None:
            kind = type(front_vehicle)
            known = plain_types.get(kind)
            if known is None:
                known = plain_types[kind] = plain(front_vehicle)
            if not known:
                return slow_acceleration(self, ego_vehicle, front_vehicle, rear_vehicle)
        ego_target_speed = getattr(ego_vehicle, "target_speed", 0)
        lane = ego_vehicle.lane
        if lane and lane.speed_limit is not None:
            limit = lane.speed_limit
            if type(ego_target_speed) is float and type(limit) in _REAL:  # np.clip, as _clip
                ego_target_speed = (
                    0
                    if ego_target_speed < 0
                    else limit
                    if ego_target_speed > limit
                    else ego_target_speed
                )
            else:
                ego_target_speed = _clip(ego_target_speed, 0, limit)
        delta = self.DELTA
        ratio = max(ego_vehicle.speed, 0) / abs(_not_zero(ego_target_speed))
        if type(delta) is not float or not 3.0 < delta < 5.0 or not ratio < 1e30:
            power = np.power(ratio, delta)  # (the exponents _floats_match_numpy checked)
        else:
            power = float(ratio) ** delta
        acceleration = self.COMFORT_ACC_MAX * (1 - power)
        if front_vehicle:
            # ego_vehicle.lane_distance_to(front_vehicle)
            d = lane_s(lane, front_vehicle.position) - lane_s(lane, ego_vehicle.position)
            # self.desired_gap(ego_vehicle, front_vehicle)
            ab = -self.COMFORT_ACC_MAX * self.COMFORT_ACC_MIN
            speed, heading = ego_vehicle.speed, ego_vehicle.heading
            c, s = math.cos(heading), math.sin(heading)
            front_speed, front_heading = front_vehicle.speed, front_vehicle.heading
            dv = _dot2(
                speed * c - front_speed * math.cos(front_heading),
                speed * s - front_speed * math.sin(front_heading),
                c,
                s,
            )
            d_star = (
                self.DISTANCE_WANTED + speed * self.TIME_WANTED + speed * dv / (2 * math.sqrt(ab))
            )
            ratio = d_star / _not_zero(d)
            acceleration -= self.COMFORT_ACC_MAX * (ratio * ratio)
        return acceleration

    def steering_control(self: Any, target_lane_index: Any) -> float:
        """``ControlledVehicle.steering_control`` in floats."""
        target_lane = network.get_lane(target_lane_index)
        frame = frames.get(id(target_lane))
        position = self.position
        if frame is None or frame[0] is not target_lane or type(position) is not np.ndarray:
            return slow_steering(self, target_lane_index)
        p0, p1 = position.tolist()
        d0, d1 = p0 - frame[1], p1 - frame[2]
        lateral = _dot2(d0, d1, frame[5], frame[6])
        speed = self.speed
        lane_future_heading = target_lane.heading  # StraightLane.heading_at
        lateral_speed_command = -self.KP_LATERAL * lateral
        x = lateral_speed_command / _not_zero(speed)
        heading_command = math.asin(-1 if x < -1 else 1 if x > 1 else x)
        quarter = math.pi / 4
        heading_ref = lane_future_heading + (
            -quarter
            if heading_command < -quarter
            else quarter
            if heading_command > quarter
            else heading_command
        )
        heading_rate_command = self.KP_HEADING * _wrap_to_pi(heading_ref - self.heading)
        x = self.LENGTH / 2 / _not_zero(speed) * heading_rate_command
        slip_angle = math.asin(-1 if x < -1 else 1 if x > 1 else x)
        steering_angle = math.atan(2 * math.tan(slip_angle))
        high = self.MAX_STEERING_ANGLE
        low = -high
        return float(
            low if steering_angle < low else high if steering_angle > high else steering_angle
        )

    def step(self: Any, dt: float) -> None:
        """``Vehicle.step`` (after ``IDMVehicle.step``'s timer, for an IDM vehicle) in floats."""
        position = self.position
        if type(position) is not np.ndarray or position.shape != _SHAPE2:
            return type(self).step(self, dt)
        if type(self).step is IDMVehicle.step:
            self.timer += dt
        action = self.action  # Vehicle.clip_actions
        if self.crashed:
            action["steering"] = 0
            action["acceleration"] = -1.0 * self.speed
        action["steering"] = float(action["steering"])
        action["acceleration"] = float(action["acceleration"])
        if self.speed > self.MAX_SPEED:
            action["acceleration"] = min(
                action["acceleration"], 1.0 * (self.MAX_SPEED - self.speed)
            )
        elif self.speed < self.MIN_SPEED:
            action["acceleration"] = max(
                action["acceleration"], 1.0 * (self.MIN_SPEED - self.speed)
            )
        delta_f = action["steering"]
        beta = math.atan(1 / 2 * math.tan(delta_f))
        speed = self.speed
        heading = self.heading + beta
        p0, p1 = position.tolist()
        position[0] = p0 + speed * math.cos(heading) * dt  # self.position += v * dt
        position[1] = p1 + speed * math.sin(heading) * dt
        if self.impact is not None:
            self.position += self.impact
            self.crashed = True
            self.impact = None
        self.heading += speed * math.sin(beta) / (self.LENGTH / 2) * dt
        self.speed += action["acceleration"] * dt
        self.on_state_update()

    def idm_act(self: Any, action: Any = None) -> None:
        """``IDMVehicle.act`` with its clips in floats (the callees are this frame's)."""
        if self.crashed:
            return
        action = {}
        target_lane = network.get_lane(self.target_lane_index)  # follow_road, when it acts
        frame = frames.get(id(target_lane))
        position = self.position
        if frame is None or frame[0] is not target_lane or type(position) is not np.ndarray:
            self.follow_road()
        else:
            p0, p1 = position.tolist()
            s = _dot2(p0 - frame[1], p1 - frame[2], frame[3], frame[4])  # after_end
            if s > target_lane.length - target_lane.VEHICLE_LENGTH / 2:
                self.follow_road()
        if self.enable_lane_change:
            self.change_lane_policy()
        steering = self.steering_control(self.target_lane_index)
        high = self.MAX_STEERING_ANGLE
        action["steering"] = -high if steering < -high else high if steering > high else steering
        front_vehicle, rear_vehicle = self.road.neighbour_vehicles(self, self.lane_index)
        acceleration = self.acceleration(
            ego_vehicle=self, front_vehicle=front_vehicle, rear_vehicle=rear_vehicle
        )
        if self.lane_index != self.target_lane_index:
            front_vehicle, rear_vehicle = self.road.neighbour_vehicles(self, self.target_lane_index)
            target_idm_acceleration = self.acceleration(
                ego_vehicle=self, front_vehicle=front_vehicle, rear_vehicle=rear_vehicle
            )
            acceleration = min(acceleration, target_idm_acceleration)
        high = self.ACC_MAX
        if type(acceleration) is float and type(high) in _REAL:
            acceleration = (
                -high if acceleration < -high else high if acceleration > high else acceleration
            )
        else:
            acceleration = _clip(acceleration, -high, high)
        action["acceleration"] = acceleration
        self.action = action  # Vehicle.act

    for vehicle in road.vehicles:
        kind = type(vehicle)
        if not plain(vehicle) or vehicle.road is not road:
            continue
        if (
            getattr(kind, "acceleration", None) is IDMVehicle.acceleration
            and getattr(kind, "desired_gap", None) is IDMVehicle.desired_gap
        ):
            vehicle.acceleration = types.MethodType(acceleration, vehicle)
        if kind.act is IDMVehicle.act and kind.follow_road is ControlledVehicle.follow_road:
            vehicle.act = types.MethodType(idm_act, vehicle)
        if getattr(kind, "steering_control", None) is ControlledVehicle.steering_control:
            vehicle.steering_control = types.MethodType(steering_control, vehicle)
        if (
            kind.step in (IDMVehicle.step, Vehicle.step)
            and kind.clip_actions is Vehicle.clip_actions
        ):
            vehicle.step = types.MethodType(step, vehicle)


def _float_local_coordinates(slow: Any, frame: _Frame) -> Any:
    """``StraightLane.local_coordinates`` in floats (``slow``: highway-env's, for anything but a
    numpy float64 2-vector)."""
    _lane, s0, s1, u0, u1, l0, l1 = frame

    def local_coordinates(position: Any) -> tuple[float, float]:
        if type(position) is not np.ndarray or position.dtype is not _FLOAT64:
            return slow(position)
        if position.shape != _SHAPE2:
            return slow(position)
        p0, p1 = position.tolist()
        d0, d1 = p0 - s0, p1 - s1
        return 0.0 + ((0.0 + d0 * u0) + d1 * u1), 0.0 + ((0.0 + d0 * l0) + d1 * l1)

    local_coordinates.frame = frame  # type: ignore[attr-defined]
    return local_coordinates


def _prefilter_collisions(road: Any) -> None:
    """Give this road a ``step`` that calls ``handle_collisions`` only for the pairs where it can
    do something: highway-env's own early returns (neither checks collisions, one is not
    collidable) and ``_is_colliding``'s spherical pre-check (the centres further apart than the
    half diagonals and the checking vehicle's travel in ``dt``) are evaluated here first, with
    the same numbers (the norm as ``np.linalg.norm``: sqrt of numpy's dot); a pair that passes
    them is handed to highway-env, which checks it again and exactly."""
    from highway_env.road.road import Road
    from highway_env.vehicle.objects import RoadObject

    if "step" in vars(road) or type(road).step is not Road.step:
        return
    slow_step = road.step

    def step(dt: float) -> None:
        vehicles = road.vehicles
        if road.objects or any(
            type(v).handle_collisions is not RoadObject.handle_collisions
            or type(v)._is_colliding is not RoadObject._is_colliding
            or type(v.position) is not np.ndarray
            for v in vehicles
        ):
            return slow_step(dt)
        for vehicle in vehicles:
            vehicle.step(dt)
        checking = [j for j, v in enumerate(vehicles) if v.check_collisions]
        count = len(vehicles)
        for i, vehicle in enumerate(vehicles):
            # highway-env's pairs (i, j > i) in its order, less those where neither checks
            later = (
                range(i + 1, count) if vehicle.check_collisions else [j for j in checking if j > i]
            )
            for j in later:
                other = vehicles[j]
                if other is vehicle or not (vehicle.collidable and other.collidable):
                    continue
                (x, y), (x_other, y_other) = vehicle.position.tolist(), other.position.tolist()
                dx, dy = x_other - x, y_other - y
                if (
                    math.sqrt(_dot2(dx, dy, dx, dy))
                    > (vehicle.diagonal + other.diagonal) / 2 + vehicle.speed * dt
                ):
                    continue  # _is_colliding: (False, False, zeros): nothing happens
                vehicle.handle_collisions(other, dt)
        return None

    road.step = step
