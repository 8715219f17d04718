"""Road markings and the ego's lane for the top-down view: pure geometry of ``RoadGeometry``.

A lane edge that another lane shares (within ``SHARED_EDGE_M``) is a lane line, drawn dashed
(``DASH_M`` painted, ``GAP_M`` empty: German motorway markings are 6 m / 12 m); one that no
other lane shares is the road's edge, drawn solid.
"""

from __future__ import annotations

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
    rel = points[:, None, :] - starts[None, :, :]  # (P, S, 2)
    t = np.clip((rel * d[None]).sum(axis=2) / length2[None], 0.0, 1.0)
    gap = np.linalg.norm(rel - t[..., None] * d[None], axis=2)  # (P, S)
    out = np.full((len(points), len(lanes)), np.inf)
    for i in range(len(lanes)):
        out[:, i] = gap[:, owner == i].min(axis=1)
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


def lane_markings(road: RoadGeometry) -> tuple[list[np.ndarray], list[np.ndarray]]:
    """(solid road edges, dashed lane-line pieces), each a list of (N, 2) polylines."""
    # SUMO's internal lanes (ids ":...") cross inside junctions: a junction has no markings
    lanes = [lane for lane in road.lanes if len(lane.points_m) >= 2 and lane.lane_id[:1] != ":"]
    if not lanes:
        return [], []
    solid: list[np.ndarray] = []
    dashed: list[np.ndarray] = []
    drawn: list[np.ndarray] = []  # shared edges already drawn (each is both lanes' edge)
    for i, lane in enumerate(lanes):
        for edge in _edges(lane):
            probe = _along(edge, (0.1, 0.5, 0.9))  # (3, 2)
            reach = distances_to_lanes(probe, lanes)  # (3, L)
            widths = np.array([other.width_m for other in lanes]) / 2.0 + SHARED_EDGE_M
            reach[:, i] = np.inf
            shared = bool(np.all((reach <= widths[None]).any(axis=1)))
            if not shared:
                solid.append(edge)
                continue
            mid = probe[1]
            if any(np.min(np.linalg.norm(d - mid, axis=1)) < SHARED_EDGE_M for d in drawn):
                continue
            drawn.append(edge)
            dashed.extend(_dashes(edge))
    return solid, dashed


def nearest_lanes(positions: np.ndarray, road: RoadGeometry) -> list[int]:
    """For each (x, y): the index in ``road.lanes`` of the lane whose centre line is nearest."""
    lanes = list(road.lanes)
    usable = [i for i, lane in enumerate(lanes) if len(lane.points_m) >= 2]
    if not usable or not len(positions):
        return [-1] * len(positions)
    gaps = distances_to_lanes(np.asarray(positions, dtype=float), [lanes[i] for i in usable])
    return [usable[int(k)] for k in gaps.argmin(axis=1)]
