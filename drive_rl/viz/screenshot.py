"""Pictures of recordings taken in Rerun's own viewer, with no display.

``rerun --headless`` draws offscreen through Vulkan; on a machine without a GPU, Mesa's software
driver (Debian: ``mesa-vulkan-drivers``) does it. ``rerun.experimental.ViewerClient`` opens the
file, we poll ``get_state()`` until it is loaded, set the time cursor and take the screenshot.

The real viewer binary (inside the ``rerun_cli`` package) is started directly: the venv's
``bin/rerun`` is a Python wrapper that forks it, and killing the wrapper would leave the viewer
running and answering on the port.
"""

from __future__ import annotations

import glob
import os
import socket
import subprocess
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path
from types import TracebackType

from drive_rl.errors import UserError

VULKAN_HINT = (
    "no Vulkan driver found for Rerun's headless viewer; install one "
    "(Debian/Ubuntu: apt-get install mesa-vulkan-drivers)"
)
# What the viewer says about this machine rather than about the recording.
_ENVIRONMENT_WARNINGS = (
    "Software rasterizer detected",
    "Failed to load examples",
    "XDG_RUNTIME_DIR",
)
TOASTS_S = 5.0
"""The viewer's start-up notifications cover the top right corner for about this long [s]."""
_ICD_DIRS = ("/usr/share/vulkan/icd.d", "/etc/vulkan/icd.d", "/usr/local/share/vulkan/icd.d")
SCREENSHOT_TRIES = 3
"""Requests for one picture before giving up: the viewer's client has a fixed deadline, which a
software renderer on a busy machine can miss (seen at a load average of 20)."""


def viewer_binary() -> Path:
    """The native ``rerun`` executable shipped in the ``rerun_cli`` package."""
    import rerun_cli

    path = Path(rerun_cli.__file__).parent / "rerun"
    if not path.exists():
        raise UserError(f"the Rerun viewer binary is missing: {path} (reinstall rerun-sdk)")
    return path


def has_vulkan_driver() -> bool:
    """A Vulkan ICD manifest is installed (a GPU driver or Mesa's software one)."""
    if os.environ.get("VK_ICD_FILENAMES") or os.environ.get("VK_DRIVER_FILES"):
        return True
    return any(glob.glob(os.path.join(d, "*.json")) for d in _ICD_DIRS)


def _free_port() -> int:
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        return int(sock.getsockname()[1])


@dataclass(frozen=True)
class Screenshot:
    """What one screenshot produced."""

    path: Path
    """The PNG written."""
    warnings: tuple[str, ...]
    """The viewer's warnings and errors about the recording (views' reports and its log)."""


class HeadlessViewer:
    """A ``rerun --headless`` process and a client on it; use as a context manager."""

    def __init__(self, startup_timeout_s: float = 30.0) -> None:
        if not has_vulkan_driver():
            raise UserError(VULKAN_HINT)
        from rerun.experimental import ViewerClient

        self.port = _free_port()
        self._runtime_dir = tempfile.TemporaryDirectory(prefix="drive-rl-rerun-")
        # its temporary folder too: the viewer makes a rerun-data-<pid>-* folder in $TMPDIR and
        # leaves it when it is stopped (one per screenshot, in the user's /tmp, before)
        folder = self._runtime_dir.name
        env = dict(os.environ, XDG_RUNTIME_DIR=folder, TMPDIR=folder)
        self._log = tempfile.TemporaryFile()  # noqa: SIM115  (lives as long as the viewer)
        self.process = subprocess.Popen(
            [str(viewer_binary()), "--headless", "--port", str(self.port)],
            stdout=self._log,
            stderr=subprocess.STDOUT,
            stdin=subprocess.DEVNULL,
            env=env,
        )
        deadline = time.monotonic() + startup_timeout_s
        while True:
            try:
                self.client = ViewerClient.connect(f"rerun+http://127.0.0.1:{self.port}/proxy")
                self.client.get_state()
                break
            except Exception as error:  # the server is not up yet
                if self.process.poll() is not None or time.monotonic() > deadline:
                    output = self._output()
                    self.close()
                    if "adapter" in output.lower() or "vulkan" in output.lower():
                        raise UserError(VULKAN_HINT) from error
                    raise UserError(
                        "Rerun's headless viewer did not start: "
                        + (output.strip().splitlines() or ["no output"])[-1]
                    ) from error
                time.sleep(0.2)
        self._seen_log = 0
        self._started_s = time.monotonic()

    def _output(self) -> str:
        self._log.seek(0)
        return self._log.read().decode(errors="replace")

    def screenshot(
        self,
        rrd: Path,
        out_png: Path,
        *,
        at_step: int | None = None,
        view: str | None = None,
        load_timeout_s: float = 60.0,
    ) -> Screenshot:
        """Open ``rrd``, put the cursor on ``at_step`` (default: the last step) and save a PNG of
        the whole viewer, or of the view whose name starts with ``view``."""
        client = self.client
        opened = client.open(str(Path(rrd).resolve()))
        store = opened.store_ids[0] if opened.store_ids else None
        deadline = time.monotonic() + load_timeout_s
        while True:
            state = client.get_state()
            recording = next((r for r in state.recordings if r.store_id == store), None)
            timelines = {t.name: t for t in recording.timelines} if recording else {}
            if not state.loading and "step" in timelines and timelines["step"].end is not None:
                break
            if time.monotonic() > deadline:
                raise UserError(
                    f"{rrd}: the viewer did not finish loading it in {load_timeout_s:.0f} s"
                )
            time.sleep(0.1)
        step = timelines["step"]
        assert step.end is not None and step.start is not None
        cursor = step.end if at_step is None else min(max(at_step, step.start), step.end)
        client.set_time("step", sequence=int(cursor), play_state="paused", recording=store)
        state = client.get_state()
        view_id = None
        if view is not None:
            matches = [v for v in state.views if v.name.startswith(view)]
            if not matches:
                raise UserError(
                    f"{rrd}: no view named {view!r} (views: "
                    + ", ".join(v.name for v in state.views)
                    + ")"
                )
            view_id = matches[0].view_id
        # Plots fit their axes a few frames after the data arrives: draw once, let the start-up
        # notifications fade, then take the picture that counts.
        self._picture(rrd, view_id, max_size=64)
        time.sleep(max(0.5, TOASTS_S - (time.monotonic() - self._started_s)))
        png = self._picture(rrd, view_id)
        out_png = Path(out_png)
        out_png.parent.mkdir(parents=True, exist_ok=True)
        out_png.write_bytes(png)
        # Views report problems once they have been drawn: read them after the screenshot.
        warnings = [
            f"view {v.name!r}: {r.severity}: {r.summary}"
            for v in client.get_state().views
            for r in v.reports
        ]
        for entry in client.get_logs():
            if entry.sequence <= self._seen_log:
                continue
            self._seen_log = entry.sequence
            if entry.level in ("WARN", "ERROR") and not any(
                known in entry.message for known in _ENVIRONMENT_WARNINGS
            ):
                warnings.append(f"{entry.level} {entry.target}: {entry.message}")
        client.close("all")
        return Screenshot(out_png, tuple(warnings))

    def _picture(self, rrd: Path, view_id: str | None, max_size: int | None = None) -> bytes:
        """A PNG of the viewer (or one view), asked again when the client's deadline passes."""
        for _ in range(SCREENSHOT_TRIES):
            try:
                return self.client.take_screenshot(view_id, max_size=max_size)
            except TimeoutError:
                continue
        raise UserError(
            f"{rrd}: Rerun's headless viewer did not draw it in time ({SCREENSHOT_TRIES} tries; "
            "it draws in software, slowly on a busy machine): try again later, or --save a "
            ".rrd and open it in a viewer"
        )

    def close(self) -> None:
        if self.process.poll() is None:
            self.process.terminate()
            try:
                self.process.wait(timeout=10)
            except subprocess.TimeoutExpired:
                self.process.kill()
                self.process.wait()
        self._log.close()
        self._runtime_dir.cleanup()

    def __enter__(self) -> HeadlessViewer:
        return self

    def __exit__(
        self,
        kind: type[BaseException] | None,
        value: BaseException | None,
        traceback: TracebackType | None,
    ) -> None:
        self.close()


def take_screenshot(
    rrd: Path, out_png: Path, *, at_step: int | None = None, view: str | None = None
) -> Screenshot:
    """One screenshot with a viewer of its own (about 3 s with software rendering)."""
    with HeadlessViewer() as viewer:
        return viewer.screenshot(rrd, out_png, at_step=at_step, view=view)
