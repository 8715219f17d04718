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


def test_ci_runs_exactly_the_readme_test_command():
    root = TOOLS.parent
    readme = (root / "README.md").read_text(encoding="utf-8")
    block = readme.split("```bash\n", 1)[1].split("```", 1)[0]
    commands = [line for line in block.splitlines() if line and not line.startswith("#")]
    ci = (root / ".ci" / "run").read_text(encoding="utf-8").strip().splitlines()
    assert commands[1] in ci  # README's test command, as written
    assert "HOME=$(mktemp -d)" in commands[1]  # a fresh home
    # and the slow tests after it, with a fresh home too
    assert any("HOME=$(mktemp -d)" in line and "-m slow" in line for line in ci)
