"""Issue 22's corpus of bad inputs, each through the real CLI: ``tests/data/bad/cases.toml``.

Every case must exit with code 2 and print one line on stderr that names the file, key or value,
with no traceback, leaving no run directory or output behind and a tampered run directory exactly
as it was. Most run in this process (``drive_rl.cli.main``, fd 2 captured); the ones marked
``subprocess`` run as a user runs them, where worker processes and fd 2 matter. Then the
checkpoint behaviours a kill leaves to the next run (stale temp files, a newer step file, a
corrupt newest file, the default and wall-clock intervals) and a worker refused while starting.
"""

from __future__ import annotations

import os
import pickle
import re
import shlex
import shutil
import subprocess
import sys
import tomllib
from pathlib import Path
from typing import Any

import pytest

from drive_rl.cli import main

DATA = Path(__file__).resolve().parent / "data"
BAD = DATA / "bad"
ROOT = DATA.parents[1]
CASES: list[dict[str, Any]] = tomllib.loads((BAD / "cases.toml").read_text())["case"]
TINY = "--steps 4 --eval-episodes 0 --record-every 0 --no-progress --out {tmp}/out"


def _case_id(case: dict[str, Any]) -> str:
    words = [w for w in case["cmd"].split() if not w.startswith("{tiny")]
    name = "-".join(Path(w).stem if "/" in w else w.lstrip("-") for w in words)
    tampers = case.get("tamper", [])
    for tamper in [tampers] if isinstance(tampers, dict) else tampers:
        name += "-" + "-".join(k for k in tamper if k != "file")
    return re.sub(r"[^A-Za-z0-9_.-]+", "", name)[:80]


IDS = [f"{i:02d}-{_case_id(c)}" for i, c in enumerate(CASES)]


@pytest.fixture(scope="module")
def trained_run(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """One tiny real run (highway, DQN, 20 decisions, checkpoints at 10 and 20)."""
    run = tmp_path_factory.mktemp("trained") / "run"
    code = main(
        [
            "train",
            *f"--steps 20 --checkpoint-every 10 --eval-episodes 0 --record-every 0 --no-progress "
            f"--out {run}".split(),
        ]
    )
    assert code == 0
    return run


@pytest.fixture(scope="module")
def sumo_cache(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """One netconvert cache for the module (each network compiled once), outside the repo."""
    return tmp_path_factory.mktemp("cache")


def _tree(root: Path) -> dict[str, tuple[int, int]]:
    if not root.exists():
        return {}
    return {
        str(p.relative_to(root)): (p.stat().st_size, p.stat().st_mtime_ns)
        for p in sorted(root.rglob("*"))
        if p.is_file()
    }


class _Evil:
    """A pickle that would run code when unpickled without weights_only."""

    def __init__(self, marker: Path) -> None:
        self.marker = marker

    def __reduce__(self) -> tuple[Any, tuple[str]]:
        return os.system, (f"touch {shlex.quote(str(self.marker))}",)


def _tamper(
    run: Path, tamper: dict[str, Any] | list[dict[str, Any]], marker: Path, places: dict[str, Path]
) -> None:
    if isinstance(tamper, list):
        for step in tamper:
            _tamper(run, step, marker, places)
        return
    if "create" in tamper:
        (run / tamper["file"]).write_text(tamper["create"])
        return
    for path in sorted(run.glob(tamper["file"])):
        if "sub" in tamper:
            pattern, replacement = tamper["sub"]
            replacement = replacement.format(**places)
            text, n = re.subn(pattern, replacement, path.read_text())
            assert n == 1, (pattern, path)
            path.write_text(text)
        elif "append" in tamper:
            path.write_text(path.read_text() + tamper["append"])
        elif "write" in tamper:
            path.write_text(tamper["write"])
        elif tamper.get("delete"):
            path.unlink()
        elif "truncate" in tamper:
            path.write_bytes(path.read_bytes()[: tamper["truncate"]])
        elif tamper.get("pickled_code"):
            path.write_bytes(pickle.dumps(_Evil(marker)))
        elif "reshape" in tamper:  # one network tensor of another shape, as torch writes it
            import torch

            state = torch.load(path, weights_only=True)
            network, name, shape = tamper["reshape"]
            state["agent_state"][network][name] = torch.zeros(shape)
            torch.save(state, path)
        else:
            raise AssertionError(f"unknown tamper {tamper}")


@pytest.mark.parametrize("case", CASES, ids=IDS)
def test_bad_input_is_refused_in_one_line(
    case, trained_run, sumo_cache, tmp_path, monkeypatch, capfd
) -> None:
    work = tmp_path / "work"
    work.mkdir()
    run = tmp_path / "run"
    shutil.copytree(trained_run, run)
    marker = tmp_path / "pwned"
    places = {"bad": BAD, "sumo_bad": DATA / "sumo_bad", "tmp": work, "run": run}
    # a FIFO (a read would wait for a writer forever) and a scenario over the size cap
    places["fifo"] = tmp_path / "fifo.toml"
    os.mkfifo(places["fifo"])
    places["big"] = tmp_path / "big.toml"
    places["big"].write_text('name = "big"\n' + "# padding\n" * 120_000)
    if "tamper" in case:
        _tamper(run, case["tamper"], marker, places)
    before = _tree(run)
    data_before = _tree(BAD)
    text = case["cmd"].replace("{tiny}", TINY)
    argv = [word.format(**places) for word in shlex.split(text)]
    # the SUMO tools' cache and HOME (matplotlib keeps its font cache there) in tmp folders
    cache, home = sumo_cache, tmp_path / "home"
    if case.get("subprocess"):
        env = {**os.environ, "DRIVE_RL_CACHE": str(cache), "HOME": str(home)}
        done = subprocess.run(
            [sys.executable, "-m", "drive_rl", *argv],
            cwd=work,
            env=env,
            capture_output=True,
            text=True,
            timeout=120,
            check=False,
        )
        code, stderr = done.returncode, done.stderr
    else:
        monkeypatch.chdir(work)
        monkeypatch.setenv("DRIVE_RL_CACHE", str(cache))
        monkeypatch.setenv("HOME", str(home))
        capfd.readouterr()
        code = main(argv)
        stderr = capfd.readouterr().err
    lines = stderr.strip().splitlines()
    if case.get("started"):
        lines = [line for line in lines if not line.startswith("training ")]
    assert code == 2, stderr
    assert "Traceback" not in stderr
    assert len(lines) == 1, stderr
    assert lines[0].startswith("drive-rl: error: "), stderr
    assert case["expect"] in lines[0], (case["expect"], lines[0])
    for text in case.get("once", []):  # a prefix said twice (a wrapped error wrapped again)
        assert lines[0].count(text) == 1, (text, lines[0])
    # nothing left behind: no run directory, no output, the run and the corpus as they were
    assert list(work.iterdir()) == [], list(work.iterdir())
    assert _tree(run) == before
    assert _tree(BAD) == data_before
    assert not marker.exists()


def test_a_local_scenario_folder_without_its_file_is_named(tmp_path, monkeypatch, capfd) -> None:
    """``--scenario NAME`` where ./scenarios/NAME/ holds SUMO files but no scenario.toml: the
    error names that file (before: "unknown scenario 'NAME'" and the shipped list, as if the
    folder were not there)."""
    folder = tmp_path / "scenarios" / "half-done"
    folder.mkdir(parents=True)
    (folder / "traffic.rou.xml").write_text("<routes/>\n")
    monkeypatch.chdir(tmp_path)
    for argv in (
        ["scenario", "check", "half-done"],
        ["train", "--scenario", "half-done", *TINY.split()],
    ):
        capfd.readouterr()
        assert main([word.format(tmp=tmp_path) for word in argv]) == 2
        lines = capfd.readouterr().err.strip().splitlines()
        assert lines == [
            f"drive-rl: error: {folder.resolve() / 'scenario.toml'}: no such scenario file"
        ]
    assert sorted(p.name for p in tmp_path.iterdir()) == ["scenarios"]


def test_a_scenario_file_with_a_byte_order_mark_is_read(tmp_path) -> None:
    """A scenario saved by an editor that writes a UTF-8 byte-order mark reads as without one
    (before: "invalid TOML: Invalid statement (at line 1, column 1)")."""
    from drive_rl.traffic.scenario import load_scenario

    shipped = ROOT / "scenarios" / "sumo-arterial" / "scenario.toml"
    folder = tmp_path / "arterial"
    shutil.copytree(shipped.parent, folder)
    (folder / "scenario.toml").write_bytes(b"\xef\xbb\xbf" + shipped.read_bytes())
    marked = load_scenario(folder)
    plain = load_scenario(shipped.parent)
    assert (marked.name, marked.sumo, marked.safety) == (plain.name, plain.sumo, plain.safety)


# --- what a kill leaves for the next run ----------------------------------------------------------
def _train(*args: str) -> int:
    return main(["train", "--eval-episodes", "0", "--record-every", "0", "--no-progress", *args])


def test_resume_removes_stale_temp_files_and_takes_the_newest_complete_checkpoint(
    trained_run, tmp_path
) -> None:
    from drive_rl.training.checkpoint import load_checkpoint
    from drive_rl.training.rundir import run_checkpoint

    run = tmp_path / "run"
    shutil.copytree(trained_run, run)
    folder = run / "checkpoints"
    # a kill between writing step-20.pt and replacing latest.pt: latest.pt is still the 10 one,
    # and a kill during another write left its temp file
    shutil.copy(folder / "step-10.pt", folder / "latest.pt")
    (folder / ".latest.pt.tmp-99999").write_bytes(b"half a checkpoint")
    _, path, state = run_checkpoint(run)
    assert (path.name, state["loop"]["decisions"]) == ("step-20.pt", 20)
    assert _train("--resume", str(run), "--steps", "30") == 0
    assert not list(folder.glob(".*.tmp-*"))
    assert load_checkpoint(folder / "latest.pt")["loop"]["decisions"] == 30


def test_a_corrupt_newest_checkpoint_falls_back_to_the_previous(trained_run, tmp_path, capfd):
    from drive_rl.training.rundir import run_checkpoint

    run = tmp_path / "run"
    shutil.copytree(trained_run, run)
    folder = run / "checkpoints"
    for name in ("latest.pt", "step-20.pt"):
        (folder / name).write_bytes((folder / name).read_bytes()[:5000])
    capfd.readouterr()
    _, path, state = run_checkpoint(run)
    assert path.name == "step-10.pt"
    assert state["loop"]["decisions"] == 10
    assert "latest.pt is not a complete checkpoint" in capfd.readouterr().err


def test_a_runs_checkpoints_folder_names_its_newest_checkpoint(trained_run) -> None:
    """``drive-rl eval RUN/checkpoints`` is ``eval RUN`` (before: "not a run directory ... (no
    checkpoints/)", pointing at the very folder that holds them)."""
    from drive_rl.training.rundir import run_checkpoint

    run_dir, path, state = run_checkpoint(trained_run / "checkpoints")
    assert run_dir == trained_run and path == run_checkpoint(trained_run)[1]
    assert state["loop"]["decisions"] == 20


def test_train_resume_takes_a_runs_checkpoints_folder_as_eval_does(trained_run, tmp_path) -> None:
    """``train --resume RUN/checkpoints`` continues RUN, as ``eval RUN/checkpoints`` evaluates
    it (both through ``rundir.run_checkpoint``); a stopped run's folder before its first
    checkpoint too (``checkpoints/`` then holds nothing: its ``config.toml`` is the run)."""
    from drive_rl.training.checkpoint import load_checkpoint

    run = tmp_path / "run"
    shutil.copytree(trained_run, run)
    assert _train("--resume", str(run / "checkpoints"), "--steps", "30") == 0
    assert load_checkpoint(run / "checkpoints" / "latest.pt")["loop"]["decisions"] == 30
    assert not (run / "checkpoints" / "checkpoints").exists()
    unstarted = tmp_path / "unstarted"
    unstarted.mkdir()
    shutil.copy(trained_run / "config.toml", unstarted / "config.toml")
    (unstarted / "checkpoints").mkdir()
    assert _train("--resume", str(unstarted / "checkpoints"), "--steps", "10") == 0
    assert load_checkpoint(unstarted / "checkpoints" / "latest.pt")["loop"]["decisions"] == 10


def test_default_checkpoint_interval_is_a_tenth_of_a_short_budget(tmp_path) -> None:
    from drive_rl.training.checkpoint import default_checkpoint_every

    assert default_checkpoint_every(3000) == 300
    assert default_checkpoint_every(10**6) == 5000
    assert default_checkpoint_every(5) == 1
    run = tmp_path / "run"
    assert _train("--steps", "30", "--out", str(run)) == 0
    names = {p.name for p in (run / "checkpoints").iterdir()}
    assert {"step-3.pt", "step-15.pt", "step-30.pt", "latest.pt"} <= names


def test_a_slow_run_checkpoints_by_wall_time_too(tmp_path, monkeypatch) -> None:
    import drive_rl.training.checkpoint as checkpoint

    monkeypatch.setattr(checkpoint, "CHECKPOINT_WALL_S", 0.0)  # every decision is "minutes later"
    run = tmp_path / "run"
    assert _train("--steps", "5", "--checkpoint-every", "1000", "--out", str(run)) == 0
    names = {p.name for p in (run / "checkpoints").iterdir()}
    assert {f"step-{n}.pt" for n in range(1, 6)} <= names


_REFUSED_IN_THE_WORKER = """
from pathlib import Path

if __name__ == "__main__":
    import sys
    import threading
    import warnings

    from drive_rl.config import parse_scenario
    from drive_rl.errors import UserError
    from drive_rl.training.local_pool import LocalPool

    stop = threading.Event()

    def importing() -> None:  # as matplotlib's import in the outputs' warm-up thread does
        while not stop.is_set():
            with warnings.catch_warnings():
                stop.wait(0.0005)

    if sys.argv[1:] == ["thread"]:
        threading.Thread(target=importing, daemon=True).start()
    # past every check of the parent (built here, not read from a file): the workers refuse it
    data = {"name": "x", "backend": "highway", "highway": {"env_id": "parking-v0"}}
    pool = LocalPool(parse_scenario(data, Path("x.toml")), 2)
    try:
        pool.reset({0: 1, 1: 2})
    except UserError as error:
        print("refused:", error)
    finally:
        stop.set()
        pool.close()
"""


@pytest.mark.parametrize("beside", ["", "thread"])
def test_a_worker_refused_while_starting_reports_one_line_through_the_pool(
    tmp_path, beside: str
) -> None:
    """``thread``: another thread enters and leaves ``warnings.catch_warnings`` meanwhile, as
    the outputs' warm-up does (matplotlib's import): the worker's traceback, which gymnasium
    logs as a warning, reached stderr in a CI run through the restored warning printer."""
    script = tmp_path / "start.py"
    script.write_text(_REFUSED_IN_THE_WORKER)
    done = subprocess.run(
        [sys.executable, str(script), *([beside] if beside else [])],
        capture_output=True,
        text=True,
        timeout=120,
        check=False,
    )
    assert done.returncode == 0, done.stderr
    assert "refused: x.toml: highway.env_id: 'parking-v0' is not one of" in done.stdout
    assert done.stderr.strip() == "", done.stderr


def test_resuming_a_run_whose_scenario_file_moved_names_the_run(tmp_path, monkeypatch, capfd):
    """A run trained on a scenario file that has since moved: the error says it is the run's
    scenario and how to go on (before: "no such scenario file", as for a mistyped --scenario)."""
    mine = tmp_path / "mine.toml"
    mine.write_text((ROOT / "scenarios" / "highway.toml").read_text())
    monkeypatch.chdir(tmp_path)
    assert _train("--scenario", str(mine), "--steps", "4", "--out", str(tmp_path / "run")) == 0
    mine.rename(tmp_path / "moved.toml")
    capfd.readouterr()
    assert main(["train", "--resume", str(tmp_path / "run"), "--steps", "8"]) == 2
    lines = capfd.readouterr().err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("drive-rl: error: "), lines
    assert f"config.toml: run.scenario: {mine} is gone" in lines[0]
    assert "put it back there to resume" in lines[0]
