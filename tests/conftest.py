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
