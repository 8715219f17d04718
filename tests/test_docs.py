"""Documentation that is generated from the code stays in step with it."""

from __future__ import annotations

import runpy
import sys
from pathlib import Path

import pytest

TOOLS = Path(__file__).resolve().parents[1] / "tools"


def test_scenario_keys_doc_lists_every_key_as_the_code_has_it(monkeypatch):
    monkeypatch.setattr(sys, "argv", ["scenario_keys.py", "--check"])
    with pytest.raises(SystemExit) as done:
        runpy.run_path(str(TOOLS / "scenario_keys.py"), run_name="__main__")
    assert done.value.code == 0, "docs/scenario-keys.md is stale: run tools/scenario_keys.py"
