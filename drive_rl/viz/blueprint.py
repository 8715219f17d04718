"""Default Rerun layouts: an episode (top-down view that follows the ego, plots beside it) and a
training run (curves).

The top-down view is a 3D view seen from straight above: ``Boxes3D`` carry a rotation (2D boxes
do not), and ``EyeControls3D.tracking_entity`` makes the eye follow ``world/ego``, whose pose is a
``Transform3D``: the eye sits ``EYE_HEIGHT_M`` straight above the ego wherever the episode starts
and moves with it (checked with screenshots at several steps, ego starting at x = 0 and 500 m).
So the layout does not depend on the episode and is built once per process (``lru_cache``).
"""

from __future__ import annotations

import functools

import rerun.blueprint as rrb

EYE_HEIGHT_M = 55.0
"""Height of the top-down eye above the road [m]: about 85 m of road across the view, the
vehicles' labels still readable."""


@functools.lru_cache(maxsize=4)
def episode_blueprint(decision_extra: str | None) -> rrb.Blueprint:
    """``decision_extra``: ``"q_values"``, ``"probs"`` or None (no bar chart)."""
    top_down = rrb.Spatial3DView(
        origin="world",
        # the lane outlines of world/road give way to the markings (viz/overlays.py)
        contents=["+ $origin/**", "- /world/road"],
        name="top-down (follows the ego)",
        background=(18, 18, 18),
        line_grid=False,  # the road is the picture, not an empty grid around it
        eye_controls=rrb.EyeControls3D(
            position=(0.0, 0.0, EYE_HEIGHT_M),  # relative to the tracked ego
            look_target=(0.0, 0.0, 0.0),
            eye_up=(0.0, 1.0, 0.0),  # +x (driving direction) to the right, +y (left) up
            tracking_entity="world/ego",
        ),
    )
    plots: list[rrb.View] = [
        rrb.TimeSeriesView(origin="reward", name="reward"),
        rrb.TimeSeriesView(origin="ego/speed_mps", name="speed [m/s]"),
        rrb.TimeSeriesView(origin="ego/time_to_collision_s", name="time to collision [s]"),
    ]
    if decision_extra is not None:
        plots.append(
            rrb.Spatial2DView(
                origin="agent/maneuvers",
                name=f"{decision_extra.replace('_', '-')} (picked: yellow, masked: grey)",
            )
        )
    plots.append(rrb.TextDocumentView(origin="agent/step", name="this step"))
    plots.append(rrb.TextLogView(origin="episode/events", name="events and outcome"))
    # the step's text and the bars are what a reader looks at: give them room
    shares = [2, 1, 1, *([2] if decision_extra is not None else []), 3, 1]
    return rrb.Blueprint(
        rrb.Horizontal(
            top_down,
            rrb.Vertical(*plots, row_shares=shares),
            column_shares=[3, 2],
        ),
        rrb.TimePanel(state="collapsed"),
        collapse_panels=True,
    )


def run_blueprint() -> rrb.Blueprint:
    """Training curves against decisions; evaluation points next to the training ones."""
    return rrb.Blueprint(
        rrb.Grid(
            rrb.TimeSeriesView(name="return", contents=["/train/return", "/eval/return"]),
            rrb.TimeSeriesView(
                name="collision rate", contents=["/train/collision", "/eval/collision"]
            ),
            rrb.TimeSeriesView(
                name="mean speed [m/s]", contents=["/train/mean_speed_mps", "/eval/mean_speed_mps"]
            ),
            rrb.TimeSeriesView(name="loss", contents=["/train/loss"]),
            rrb.TimeSeriesView(name="exploration", contents=["/train/epsilon", "/train/entropy"]),
            rrb.TimeSeriesView(name="success", contents=["/train/success", "/eval/success"]),
        ),
        collapse_panels=True,
    )
