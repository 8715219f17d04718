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

import types
from typing import Any

import numpy as np


def speed_up(road: Any) -> None:
    """Install the speed-ups on this road, its lanes and its vehicles (after every reset)."""
    _vectorise_neighbour_search(road)
    _remember_lane_coordinates(road.network)
    _inline_closest_lane_search(road.network)  # after: it calls the lanes' remembering wrapper
    for vehicle in road.vehicles:
        _scalar_clip(vehicle)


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
        for _from, ends in network.graph.items():
            for _to, row in ends.items():
                for _id, lane in enumerate(row):
                    if type(lane) is not StraightLane:
                        return original(position, heading)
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
        # the querying vehicle's own coordinate as highway-env computes it (one np.dot)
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
