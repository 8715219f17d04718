"""Scenarios by name: the shipped ones, ``./scenarios/``, or a file or folder given as a path.

The files themselves are read and validated in ``drive_rl/config.py``; this module only finds them
and imports no simulator, so ``drive-rl scenario list`` stays fast.
"""

from __future__ import annotations

import os
from pathlib import Path

from drive_rl.config import Scenario, load_scenario_file, make_mix
from drive_rl.errors import ScenarioError

SCENARIO_FILE = "scenario.toml"


def scenarios_dir() -> Path:
    """Where the shipped scenarios live: ``$DRIVE_RL_SCENARIOS`` or the repository's folder."""
    env = os.environ.get("DRIVE_RL_SCENARIOS")
    return Path(env) if env else Path(__file__).resolve().parents[2] / "scenarios"


LOCAL_SCENARIOS = Path("scenarios")
"""The working directory's scenario folder, where ``drive-rl scenario new`` writes by default."""


def scenario_paths(root: Path | None = None) -> dict[str, Path]:
    """Scenarios by name in ``root`` (default: the shipped ones): ``NAME.toml`` files and
    ``NAME/scenario.toml`` folders."""
    root = scenarios_dir() if root is None else root
    found: dict[str, Path] = {}
    if root.is_dir():
        for entry in sorted(root.iterdir()):
            if entry.suffix == ".toml" and entry.is_file():
                found[entry.stem] = entry
            elif (entry / SCENARIO_FILE).is_file():
                found[entry.name] = entry / SCENARIO_FILE
    return found


def load_scenario(name_or_path: str | Path) -> Scenario:
    """A shipped scenario by name, or a scenario file, or a folder holding ``scenario.toml``;
    a mix file (``[mix]``), or a comma-separated list of scenarios (an equal mix)."""
    text = str(name_or_path)
    if "," in text and not Path(text).exists():
        entries = [entry.strip() for entry in text.split(",")]
        if not all(entries):
            raise ScenarioError(f"scenario list {text!r}: an empty entry")
        members = [(load_scenario(entry), 1.0) for entry in entries]
        name = "+".join(member.name for member, _ in members)
        return make_mix(name, Path(text), f"a mix of {', '.join(entries)}", members)
    return load_scenario_file(scenario_file(name_or_path), _mix_member)


def _mix_member(entry: str, mix_file: Path) -> Scenario:
    """A scenario a mix file names: a path relative to the mix file's folder, else by name."""
    beside = mix_file.parent / entry
    if beside.exists() and (beside.is_file() or (beside / SCENARIO_FILE).is_file()):
        path = scenario_file(beside)
    else:
        path = scenario_file(entry)
    try:
        return load_scenario_file(path, _nested_mix)
    except _NestedMix:  # (not a ScenarioError: the inner file's prefix is not added to it)
        raise ScenarioError(f"{path} is itself a mix: a mix lists plain scenarios") from None


class _NestedMix(Exception):
    """A mix's scenario is a mix file too."""


def _nested_mix(entry: str, mix_file: Path) -> Scenario:
    raise _NestedMix


def scenario_file(name_or_path: str | Path) -> Path:
    """The file ``load_scenario`` reads: a folder's ``scenario.toml``, a file, a shipped name,
    or the name of one in ./scenarios, in that order."""
    text = str(name_or_path)
    candidate = Path(text)
    if candidate.is_dir():
        return candidate / SCENARIO_FILE
    if candidate.suffix == ".toml" or candidate.is_file():
        return candidate
    shipped = scenario_paths()
    if text in shipped:
        return shipped[text]
    local = local_scenario(text)
    if local is not None:
        return local
    folder = LOCAL_SCENARIOS / text
    if Path(text).name == text and text not in ("", ".", "..") and folder.is_dir():
        return folder.resolve() / SCENARIO_FILE  # read: "no such scenario file", naming it
    known = ", ".join(shipped) or "none"
    raise ScenarioError(
        f"unknown scenario {text!r} (shipped: {known}; none by that name in "
        f"./{LOCAL_SCENARIOS}/; or give a folder or file)"
    )


def local_scenario(name: str) -> Path | None:
    """The scenario file of ``./scenarios/NAME/`` or ``./scenarios/NAME.toml`` (absolute), for a
    bare name that is not shipped: what ``drive-rl scenario new NAME`` wrote is found by name."""
    if name in scenario_paths() or Path(name).name != name or name in ("", ".", ".."):
        return None
    path = scenario_paths(LOCAL_SCENARIOS).get(name)
    return None if path is None else path.resolve()


DEFAULT_SCENARIO = "highway"
