"""Screenshots of recorded episodes in Rerun's own headless viewer (software Vulkan, no display).

One viewer serves the module's screenshots. Each picture must show something (not one flat
colour), the top-down view must contain the ego (its maneuver colour), the road (grey lane
edges) and other vehicles, and the viewer must report no warning for any view.
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pytest

from drive_rl.env.driving_env import DrivingEnv

sys.path.insert(0, str(Path(__file__).parent))
from conftest import main_cli
from test_viz_recording import assert_real_png, drive_episode, first_sumo_scenario

pytestmark = pytest.mark.skipif(
    not __import__("drive_rl.viz.screenshot", fromlist=["x"]).has_vulkan_driver(),
    reason="no Vulkan driver (scripts/system-deps.sh installs mesa-vulkan-drivers)",
)


def _close_to(pixels: np.ndarray, rgb: tuple[int, int, int], tolerance: float = 40.0) -> int:
    return int((np.abs(pixels - np.asarray(rgb, dtype=float)).max(axis=2) < tolerance).sum())


@pytest.fixture(scope="module")
def viewer():
    from drive_rl.viz.screenshot import HeadlessViewer

    with HeadlessViewer() as headless:
        yield headless


@pytest.fixture(scope="module", params=["highway", "sumo"])
def episode(request: pytest.FixtureRequest, tmp_path_factory: pytest.TempPathFactory):
    from drive_rl.viz.recording import EpisodeRecorder

    scenario = "highway" if request.param == "highway" else first_sumo_scenario()
    out = tmp_path_factory.mktemp(f"shot-{request.param}")
    env = DrivingEnv(scenario)
    try:
        recorder = EpisodeRecorder(out, every=1, scenario_name=scenario, prefix="shot")
        steps = drive_episode(env, recorder, episode=0, seed=5, max_steps=12)
    finally:
        env.close()
    return recorder.written[0], steps


def test_screenshot_of_the_whole_viewer_is_a_real_picture(viewer, episode, tmp_path) -> None:
    path, steps = episode
    shot = viewer.screenshot(path, tmp_path / "viewer.png", at_step=len(steps) // 2)
    assert shot.warnings == ()
    assert_real_png(shot.path, min_width=1000, min_height=600)


def test_top_down_view_shows_road_ego_and_vehicles(viewer, episode, tmp_path) -> None:
    from PIL import Image

    from drive_rl.types import Maneuver
    from drive_rl.viz.recording import MANEUVER_COLORS, ROAD_COLOR, vehicle_color

    path, steps = episode
    at = len(steps) - 1
    shot = viewer.screenshot(path, tmp_path / "top.png", at_step=at, view="top-down")
    assert shot.warnings == ()
    assert_real_png(shot.path)
    with Image.open(shot.path) as image:
        pixels = np.asarray(image.convert("RGB"), dtype=float)
    ego_colour = MANEUVER_COLORS[Maneuver(steps[at][0])]
    assert _close_to(pixels, ego_colour) > 100, "the ego is not in the top-down view"
    assert _close_to(pixels, ROAD_COLOR, 25) > 500, "no lane edges in the top-down view"
    snapshot = steps[at][2]["snapshot"]
    near = [
        v
        for v in snapshot.others
        if abs(v.x_m - snapshot.ego.x_m) < 30 and abs(v.y_m - snapshot.ego.y_m) < 15
    ]
    assert near, "no vehicle near the ego at this step"
    seen = [v.vehicle_id for v in near if _close_to(pixels, vehicle_color(v.vehicle_id), 20) > 50]
    assert seen, "no vehicle near the ego is drawn in the top-down view"


def test_replay_screenshot_cli(viewer, episode, tmp_path, monkeypatch) -> None:
    """``replay --screenshot`` end to end, in the module's viewer: starting one is what the
    fixture already does (about 5 s a start)."""
    import drive_rl.viz.screenshot as screenshot

    class SharedViewer:
        def __enter__(self):  # type: ignore[no-untyped-def]
            return viewer

        def __exit__(self, *exc_info: object) -> None:
            pass  # the module's viewer stays up for the other tests

    path, _ = episode
    if "sumo" in path.parent.name:
        pytest.skip("the CLI path is the same for every backend: highway only")
    monkeypatch.setattr(screenshot, "HeadlessViewer", SharedViewer)
    out = tmp_path / "cli.png"
    done = main_cli("replay", str(path), "--screenshot", str(out), "--at", "3")
    assert done.returncode == 0, done.stderr
    assert "viewer:" not in done.stderr  # no warnings
    assert_real_png(out, min_width=1000, min_height=600)
    again = main_cli("replay", str(path), "--screenshot", str(out))
    assert again.returncode == 2 and "exists already" in again.stderr


@pytest.mark.parametrize("misses", [1, 3])
def test_a_viewer_that_misses_its_deadline_is_asked_again_then_named(
    viewer, episode, tmp_path, monkeypatch, misses: int
) -> None:
    """Rerun's client gives up on a picture after a fixed deadline, which its software renderer
    missed at a load average of 20: ``replay --screenshot`` ended in a ``TimeoutError``
    traceback. Now a missed deadline is asked again; one missed on every try is one line."""
    import drive_rl.viz.screenshot as screenshot

    class SharedViewer:
        def __enter__(self):  # type: ignore[no-untyped-def]
            return viewer

        def __exit__(self, *exc_info: object) -> None:
            pass

    path, _ = episode
    if "sumo" in path.parent.name:
        pytest.skip("the viewer's client is the same for every backend: highway only")
    real = viewer.client.take_screenshot
    calls: list[int | None] = []

    def late(view_id: str | None = None, *, max_size: int | None = None) -> bytes:
        calls.append(max_size)
        if len(calls) <= misses:  # as the client raises it when its deadline passes
            raise TimeoutError("Deadline expired before operation could complete")
        return real(view_id, max_size=max_size)

    monkeypatch.setattr(screenshot, "HeadlessViewer", SharedViewer)
    monkeypatch.setattr(viewer.client, "take_screenshot", late)
    out = tmp_path / "late.png"
    done = main_cli("replay", str(path), "--screenshot", str(out))
    if misses < screenshot.SCREENSHOT_TRIES:
        assert done.returncode == 0, done.stderr
        assert_real_png(out, min_width=1000, min_height=600)
    else:
        lines = done.stderr.strip().splitlines()
        assert done.returncode == 2 and len(lines) == 1, done.stderr
        assert lines[0].startswith(f"drive-rl: error: {path}: Rerun's headless viewer did not")
        assert not out.exists()


def test_the_viewer_leaves_nothing_in_the_temporary_folder(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """The viewer process made a ``rerun-data-<pid>-*`` folder in $TMPDIR and left it when it
    was stopped: one empty folder in the user's /tmp per screenshot (28 after a test run)."""
    import tempfile

    from drive_rl.viz.screenshot import HeadlessViewer

    scratch = tmp_path / "tmp"
    scratch.mkdir()
    monkeypatch.setenv("TMPDIR", str(scratch))
    monkeypatch.setattr(tempfile, "tempdir", str(scratch))
    with HeadlessViewer() as headless:
        assert headless.process.poll() is None
    assert sorted(p.name for p in scratch.iterdir()) == []
