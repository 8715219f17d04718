"""Rerun recordings, replay and pictures: the only package that imports rerun.

Import the submodules (``drive_rl.viz.recording``, ``.curves``, ``.replay``, ``.screenshot``)
where they are needed; the names below load them on first use, so ``import drive_rl.viz`` alone
imports neither rerun nor matplotlib.
"""

from __future__ import annotations

from typing import Any

_EXPORTS = {
    "EpisodeRecorder": "drive_rl.viz.recording",
    "RunRecording": "drive_rl.viz.recording",
    "write_episode": "drive_rl.viz.recording",
    "plot_learning_curve": "drive_rl.viz.curves",
    "take_screenshot": "drive_rl.viz.screenshot",
}
__all__ = sorted(_EXPORTS)


def __getattr__(name: str) -> Any:
    if name not in _EXPORTS:
        raise AttributeError(f"module 'drive_rl.viz' has no attribute {name!r}")
    import importlib

    return getattr(importlib.import_module(_EXPORTS[name]), name)
