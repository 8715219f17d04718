"""What a recording shows beyond the plain world (viz/overlays.py), read back from the file:
lane markings, the ego's lane, vehicles labelled with id and speed and their velocity arrows,
maneuver bars by name (picked highlighted, masked grey), the step's text panel."""

from __future__ import annotations

import math

import numpy as np
import pytest
from test_viz_recording import drive_episode, read_entities

from drive_rl.env.driving_env import DrivingEnv
from drive_rl.types import Maneuver
from drive_rl.viz import overlays
from drive_rl.viz.markings import DASH_M


@pytest.fixture(scope="module")
def recorded(tmp_path_factory: pytest.TempPathFactory):
    import rerun as rr

    from drive_rl.viz.recording import EpisodeRecorder

    rr.set_strict_mode(True)
    out = tmp_path_factory.mktemp("annotated")
    env = DrivingEnv("highway")
    try:
        recorder = EpisodeRecorder(out, every=1, scenario_name="highway", prefix="a")
        steps = drive_episode(env, recorder, episode=0, seed=5, max_steps=8)
        road = env.road()
    finally:
        env.close()
    return read_entities(recorder.written[0]), steps, road


def test_markings_solid_edges_and_dashed_lane_lines(recorded) -> None:
    entities, _, road = recorded
    edges = entities["/world/markings/edges"]["static LineStrips3D:strips"]
    dashes = entities["/world/markings/lane_lines"]["static LineStrips3D:strips"]
    ys = sorted(lane.points_m[0][1] for lane in road.lanes)  # 3 straight lanes, 4 m apart
    assert sorted(round(strip[0][1], 1) for strip in edges) == [ys[0] - 2.0, ys[-1] + 2.0]
    assert {round(d[0][1], 1) for d in dashes} == {ys[0] + 2.0, ys[1] + 2.0}  # between lanes
    starts = [(round(d[0][0], 1), round(d[0][1], 1)) for d in dashes]
    assert len(starts) == len(set(starts))  # a line two lanes share is drawn once
    lengths = [math.dist(d[0][:2], d[-1][:2]) for d in dashes]
    assert max(lengths) == pytest.approx(DASH_M)


def test_vehicles_labelled_with_id_and_speed_and_arrows(recorded) -> None:
    entities, steps, _ = recorded
    arrows = entities["/world/velocities"]
    ego_lane = entities["/world/ego_lane"]
    for k, (_, _, info) in enumerate(steps):
        snapshot = info["snapshot"]
        others = snapshot.others
        assert arrows["Arrows3D:labels"][k] == [
            f"{v.vehicle_id} {v.speed_mps:.1f} m/s" for v in others
        ]
        for vector, v in zip(arrows["Arrows3D:vectors"][k], others, strict=True):
            assert math.hypot(vector[0], vector[1]) == pytest.approx(
                v.speed_mps * overlays.ARROW_S, rel=1e-5
            )
        # the ego's lane is shaded: the strip runs along the lane the ego is in
        (strip,) = ego_lane["LineStrips3D:strips"][k]
        assert abs(strip[0][1] - snapshot.ego.y_m) <= 2.0 + 1e-6
        assert min(p[0] for p in strip) <= snapshot.ego.x_m <= max(p[0] for p in strip)
    speed = entities["/world/ego/velocity"]["Arrows3D:labels"]
    assert speed[-1] == [f"ego {steps[-1][2]['speed_mps']:.1f} m/s"]


def test_bars_named_picked_and_masked_and_the_step_text(recorded) -> None:
    entities, steps, _ = recorded
    bars = entities["/agent/maneuvers"]
    names = [m.name for m in Maneuver]
    for k in range(1, len(steps)):
        picked = steps[k][0]
        offered = steps[k - 1][2]["action_mask"]  # what the policy could pick from
        labels = bars["Boxes2D:labels"][k - 1]
        assert [label.split()[0] for label in labels] == names
        for b, label in enumerate(labels):
            assert label.endswith("(picked)") == (b == picked)
            assert label.endswith("(masked)") == (not offered[b] and b != picked)
        colours = bars["Boxes2D:colors"][k - 1]
        assert len(set(colours)) >= 2  # the picked bar stands out
    texts = [row[0] for row in entities["/agent/step"]["TextDocument:text"]]
    assert len(texts) == len(steps) - 1
    terms = steps[1][2]["rewards"]
    assert all(name in texts[0] for name in terms)
    last = steps[-1][2]
    if last.get("outcome"):
        assert last["outcome"].replace("_", " ") in texts[-1]
    assert np.isfinite(bars["step"]).all()
