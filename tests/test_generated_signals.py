"""Generated maps' signal timing and phase layout (``[sumo.generate] green_s``, ``tls_layouts``).

Issue 27: a policy trained on generated grids stood through a 12 s green on a real net it never
saw; the generated static programs' greens were never shorter than 21 s, nor ever long enough to
read a green's countdown as "far". Real netgenerate builds the maps, real sumo checks them.
"""

from __future__ import annotations

import re
from pathlib import Path

import pytest
import sumolib  # type: ignore[import-untyped]
from conftest import REPO

from drive_rl.errors import ScenarioError
from drive_rl.traffic.generated import NET_FILE, ROUTE_FILE, map_scenario, recipe
from drive_rl.traffic.scenario import load_scenario

TINY = REPO / "tests" / "data" / "generated-tiny"
_SIGNAL_KEYS = 'green_s = [6, 12]\ntls_layouts = ["incoming"]\nsignal_types = ["static"]\n'


def _family(folder: Path, keys: str) -> Path:
    """generated-tiny with more ``[sumo.generate]`` keys (its table is the file's last)."""
    (folder / "scenario.toml").write_text((TINY / "scenario.toml").read_text() + keys)
    return folder


def test_generated_signals_have_the_green_and_layout_asked_for_and_the_same_for_the_seed(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    family = load_scenario(_family(tmp_path, _SIGNAL_KEYS))
    monkeypatch.setenv("DRIVE_RL_CACHE", str(tmp_path / "a"))
    built = map_scenario(family, 0)  # built, and checked by the validation pass
    assert any(p.name.startswith("checked-") for p in built.folder.iterdir())
    assert family.sumo is not None and family.sumo.generate is not None
    plan = recipe(family.sumo.generate, 0, 1.0, 1.0)
    assert plan.green_s is not None and 6 <= plan.green_s <= 12
    assert plan.tls_layout == "incoming"
    assert f"{plan.green_s} s greens (incoming)" in built.description
    net = sumolib.net.readNet(str(built.folder / NET_FILE), withPrograms=True)
    junctions = 0
    for tls in net.getTrafficLights():
        approach = {index: lane.getEdge().getID() for lane, _out, index in tls.getConnections()}
        for program in tls.getPrograms().values():
            phases = program.getPhases()
            greens = [p for p in phases if "G" in p.state or "g" in p.state]
            yellows = [p for p in phases if "y" in p.state]
            # every green as drawn, each followed by netgenerate's yellow
            assert {p.duration for p in greens if "y" not in p.state} == {plan.green_s}
            assert len(yellows) >= len(greens)
            arms = set(approach.values())
            if len(arms) == 4:  # a junction of the grid (the fringe's turnarounds have one arm)
                junctions += 1
                # "incoming": each green serves one approach, so four greens, not two
                assert len(greens) == 4
                for phase in greens:
                    served = {approach[i] for i, c in enumerate(phase.state) if c in "gG"}
                    assert len(served) == 1
                # the offsets are drawn in the program's own cycle (a half or a quarter of it)
                cycle = sum(p.duration for p in phases)
                assert float(program._offset) in (0.0, cycle / 4, cycle / 2)
    assert junctions == 9  # the 3x3 grid
    first = {name: (built.folder / name).read_bytes() for name in (NET_FILE, ROUTE_FILE)}
    monkeypatch.setenv("DRIVE_RL_CACHE", str(tmp_path / "b"))  # from nothing again
    again = map_scenario(family, 0)
    assert {name: (again.folder / name).read_bytes() for name in first} == first


def test_a_family_without_the_signal_keys_keeps_its_recipes_and_cache_folders(
    tmp_path: Path,
) -> None:
    plain = load_scenario(TINY)
    timed = load_scenario(_family(tmp_path, _SIGNAL_KEYS.replace("signal_types", "#")))
    assert plain.sumo is not None and plain.sumo.generate is not None
    assert timed.sumo is not None and timed.sumo.generate is not None
    for seed in range(4):
        old = recipe(plain.sumo.generate, seed, 300.0, 45.0)
        new = recipe(timed.sumo.generate, seed, 300.0, 45.0)
        # a recipe without them is named as before the keys existed: the same cache folder
        assert old.green_s is None and old.tls_layout is None
        assert old.key_text() == repr(old) and "green_s" not in old.key_text()
        # the keys are drawn after every other one: the rest of the recipe stays the seed's
        assert repr(new) == repr(old)
        assert new.key_text() != old.key_text()
        assert "--tls.green.time" in new.netgenerate_args("x.net.xml")
        assert "--tls.cycle.time" in old.netgenerate_args("x.net.xml")
    # the cycle's line is the one of the recipes before (the digest of the map's folder)
    assert re.search(r"signals \d+ s, ", recipe(plain.sumo.generate, 0, 1.0, 1.0).describe())


@pytest.mark.parametrize(
    ("keys", "message"),
    [
        ('tls_layouts = ["diagonal"]\n', r"generate\.tls_layouts\[0\]: 'diagonal' is not one"),
        ("green_s = [2, 8]\n", r"generate\.green_s: \[2, 8\] must be a range within \[4, 180\]"),
        ("green_s = [20, 8]\n", r"sumo\.generate\.green_s: \[20, 8\] must be a range"),
    ],
)
def test_a_bad_signal_key_is_one_line_naming_it(tmp_path: Path, keys: str, message: str) -> None:
    with pytest.raises(ScenarioError, match=message):
        load_scenario(_family(tmp_path, keys))
