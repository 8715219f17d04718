"""Road markings and the ego's lane for the top-down view: pure geometry of ``RoadGeometry``.

A lane edge that another lane shares (within ``SHARED_EDGE_M``) is a lane line, drawn dashed
(``DASH_M`` painted, ``GAP_M`` empty: German motorway markings are 6 m / 12 m); one that no
other lane shares is the road's edge, drawn solid.
"""

from __future__ import annotations

import functools

import numpy as np

from drive_rl.types import Lane, RoadGeometry

SHARED_EDGE_M = 0.6
"""An edge this close to another lane's area is shared: a lane line [m]."""
DASH_M = 6.0
GAP_M = 12.0


def _edges(lane: Lane) -> list[np.ndarray]:
    """The lane's two edges as (N, 2) polylines."""
    centre = np.asarray(lane.points_m, dtype=float)
    tangent = np.gradient(centre, axis=0)
    norms = np.linalg.norm(tangent, axis=1, keepdims=True)
    normal = np.c_[-tangent[:, 1], tangent[:, 0]] / np.where(norms > 0, norms, 1.0)
    return [centre + side * lane.width_m * normal for side in (0.5, -0.5)]


def _segments(lanes: list[Lane]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Every centre-line segment: starts (S, 2), ends (S, 2), the lane each belongs to (S,)."""
    starts, ends, owner = [], [], []
    for i, lane in enumerate(lanes):
        points = np.asarray(lane.points_m, dtype=float)
        starts.append(points[:-1])
        ends.append(points[1:])
        owner.append(np.full(len(points) - 1, i))
    return np.concatenate(starts), np.concatenate(ends), np.concatenate(owner)


def distances_to_lanes(points: np.ndarray, lanes: list[Lane]) -> np.ndarray:
    """(P, L): each point's distance to each lane's centre line [m]."""
    starts, ends, owner = _segments(lanes)
    d = ends - starts  # (S, 2)
    length2 = np.maximum((d**2).sum(axis=1), 1e-12)
    out = np.empty((len(points), len(lanes)))
    first = np.searchsorted(owner, np.arange(len(lanes)))  # segments are grouped by lane
    for lo in range(0, len(points), 256):  # (256, S) at a time: bounded memory
        chunk = points[lo : lo + 256]
        rel = chunk[:, None, :] - starts[None, :, :]  # (p, S, 2)
        t = np.clip((rel * d[None]).sum(axis=2) / length2[None], 0.0, 1.0)
        gap = np.linalg.norm(rel - t[..., None] * d[None], axis=2)  # (p, S)
        out[lo : lo + 256] = np.minimum.reduceat(gap, first, axis=1)
    return out


def _along(line: np.ndarray, fractions: tuple[float, ...]) -> np.ndarray:
    """Points at these fractions of a polyline's length."""
    along = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(line, axis=0), axis=1))])
    at = np.asarray(fractions) * along[-1]
    return np.c_[np.interp(at, along, line[:, 0]), np.interp(at, along, line[:, 1])]


def _dashes(line: np.ndarray) -> list[np.ndarray]:
    """A polyline cut into DASH_M pieces every DASH_M + GAP_M of its length."""
    step = np.linalg.norm(np.diff(line, axis=0), axis=1)
    along = np.concatenate([[0.0], np.cumsum(step)])
    out = []
    for start in np.arange(0.0, along[-1], DASH_M + GAP_M):
        stop = min(start + DASH_M, along[-1])
        inside = along[(along > start) & (along < stop)]
        at = np.concatenate([[start], inside, [stop]])
        out.append(np.c_[np.interp(at, along, line[:, 0]), np.interp(at, along, line[:, 1])])
    return out


@functools.lru_cache(maxsize=8)
def lane_markings(road: RoadGeometry) -> tuple[list[np.ndarray], list[np.ndarray]]:
    """(solid road edges, dashed lane-line pieces), each a list of (N, 2) polylines; cached per
    road (a recorder writes many episodes of one road)."""
    # SUMO's internal lanes (ids ":...") cross inside junctions: a junction has no markings
    lanes = [lane for lane in road.lanes if len(lane.points_m) >= 2 and lane.lane_id[:1] != ":"]
    if not lanes:
        return [], []
    edges = [(i, edge) for i, lane in enumerate(lanes) for edge in _edges(lane)]
    probes = np.stack([_along(edge, (0.1, 0.5, 0.9)) for _, edge in edges])  # (E, 3, 2)
    reach = distances_to_lanes(probes.reshape(-1, 2), lanes).reshape(len(edges), 3, len(lanes))
    reach[np.arange(len(edges)), :, [i for i, _ in edges]] = np.inf  # not its own lane
    widths = np.array([lane.width_m for lane in lanes]) / 2.0 + SHARED_EDGE_M  # (L,)
    shared = np.all(np.any(reach <= widths[None, None], axis=2), axis=1)  # (E,)
    solid = [edge for (_, edge), s in zip(edges, shared, strict=True) if not s]
    dashed: list[np.ndarray] = []
    drawn = np.empty((0, 2))  # middles of the shared edges drawn (each is two lanes' edge)
    for (_, edge), is_shared, probe in zip(edges, shared, probes, strict=True):
        if not is_shared:
            continue
        if len(drawn) and np.min(np.linalg.norm(drawn - probe[1], axis=1)) < SHARED_EDGE_M:
            continue
        drawn = np.vstack([drawn, probe[1]])
        dashed.extend(_dashes(edge))
    return solid, dashed


@functools.lru_cache(maxsize=8)
def dash_starts(road: RoadGeometry) -> np.ndarray:
    """The first point of each of ``lane_markings(road)``'s dashes, (K, 2): a recording draws
    the dashes near its episode only, picked in one comparison (highway-env's road has a few
    thousand)."""
    return np.array([dash[0] for dash in lane_markings(road)[1]], dtype=float).reshape(-1, 2)


def nearest_lanes(positions: np.ndarray, road: RoadGeometry) -> list[int]:
    """For each (x, y): the index in ``road.lanes`` of the lane whose centre line is nearest."""
    lanes = list(road.lanes)
    usable = [i for i, lane in enumerate(lanes) if len(lane.points_m) >= 2]
    if not usable or not len(positions):
        return [-1] * len(positions)
    gaps = distances_to_lanes(np.asarray(positions, dtype=float), [lanes[i] for i in usable])
    return [usable[int(k)] for k in gaps.argmin(axis=1)]
