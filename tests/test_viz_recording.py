"""Episode and run recordings: real episodes on highway-env and SUMO, read back with rerun's API.

Episodes are driven here with ``DrivingEnv.reset/step`` and the hook calls the loop would make
(``episode_start`` / ``step`` / ``episode_end``), so the recorder is tested on its own; the run
through ``drive-rl train`` is in ``test_viz_train.py``.
"""

from __future__ import annotations

import json
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from conftest import main_cli

from drive_rl.env.driving_env import DrivingEnv
from drive_rl.env.metrics import EpisodeMetrics
from drive_rl.env.reward import TERMS
from drive_rl.traffic.scenario import load_scenario, scenario_paths
from drive_rl.types import Maneuver

ROOT = Path(__file__).resolve().parents[1]
RERUN = ROOT / ".venv" / "bin" / "rerun"


def _rerun_binary() -> str:
    from drive_rl.viz.screenshot import viewer_binary

    return str(viewer_binary())


def verify(path: Path) -> None:
    done = subprocess.run(
        [_rerun_binary(), "rrd", "verify", str(path)], capture_output=True, text=True, check=False
    )
    assert done.returncode == 0, f"rerun rrd verify {path}: {done.stdout}{done.stderr}"


def read_entities(path: Path) -> dict[str, dict[str, list[Any]]]:
    """Temporal columns per entity, rows sorted by ``step`` (``rerun.chunk.RrdReader``)."""
    from rerun.chunk import RrdReader

    rows: dict[str, list[tuple[int, dict[str, Any]]]] = {}
    static: dict[str, dict[str, Any]] = {}
    for chunk in RrdReader(path).stream().to_chunks():
        batch = chunk.to_record_batch()
        names = [n for n in batch.schema.names if ":" in n]
        if chunk.is_static:
            static.setdefault(chunk.entity_path, {}).update(
                {n: batch.column(n).to_pylist()[0] for n in names}
            )
            continue
        names += [n for n in ("sim_time",) if n in batch.schema.names]
        steps = batch.column("step").to_pylist()
        columns = {n: batch.column(n).to_pylist() for n in names}
        for i, step in enumerate(steps):
            rows.setdefault(chunk.entity_path, []).append((step, {n: columns[n][i] for n in names}))
    out: dict[str, dict[str, list[Any]]] = {}
    for entity, entries in rows.items():
        entries.sort(key=lambda e: e[0])
        merged: dict[str, list[Any]] = {"step": [s for s, _ in entries]}
        for _, values in entries:
            for name, value in values.items():
                merged.setdefault(name, []).append(value)
        out[entity] = merged
    for entity, values in static.items():
        out.setdefault(entity, {}).update({f"static {k}": v for k, v in values.items()})
    return out


def drive_episode(
    env: DrivingEnv, recorder: Any, episode: int, seed: int, max_steps: int | None = None
) -> list[tuple[int, float, dict]]:
    """One episode with random available maneuvers, fed to ``recorder`` like the loop does."""
    rng = np.random.default_rng(seed)
    _, info = env.reset(seed=seed)
    recorder.episode_start(0, episode, env.road(), info)
    metrics = EpisodeMetrics(env.scenario.episode.decision_period_s)
    steps: list[tuple[int, float, dict]] = [(-1, 0.0, info)]
    while True:
        action = int(rng.choice(np.flatnonzero(info["action_mask"])))
        _, reward, terminated, truncated, info = env.step(action)
        q_values = rng.normal(size=5)
        recorder.step(0, action, float(reward), info, {"q_values": q_values})
        metrics.add(reward, info, terminated=terminated, truncated=truncated)
        steps.append((action, float(reward), info))
        if terminated or truncated or (max_steps is not None and len(steps) > max_steps):
            break
    recorder.episode_end(0, episode, metrics.summary())
    return steps


def first_sumo_scenario() -> str:
    names = sorted(n for n in scenario_paths() if n.startswith("sumo-"))
    if not names:
        pytest.skip("no SUMO scenario in scenarios/ yet")
    return "sumo-highway" if "sumo-highway" in names else names[0]


@pytest.fixture(scope="module", params=["highway", "sumo"])
def recorded(request: pytest.FixtureRequest, tmp_path_factory: pytest.TempPathFactory):
    import rerun as rr

    from drive_rl.viz.recording import EpisodeRecorder

    rr.set_strict_mode(True)  # a malformed column raises instead of warning
    scenario = "highway" if request.param == "highway" else first_sumo_scenario()
    out = tmp_path_factory.mktemp(f"rec-{request.param}")
    env = DrivingEnv(scenario)
    try:
        recorder = EpisodeRecorder(out, every=1, scenario_name=scenario, prefix="test")
        steps = drive_episode(env, recorder, episode=7, seed=3)
        road = env.road()
    finally:
        env.close()
    assert len(recorder.written) == 1
    return recorder.written[0], steps, road


def test_episode_file_is_valid_and_named_by_episode(recorded) -> None:
    path, _, _ = recorded
    assert path.name == "test-000007.rrd"
    verify(path)


def test_entities_rows_and_values_match_the_infos(recorded) -> None:
    path, steps, road = recorded
    entities = read_entities(path)
    decisions = len(steps) - 1
    for entity in (
        "/world/ego",
        "/world/ego/trajectory",
        "/world/vehicles",
        "/ego/speed_mps",
        "/ego/time_to_collision_s",
        "/reward/total",
        "/agent/action",
        "/agent/q_values",
    ):
        assert entity in entities, sorted(entities)
    assert "static LineStrips3D:strips" in entities["/world/road"]
    assert len(entities["/world/road"]["static LineStrips3D:strips"]) == 2 * len(road.lanes)
    for name in steps[1][2]["rewards"]:
        assert f"/reward/{name}" in entities
    # step 0 is the reset state; one row per decision after it
    assert entities["/ego/speed_mps"]["step"] == list(range(decisions + 1))
    assert entities["/reward/total"]["step"] == list(range(1, decisions + 1))
    assert len(entities["/agent/q_values"]["step"]) == decisions
    speeds = [row[0] for row in entities["/ego/speed_mps"]["Scalars:scalars"]]
    np.testing.assert_allclose(speeds, [info["speed_mps"] for _, _, info in steps])
    rewards = [row[0] for row in entities["/reward/total"]["Scalars:scalars"]]
    np.testing.assert_allclose(rewards, [r for _, r, _ in steps[1:]])
    for name in steps[1][2]["rewards"]:
        raw = [row[0] for row in entities[f"/reward/raw/{name}"]["Scalars:scalars"]]
        np.testing.assert_allclose(raw, [info["rewards"][name] for _, _, info in steps[1:]])
    # the terms as the scenario weighs them add up to the total, less its constant offset
    weighted = np.array(
        [[row[0] for row in entities[f"/reward/{n}"]["Scalars:scalars"]] for n in TERMS]
    )  # (terms, decisions)
    rewards_config = load_scenario("highway").reward  # sumo-highway weighs its terms alike
    assert load_scenario(first_sumo_scenario()).reward == rewards_config
    weights = np.array([getattr(rewards_config, n) for n in TERMS])
    raw_terms = np.array([[info["rewards"][n] for _, _, info in steps[1:]] for n in TERMS])
    span = weights[weights > 0].sum() - min(weights[0], weights[-1])  # best - worst
    np.testing.assert_allclose(weighted, weights[:, None] * raw_terms / span, atol=1e-9)
    assert (weighted[TERMS.index("lane_change")] == 0).all()  # weighted 0 on highway
    np.testing.assert_allclose(
        weighted.sum(0) - min(weights[0], weights[-1]) / span, rewards, atol=1e-6
    )
    actions = [row[0] for row in entities["/agent/action"]["TextLog:text"]]
    assert actions == [Maneuver(a).name for a, _, _ in steps[1:]]
    ego = [row[0] for row in entities["/world/ego"]["Transform3D:translation"]]
    np.testing.assert_allclose(
        np.array(ego)[:, :2],
        [(info["snapshot"].ego.x_m, info["snapshot"].ego.y_m) for _, _, info in steps],
        rtol=1e-6,
    )
    ttc = [row[0] for row in entities["/ego/time_to_collision_s"]["Scalars:scalars"]]
    assert all(np.isfinite(ttc))
    sim_time_s = np.array(entities["/ego/speed_mps"]["sim_time"], dtype="timedelta64[ns]")
    np.testing.assert_allclose(
        sim_time_s.astype(float) / 1e9, [info["time_s"] for _, _, info in steps], atol=1e-6
    )


def test_vehicles_keep_their_ids_and_colours(recorded) -> None:
    path, steps, _ = recorded
    vehicles = read_entities(path)["/world/vehicles"]
    colour_of: dict[str, Any] = {}
    for k, (labels, colours) in enumerate(
        zip(vehicles["Boxes3D:labels"], vehicles["Boxes3D:colors"], strict=True)
    ):
        snapshot = steps[vehicles["step"][k]][2]["snapshot"]
        assert labels == [v.vehicle_id for v in snapshot.others]
        for label, colour in zip(labels, colours, strict=True):
            assert colour_of.setdefault(label, colour) == colour
    assert len(colour_of) > 1


def test_recorder_keeps_every_kth_episode_and_never_overwrites(tmp_path: Path) -> None:
    from drive_rl.viz.recording import EpisodeRecorder

    env = DrivingEnv("highway")
    try:
        recorder = EpisodeRecorder(tmp_path, every=2, scenario_name="highway", prefix="train")
        for episode in range(3):
            drive_episode(env, recorder, episode, seed=episode, max_steps=3)
        again = EpisodeRecorder(tmp_path, every=2, scenario_name="highway", prefix="train")
        drive_episode(env, again, 0, seed=0, max_steps=3)
        # a run cut in the middle of an episode saves what it has at close()
        _, info = env.reset(seed=9)
        again.episode_start(0, 4, env.road(), info)
        _, reward, _, _, info = env.step(1)
        again.step(0, 1, float(reward), info, {})
        # ...and the next decision cut short between its appends (the stop signal raised in
        # add_state): its reward and pick are in, its state is not; the recording drops it
        _, reward, _, _, info = env.step(1)
        with pytest.raises(KeyError):
            again.step(0, 1, float(reward), {k: v for k, v in info.items() if k != "snapshot"}, {})
        again.close()
    finally:
        env.close()
    names = sorted(p.name for p in tmp_path.glob("*.rrd"))
    assert names == [
        "train-000000-1.rrd",
        "train-000000.rrd",
        "train-000002.rrd",
        "train-000004-partial.rrd",
    ]
    for path in tmp_path.glob("*.rrd"):
        verify(path)


def test_run_recording_has_train_and_eval_curves(tmp_path: Path) -> None:
    from drive_rl.viz.recording import RunRecording

    sink = RunRecording(tmp_path / "train.rrd")
    for k in range(5):
        sink.write(
            "episode",
            10 * k,
            {"episode": k, "return": float(k), "collision": 0.0, "min_ttc_s": float("inf")},
        )
        sink.write("update", 10 * k + 5, {"loss": 1.0 / (k + 1), "epsilon": 0.5})
    sink.write("eval", 50, {"return": 3.5, "return_std": 0.5, "collision": 0.0})
    sink.close()
    verify(tmp_path / "train.rrd")
    entities = read_entities(tmp_path / "train.rrd")
    assert entities["/train/return"]["step"] == [0, 10, 20, 30, 40]
    assert [r[0] for r in entities["/train/return"]["Scalars:scalars"]] == [0, 1, 2, 3, 4]
    assert entities["/train/loss"]["step"] == [5, 15, 25, 35, 45]
    assert entities["/eval/return"]["step"] == [50]
    assert "/train/episode" not in entities
    assert "/train/min_ttc_s" not in entities  # only inf values: nothing to plot


_KILLED_RUN = textwrap.dedent("""
    import sys
    from pathlib import Path
    sys.path.insert(0, {tests!r})
    from test_viz_recording import drive_episode
    from drive_rl.env.driving_env import DrivingEnv
    from drive_rl.viz.recording import EpisodeRecorder, RunRecording
    out = Path(sys.argv[1])
    env = DrivingEnv("highway")
    recorder = EpisodeRecorder(out / "episodes", 1, "highway", "train")
    run = RunRecording(out / "train.rrd", flush_interval_s=0.0)
    episode = 0
    while True:
        steps = drive_episode(env, recorder, episode, seed=episode)
        run.write("episode", episode, {{"return": float(len(steps))}})
        episode += 1
        print(episode, flush=True)
""")


def test_recordings_stay_valid_when_the_process_gets_sigterm(tmp_path: Path) -> None:
    script = tmp_path / "run.py"
    script.write_text(_KILLED_RUN.format(tests=str(Path(__file__).parent)))
    process = subprocess.Popen(
        [sys.executable, str(script), str(tmp_path)], stdout=subprocess.PIPE, text=True, cwd=ROOT
    )
    try:
        assert process.stdout is not None
        for _ in range(2):  # two episodes written, the third under way
            assert process.stdout.readline().strip(), "the recording process died"
        time.sleep(0.1)
        process.send_signal(signal.SIGTERM)
        process.wait(timeout=30)
    finally:
        if process.poll() is None:
            process.kill()
    assert process.returncode == -signal.SIGTERM
    episodes = sorted((tmp_path / "episodes").glob("*.rrd"))
    assert len(episodes) >= 2
    for path in [*episodes, tmp_path / "train.rrd"]:
        verify(path)
    assert len(read_entities(tmp_path / "train.rrd")["/train/return"]["step"]) >= 2


def test_learning_curve_png_is_a_real_picture(tmp_path: Path) -> None:
    from drive_rl.viz.curves import plot_learning_curve

    rng = np.random.default_rng(0)
    with open(tmp_path / "metrics.jsonl", "w") as file:
        for k in range(60):
            file.write(
                json.dumps(
                    {
                        "kind": "episode",
                        "step": 30 * k,
                        "episode": k,
                        "return": float(rng.normal(10 + k / 10)),
                        "collision": float(rng.random() < 0.3),
                        "mean_speed_mps": float(rng.normal(24)),
                    }
                )
                + "\n"
            )
            if k % 20 == 19:
                file.write(
                    json.dumps(
                        {
                            "kind": "eval",
                            "step": 30 * k,
                            "return": 12.0,
                            "return_std": 1.5,
                            "collision": 0.1,
                            "success": 0.9,
                            "mean_speed_mps": 25.0,
                        }
                    )
                    + "\n"
                )
        file.write('{"kind": "episode", "step": 99')  # torn last line of a killed run
    path = plot_learning_curve(tmp_path)
    assert path == tmp_path / "learning_curve.png"
    assert_real_png(path)


def assert_real_png(path: Path, min_width: int = 400, min_height: int = 300) -> None:
    from PIL import Image

    data = path.read_bytes()
    assert data[:8] == b"\x89PNG\r\n\x1a\n"
    with Image.open(path) as image:
        assert image.width >= min_width and image.height >= min_height
        pixels = np.asarray(image.convert("RGB"), dtype=float)
    assert pixels.std() > 10.0  # not one flat colour
    assert len(np.unique(pixels.reshape(-1, 3), axis=0)) > 50


def test_replay_save_writes_a_valid_file_and_refuses_to_overwrite(recorded, tmp_path: Path) -> None:

    path, _, _ = recorded
    run_dir = tmp_path / "run"
    (run_dir / "episodes").mkdir(parents=True)
    for episode in (7, 8):
        (run_dir / "episodes" / f"train-{episode:06d}.rrd").write_bytes(path.read_bytes())
    out = tmp_path / "one.rrd"
    done = main_cli("replay", str(run_dir), "--episode", "8", "--save", str(out))
    assert done.returncode == 0, done.stderr
    verify(out)
    assert out.read_bytes() == path.read_bytes()
    both = tmp_path / "both.rrd"
    assert main_cli("replay", str(run_dir), "--save", str(both)).returncode == 0
    verify(both)
    from rerun.chunk import RrdReader

    assert len(RrdReader(both).recordings()) == 1  # the same recording id twice: merged
    again = main_cli("replay", str(run_dir), "--save", str(out))
    assert again.returncode == 2 and "exists already" in again.stderr
    missing = main_cli("replay", str(run_dir), "--episode", "3", "--save", str(tmp_path / "x.rrd"))
    assert missing.returncode == 2
    assert "no recording of episode 3 (recorded: 7, 8)" in missing.stderr
    assert "Traceback" not in missing.stderr


def test_replay_without_a_display_names_the_alternatives(
    recorded, monkeypatch: pytest.MonkeyPatch
) -> None:
    path, _, _ = recorded
    monkeypatch.delenv("DISPLAY", raising=False)
    monkeypatch.delenv("WAYLAND_DISPLAY", raising=False)
    done = main_cli("replay", str(path))
    assert done.returncode == 2
    lines = done.stderr.strip().splitlines()
    assert len(lines) == 1 and "--save out.rrd" in lines[0] and "--web" in lines[0]
