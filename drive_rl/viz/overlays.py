"""What a recording adds to the plain world so that one picture says what happened.

- ``world/markings/edges`` (static): the road's edges, solid; ``world/markings/lane_lines``
  (static): the lines between lanes, dashed (``viz/markings.py``). The top-down view draws these
  instead of ``world/road``'s plain lane outlines.
- ``world/ego_lane``: per state, the ego's lane shaded (a strip as wide as the lane).
- ``world/velocities``: per state, an arrow per other vehicle (``ARROW_S`` seconds of travel)
  labelled ``<id> <speed> m/s``; ``world/ego/velocity`` the ego's own, in its frame.
- ``agent/maneuvers``: per decision, one bar per maneuver labelled with its name and value,
  the picked one highlighted, the masked ones grey (from ``agent/q_values`` or ``agent/probs``).
- ``agent/step``: per decision, a text panel: the maneuver picked and carried out, the reward
  and its terms, speed and time to collision, infractions and the outcome.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np
import rerun as rr

from drive_rl.types import Maneuver
from drive_rl.viz.markings import dash_starts, lane_markings, nearest_lanes

if TYPE_CHECKING:
    from drive_rl.viz.episode import EpisodeBuffer

MARKINGS_MARGIN_M = 150.0
"""Lane lines are drawn this far around where the ego went [m]."""
ARROW_S = 1.0
"""A velocity arrow is as long as this many seconds of travel [s]."""
EDGE_COLOR = (235, 235, 235)
LANE_LINE_COLOR = (200, 200, 200)
EGO_LANE_COLOR = (45, 60, 95)
ARROW_COLOR = (250, 250, 250)
PICKED_COLOR = (255, 200, 0)
OPEN_COLOR = (90, 150, 230)
MASKED_COLOR = (85, 85, 85)
BAR_SPACING = 3.0  # bar to bar, in the bar view's units: room for the names under them
BAR_WIDTH = 2.7
BAR_HEIGHT = 5.0  # the tallest bar


def bar_heights(values: np.ndarray) -> np.ndarray:
    """(B,) heights in [0.05, 1] x BAR_HEIGHT: probabilities as they are, Q-values scaled
    from the lowest to the highest so their order reads at a glance."""
    values = np.asarray(values, dtype=float)
    if values.min() >= 0.0 and values.max() <= 1.0 + 1e-9:
        unit = values
    else:
        span = values.max() - values.min()
        unit = (values - values.min()) / span if span > 0 else np.ones_like(values)
    return BAR_HEIGHT * np.maximum(unit, 0.05)


def _decision_name(buffer: EpisodeBuffer) -> str:
    return next((n for n in ("q_values", "probs") if n in buffer.extras), "").replace("_", "-")


def _decision_values(buffer: EpisodeBuffer) -> list[np.ndarray] | None:
    """The policy's Q-values or probabilities per decision, where it gave them every step."""
    for name in ("q_values", "probs"):
        rows = buffer.extras.get(name, [])
        if rows and len(rows) == buffer.steps:
            return rows
    return None


def step_text(buffer: EpisodeBuffer, k: int) -> str:
    """The text panel of decision ``k`` (0-based): markdown."""
    picked, done = buffer.picks[k], buffer.maneuver[k + 1]
    carried = Maneuver(done).name
    lines = [f"**step {k + 1}** · t = {buffer.time_s[k + 1]:.1f} s", ""]
    if picked != done:
        lines.append(f"maneuver: **{carried}** (picked {Maneuver(picked).name}, replaced)")
    else:
        lines.append(f"maneuver: **{carried}**")
    terms = ", ".join(f"{name} {values[k]:+.2f}" for name, values in buffer.terms.items())
    lines.append(f"reward: **{buffer.reward[k]:+.3f}** ({terms})" if terms else "")
    ttc = buffer.ttc_s[k + 1]
    ttc_text = f"{ttc:.1f} s" if np.isfinite(ttc) else "none closing in"
    lines.append(f"speed {buffer.speed_mps[k + 1]:.1f} m/s · time to collision {ttc_text}")
    values = _decision_values(buffer)
    if values is not None:
        mask = buffer.masks[k] if k < len(buffer.masks) else np.ones(len(values[k]), bool)
        cells = []
        for b, value in enumerate(values[k]):
            cell = f"{Maneuver(b).name} {value:.2f}"
            cells.append(
                f"**{cell} (picked)**" if b == picked else cell if mask[b] else f"~~{cell}~~"
            )
        lines.append(f"{_decision_name(buffer)}: " + " · ".join(cells))
    lines.append(f"outcome: {buffer.events[k] or 'driving on'}")
    return "\n\n".join(line for line in lines if line)


def send_annotations(
    rec: rr.RecordingStream, buffer: EpisodeBuffer, state_index: list, decision_index: list
) -> None:
    """Log the entities of the module docstring for a finished episode, as columns."""
    edges, dashes = lane_markings(buffer.road)
    n_states = len(buffer.time_s)
    ego = np.asarray(buffer.ego, dtype=float).reshape(n_states, 5)
    if dashes:  # only where this episode went (highway-env's road is 10 km long)
        low, high = (
            ego[:, :2].min(axis=0) - MARKINGS_MARGIN_M,
            ego[:, :2].max(axis=0) + MARKINGS_MARGIN_M,
        )
        starts = dash_starts(buffer.road)  # (K, 2)
        inside = np.all((starts >= low) & (starts <= high), axis=1)  # (K,)
        dashes = [dashes[k] for k in np.flatnonzero(inside)]
    if edges:
        rec.log(
            "world/markings/edges",
            rr.LineStrips3D(
                [np.c_[e, np.full(len(e), 0.02)] for e in edges], colors=[EDGE_COLOR], radii=[0.15]
            ),
            static=True,
        )
    if dashes:
        rec.log(
            "world/markings/lane_lines",
            rr.LineStrips3D(
                [np.c_[d, np.full(len(d), 0.02)] for d in dashes],
                colors=[LANE_LINE_COLOR],
                radii=[0.1],
            ),
            static=True,
        )
    lanes = nearest_lanes(ego[:, :2], buffer.road)
    if buffer.road.lanes and min(lanes) >= 0:
        strips = [
            np.c_[
                np.asarray(buffer.road.lanes[i].points_m),
                np.full(len(buffer.road.lanes[i].points_m), -0.05),
            ]
            for i in lanes
        ]
        rec.send_columns(
            "world/ego_lane",
            indexes=state_index,
            columns=rr.LineStrips3D.columns(
                strips=strips, radii=[buffer.road.lanes[i].width_m / 2.0 for i in lanes]
            ),
        )
        rec.log("world/ego_lane", rr.LineStrips3D.from_fields(colors=[EGO_LANE_COLOR]), static=True)
    rec.send_columns(
        "world/ego/velocity",
        indexes=state_index,
        columns=rr.Arrows3D.columns(
            origins=np.tile([0.0, 0.0, 1.6], (n_states, 1)),
            vectors=np.c_[np.asarray(buffer.speed_mps) * ARROW_S, np.zeros((n_states, 2))],
            labels=[f"ego {v:.1f} m/s" for v in buffer.speed_mps],
        ),
    )
    rec.log(
        "world/ego/velocity",
        rr.Arrows3D.from_fields(colors=[PICKED_COLOR], radii=[0.2], show_labels=True),
        static=True,
    )
    counts = np.asarray(buffer.vehicle_counts)
    if counts.sum() > 0:
        others = np.array([v[1:4] for v in buffer.vehicles], dtype=float)  # (M, 3) x, y, heading
        speeds = np.asarray(buffer.vehicle_speeds, dtype=float)  # (M,)
        vectors = np.c_[speeds * np.cos(others[:, 2]), speeds * np.sin(others[:, 2])] * ARROW_S
        rec.send_columns(
            "world/velocities",
            indexes=state_index,
            columns=rr.Arrows3D.columns(
                origins=np.c_[others[:, :2], np.full(len(others), 1.6)],
                vectors=np.c_[vectors, np.zeros(len(others))],
                labels=[
                    f"{v[0]} {s:.1f} m/s" for v, s in zip(buffer.vehicles, speeds, strict=True)
                ],
            ).partition(counts),
        )
        rec.log(
            "world/velocities",
            rr.Arrows3D.from_fields(colors=[ARROW_COLOR], radii=[0.15], show_labels=True),
            static=True,
        )
    if buffer.steps == 0:
        return
    rec.send_columns(
        "agent/step",
        indexes=decision_index,
        columns=rr.TextDocument.columns(
            text=[step_text(buffer, k) for k in range(buffer.steps)],
            media_type=["text/markdown"] * buffer.steps,
        ),
    )
    values = _decision_values(buffer)
    if values is None:
        return
    names = [m.name for m in Maneuver]
    centres, half_sizes, colours, labels = [], [], [], []
    for k, row in enumerate(values):
        heights = bar_heights(row)
        mask = buffer.masks[k] if k < len(buffer.masks) else np.ones(len(row), bool)
        for b, (height, value) in enumerate(zip(heights, row, strict=True)):
            centres.append((b * BAR_SPACING, -height / 2.0))  # 2D views point y down: bars grow up
            half_sizes.append((BAR_WIDTH / 2.0, height / 2.0))
            picked = b == buffer.picks[k]
            colours.append(PICKED_COLOR if picked else OPEN_COLOR if mask[b] else MASKED_COLOR)
            state = " (picked)" if picked else "" if mask[b] else " (masked)"
            labels.append(f"{names[b]} {value:.2f}{state}")
    rec.send_columns(
        "agent/maneuvers",
        indexes=decision_index,
        columns=rr.Boxes2D.columns(
            centers=centres, half_sizes=half_sizes, colors=colours, labels=labels
        ).partition(np.full(buffer.steps, len(names))),
    )
    rec.log("agent/maneuvers", rr.Boxes2D.from_fields(show_labels=True, radii=[0.03]), static=True)
    # the names again under the bars: a 2D view shows point labels at any zoom
    under = [(b * BAR_SPACING, 0.6) for b in range(len(names))]
    rec.log(
        "agent/maneuvers/names",
        rr.Points2D(under, radii=[0.01], labels=names, show_labels=True),
        static=True,
    )
