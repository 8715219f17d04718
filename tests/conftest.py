"""Shared test setup: no display, no rerun analytics prompt, one torch thread."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

os.environ.setdefault("SDL_VIDEODRIVER", "dummy")
os.environ.setdefault("PYGAME_HIDE_SUPPORT_PROMPT", "1")
os.environ.setdefault("OMP_NUM_THREADS", "1")

REPO = Path(__file__).resolve().parents[1]

SHORT_SCENARIO = """  # highway-fast-v0 with 5-decision episodes, for fast tests
name = "short-highway"
backend = "highway"
description = "5-decision episodes for tests"

[episode]
decision_period_s = 1.0
duration_s = 5.0

[highway]
env_id = "highway-fast-v0"

[highway.config]
lanes_count = 3
vehicles_count = 10
"""


def write_short_scenario(folder: Path) -> Path:
    path = folder / "short.toml"
    path.write_text(SHORT_SCENARIO)
    return path


def run_cli(
    *args: str, cwd: Path | None = None, timeout: float = 300.0, env: dict[str, str] | None = None
) -> subprocess.CompletedProcess[str]:
    """The real CLI as a user runs it, in a subprocess."""
    return subprocess.run(
        [sys.executable, "-m", "drive_rl", *args],
        capture_output=True,
        text=True,
        cwd=cwd or REPO,
        timeout=timeout,
        env={**os.environ, **(env or {})},
    )


@pytest.fixture
def cli():
    return run_cli


@pytest.fixture
def short_scenario(tmp_path: Path) -> Path:
    """A 5-decision highway-env scenario file in the test's folder."""
    return write_short_scenario(tmp_path)


def plain(x):  # type: ignore[no-untyped-def]
    """Checkpoint state as JSON-able lists and dicts, to compare two runs' states exactly."""
    import numpy as np
    import torch

    if isinstance(x, dict):
        return {str(k): plain(v) for k, v in x.items()}
    if isinstance(x, list | tuple):
        return [plain(v) for v in x]
    if isinstance(x, torch.Tensor | np.ndarray):
        return x.tolist()
    return x


def assert_same_run(straight: Path, split: Path) -> None:
    """Two run directories hold the same final agent, loop state and episode lines."""
    import json

    from drive_rl.training.checkpoint import load_checkpoint

    a = load_checkpoint(straight / "checkpoints" / "latest.pt")
    b = load_checkpoint(split / "checkpoints" / "latest.pt")
    for key in ("agent_state", "loop"):
        assert json.dumps(plain(a[key])) == json.dumps(plain(b[key])), key
    lines = [(straight / "metrics.jsonl").read_text(), (split / "metrics.jsonl").read_text()]
    episodes = [[x for x in t.splitlines() if '"episode"' in x] for t in lines]
    assert episodes[0] == episodes[1]
