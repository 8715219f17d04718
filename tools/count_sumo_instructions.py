"""Instructions a SUMO DrivingEnv decision executes, counted by valgrind: the machine's load moves
CPU time 20-60 % from run to run on a shared machine; an instruction count does not move.

    .venv/bin/python tools/count_sumo_instructions.py [--scenario sumo-arterial]
        [--decisions 300] [--tree PATH ...]
    .venv/bin/python tools/count_sumo_instructions.py --resets 6 [--scenario sumo-grid]
        [--tree PATH ...]
    .venv/bin/python tools/count_sumo_instructions.py --raw --functions 25 [--scenario S]
        [--decisions 120]
    .venv/bin/python tools/count_sumo_instructions.py --with-resets 600 [--scenario sumo-grid]
        [--tree PATH ...]
    .venv/bin/python tools/count_sumo_instructions.py --parts [--scenario sumo-arterial]
        [--decisions 120] [--tree PATH ...]

For each tree (this checkout unless ``--tree`` names others: another checkout to compare with,
in the same run), a fresh process under ``valgrind --tool=callgrind`` (``PYTHONHASHSEED=0``)
starts the env, resets it with seed 0 and then plays the seeded random maneuvers of
``--decisions`` decisions, stopping early where the first episode ends (no reset is counted),
callgrind's instrumentation switched on for those decisions only; printed per decision: all
of them, those inside SUMO's ``simulation.step`` (its compiled wrapper, inclusive), and the
rest (the backend's reads of libsumo, its snapshot, the observation, shield, reward and info).
A step info carries its snapshot (as in ``tools/bench_sumo.py``'s env loop).

``--raw``: the raw libsumo loop of ``tools/bench_sumo.py`` (its part 1) counted beside the trees
the same way, replaying the maneuvers the first tree's env carried out (after its shield: a
plain run of it first), so that both egos drive alike and SUMO's steps cost the same.
``--cache-sim``: callgrind also simulates the caches and branch predictors (slower): per
decision, the misses in all and inside SUMO's step, and valgrind's estimate of cycles from them:
whether the env's Python makes SUMO's own step slower (its data evicted) beyond its count.
``--functions N``: per decision, the N costliest of libsumo's compiled calls (``_wrap_*``,
inclusive: SUMO's work for that call and its conversion to Python), for each side, and what
is outside all of them (the interpreter running drive-rl's or the loop's Python, numpy): which
reads the raw loop does not make, and what each costs.

``--resets K``: resets instead of decisions, from saved warm-ups (made first, as a worker
does), each tree's ``DrivingEnv.reset`` against the floor of ``tools/bench_sumo_resets.py``
(raw libsumo's reload of the same saved state with the same backend seeds, more traffic and
ego: its part 2), counted for 1 and 1 + K resets; per reset: all, inside SUMO's
``simulation.load``, inside its ``simulation.step`` (the more traffic, the ego's insertion) and
the rest: what drive-rl adds to SUMO's own work beside what the floor adds.

``--with-resets D``: ``tools/bench_sumo_resets.py``'s decisions with resets (its parts 4 and 5):
each tree's env playing ``D`` seeded decisions, episodes reset as they end or after 100
decisions, against the raw loop replaying the very same episodes (the same reloads of saved
warm-ups, as many decision periods of SUMO steps, a context subscription read each), counted
from after the first reset to the end; per decision (its resets included), and per reset and
per decision apart, for each side: that tool's ratio without the machine's load in it.

``--parts``: where a decision's instructions go, part by part, in one process per tree: the
seeded decisions (``env.step``), the backend alone replaying the maneuvers the env carried out
from the same reset (``backend.step``: the same episode), then each of the env's per-decision
functions called on the decisions' snapshots (observation, shield, reward, time to collision,
outcomes, ego frame, lane slots, mask, the step info, building a snapshot), their per-snapshot
caches cleared before each call as ``tools/profile_sumo.py --parts`` does (so the ego frame and
lane slots, shared within a decision, count in each part that uses them); callgrind counts only
inside each part (switched on and off around it, a dump each).

``--jobs N``: how many valgrind processes run at once (1 unless asked: each takes a core for
minutes, and this machine is shared); the counts do not depend on it.

Instructions are not time: a cache miss costs more than an addition, and SUMO's own code has
another mix than Python's. Take the count as the load-independent A/B of one change in the same
run (the same episodes on both trees: ``tools/schedule_fingerprint.py``, the digest tests), and
the timed tools for what it is worth in decisions/s. Needs ``valgrind`` and
``callgrind_annotate``; each run takes minutes (valgrind runs the code 50 times slower).
"""

from __future__ import annotations

import argparse
import os
import re
import shutil
import subprocess
import sys
import tempfile
from collections.abc import Callable, Sequence
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path
from typing import Any

REPO = Path(__file__).resolve().parents[1]
CACHE_SIM = False  # --cache-sim: callgrind simulates the caches and branch predictors too
JOBS = 1  # --jobs: valgrind processes at once (each one takes a core; the machine is shared)
_CACHE_EVENTS = ("I1mr", "D1mr", "D1mw", "ILmr", "DLmr", "DLmw", "Bcm", "Bim")
_STEP = "_wrap_simulation_step"  # libsumo's compiled simulation.step, SUMO's whole step in it
_LOAD = "_wrap_simulation_load"  # ... and its simulation.load (a reset's reload)


def play(scenario: str, decisions: int) -> None:
    """The counted workload, in this process: reset with seed 0, then the seeded decisions of
    the first episode."""
    import numpy as np

    from drive_rl.env.driving_env import DrivingEnv

    env = DrivingEnv(scenario)
    rng = np.random.default_rng(0)
    env.reset(seed=0)
    print("ready", flush=True)  # the counting parent switches the instrumentation on
    sys.stdin.readline()
    played = 0
    for _ in range(decisions):
        _obs, _r, terminated, truncated, _info = env.step(int(rng.integers(0, 5)))
        played += 1
        if terminated or truncated:
            break
    print(f"played {played}", flush=True)  # ... and off
    sys.stdin.readline()
    env.close()


def play_raw(scenario: str, decisions: int, maneuvers: str) -> None:
    """The raw loop's counted workload, in this process: its start (warm-up, ego), then the
    first ``decisions`` of ``maneuvers`` (comma-separated), as the env carried them out."""
    sys.path.insert(0, str(Path(__file__).resolve().parent))
    import bench_sumo as bench

    loop = bench.RawLoop(scenario, 0)
    chosen = [int(m) for m in maneuvers.split(",")][:decisions]
    print("ready", flush=True)  # (as ``play``)
    sys.stdin.readline()
    loop.play(chosen)
    print(f"played {len(chosen)}", flush=True)
    sys.stdin.readline()
    loop.ls.close()


def carried_out(tree: Path, scenario: str, decisions: int) -> str:
    """The maneuvers ``play`` carries out in ``tree`` (after the shield), from a plain run."""
    code = (
        "import numpy as np\n"
        "from drive_rl.env.driving_env import DrivingEnv\n"
        f"env = DrivingEnv({scenario!r}); rng = np.random.default_rng(0); env.reset(seed=0)\n"
        "done = []\n"
        f"for _ in range({decisions}):\n"
        "    _o, _r, term, trunc, info = env.step(int(rng.integers(0, 5)))\n"
        "    done.append(str(info['maneuver']))\n"
        "    if term or trunc: break\n"
        "print('carried ' + ','.join(done))\n"
    )
    done = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, cwd=tree, check=False,
        env={**os.environ, "PYTHONHASHSEED": "0", "PYTHONPATH": str(tree)},
    )  # fmt: skip
    found = re.search(r"^carried (.+)$", done.stdout, re.MULTILINE)
    if done.returncode != 0 or found is None:
        sys.exit(f"{tree}: the env's plain run failed:\n{done.stderr[-2000:]}")
    return found.group(1)


def play_resets(side: str, scenario: str, resets: int, seeds: list[int]) -> None:
    """The counted resets, in this process: the saved warm-ups made and one reset played first
    (not counted), then ``resets`` resets between a "ready" and a "played" line on stdout, each
    waiting for a line on stdin (the counting parent switches callgrind's instrumentation on and
    off there). The env resets with env seeds 100.. and prints the backend seeds they gave; the
    floor replays ``seeds``."""
    sys.path.insert(0, str(Path(__file__).resolve().parent))
    import bench_sumo_resets as bench

    def counted(reset: Callable[[int], object], seeds: Sequence[int]) -> None:
        reset(seeds[0])
        print("ready", flush=True)
        sys.stdin.readline()
        for seed in seeds[1 : resets + 1]:
            reset(seed)

    if side == "raw":
        raw = bench._RawReload(scenario)
        counted(raw.reset, seeds)
        print("played raw", flush=True)
        sys.stdin.readline()
        raw.close()
        return
    env, noted = _env_noting_seeds(bench, scenario)
    counted(lambda seed: env.reset(seed=seed), range(100, 100 + resets + 1))
    print(f"played env {','.join(map(str, noted))}", flush=True)
    sys.stdin.readline()
    env.close()


def _env_noting_seeds(bench: Any, scenario: str) -> tuple[Any, list[int]]:
    """A SUMO DrivingEnv with its saved warm-ups made (as a worker does), and the list its
    backend's resets append their seeds to (for the floor to replay)."""
    from drive_rl.env.driving_env import DrivingEnv

    env = DrivingEnv(bench._scenario(scenario))
    assert env.scenario.sumo is not None and env.backend is not None
    for slot in range(env.scenario.sumo.warmup_states):
        env.backend.reset(slot)
    noted: list[int] = []
    backend_reset = env.backend.reset

    def reset_and_note(seed: int) -> object:
        noted.append(seed)
        return backend_reset(seed)

    env.backend.reset = reset_and_note  # type: ignore[method-assign]
    return env, noted


def play_episodes(side: str, scenario: str, decisions: int, episodes: str) -> None:
    """The counted decisions with resets, in this process, as ``tools/bench_sumo_resets.py``'s
    paired sides play them: the saved warm-ups made and the first reset done first (not
    counted), then between a "ready" and a "played" line the episodes (each but the first
    reset first). The env plays ``decisions`` seeded decisions and prints its episodes (backend
    seed, decisions); the raw loop replays ``episodes`` (that JSON)."""
    import json

    sys.path.insert(0, str(Path(__file__).resolve().parent))
    import bench_sumo_resets as bench

    if side == "raw-episodes":
        raw = bench._RawReload(scenario)
        played = json.loads(episodes)
        raw.reset(played[0][0])
        print("ready", flush=True)
        sys.stdin.readline()
        for i, (seed, count) in enumerate(played):
            if i:
                raw.reset(seed)
            for _ in range(count):
                raw.decide()
        print("played raw", flush=True)
        sys.stdin.readline()
        raw.close()
        return
    import numpy as np

    env, seeds = _env_noting_seeds(bench, scenario)
    rng = np.random.default_rng(0)
    env.reset(seed=0)
    print("ready", flush=True)
    sys.stdin.readline()
    found: list[list[int]] = []
    while sum(count for _seed, count in found) < decisions:
        if found:
            env.reset()
        played = 0
        while played < decisions - sum(count for _seed, count in found):
            _obs, _r, terminated, truncated, _info = env.step(int(rng.integers(0, 5)))
            played += 1
            if terminated or truncated or played >= bench.EPISODE_DECISIONS:
                break
        found.append([seeds[-1], played])
    print(f"played env {json.dumps(found, separators=(',', ':'))}", flush=True)
    sys.stdin.readline()
    env.close()


def play_parts(scenario: str, decisions: int) -> None:
    """``--parts``' counted workload, in this process: each part between a "start NAME" and an
    "end" line on stdout, each line answered on stdin (the parent switches callgrind on and off
    there)."""
    import dataclasses

    import numpy as np

    sys.path.insert(0, str(Path(__file__).resolve().parent))
    import profile_sumo

    from drive_rl.env import outcomes
    from drive_rl.env.driving_env import DrivingEnv
    from drive_rl.types import Maneuver, TrafficSnapshot

    def counted(name: str, call: Callable[[], object]) -> None:
        print(f"start {name}", flush=True)
        sys.stdin.readline()
        call()
        print("end", flush=True)
        sys.stdin.readline()

    env = DrivingEnv(scenario)
    rng = np.random.default_rng(0)
    env.reset(seed=0)
    snapshots: list[TrafficSnapshot] = []
    carried: list[Maneuver] = []

    def decide() -> None:
        for _ in range(decisions):
            _obs, _r, terminated, truncated, info = env.step(int(rng.integers(0, 5)))
            snapshots.append(info["snapshot"])
            carried.append(Maneuver(info["maneuver"]))
            if terminated or truncated:
                break

    counted("env.step", decide)
    env.reset(seed=0)  # the same episode again, for the backend alone
    backend = env.backend
    assert backend is not None
    counted("backend.step", lambda: [backend.step(m) for m in carried])
    caches = profile_sumo.snapshot_caches()
    first = snapshots[0]
    if dataclasses.is_dataclass(first):
        values = {f.name: getattr(first, f.name) for f in dataclasses.fields(first)}
    else:  # a tree where it is a named tuple
        values = first._asdict()  # type: ignore[attr-defined]
    calls = {
        **profile_sumo.part_calls(env.scenario, first),
        "infractions": lambda s: outcomes.infractions(s, stalled=False),
        "action_mask": lambda s: s.action_mask(),
        "the step info (with safe_mask, time_to_collision_s)": lambda s: env._info(
            s, {}, with_snapshot=False
        ),
        "TrafficSnapshot(...) (built)": lambda _s: TrafficSnapshot(**values),
    }

    def each(call: Callable[[TrafficSnapshot], object]) -> Callable[[], None]:
        def run() -> None:
            for snapshot in snapshots:
                for cache in caches:
                    cache.clear()
                call(snapshot)

        return run

    for name, call in calls.items():
        each(call)()  # once uncounted: the interpreter's specialised code, as in a decision
        counted(name, each(call))
    print(f"played {len(snapshots)}", flush=True)
    sys.stdin.readline()
    env.close()


def count_parts(tree: Path, scenario: str, decisions: int, folder: Path) -> list[str]:
    """``--parts`` for one tree: its report's lines."""
    out = folder / "parts.out"
    command = [
        "valgrind", "--tool=callgrind", "--instr-atstart=no", f"--callgrind-out-file={out}",
        sys.executable, __file__, "--one", scenario, "--decisions", str(decisions),
        "--side", "parts",
    ]  # fmt: skip
    environment = {**os.environ, "PYTHONHASHSEED": "0", "PYTHONPATH": str(tree)}
    names: list[str] = []
    played = 0
    with subprocess.Popen(
        command, cwd=tree, env=environment, text=True, stdin=subprocess.PIPE,
        stdout=subprocess.PIPE, stderr=subprocess.DEVNULL,
    ) as run:  # fmt: skip
        assert run.stdin is not None and run.stdout is not None
        for line in run.stdout:
            if line.startswith("start "):
                names.append(line.split(" ", 1)[1].strip())
                _instrument(run.pid, "on")
            elif line.startswith("end"):
                _instrument(run.pid, "off")
                subprocess.run(["callgrind_control", "-d", str(run.pid)], capture_output=True)
            elif line.startswith("played "):
                played = int(line.split()[1])
            else:
                continue
            run.stdin.write("\n")
            run.stdin.flush()
        if run.wait() != 0 or not played:
            sys.exit(f"{tree}: the counted parts failed (exit {run.returncode})")
    dumps = sorted(folder.glob("parts.out.*"), key=lambda f: int(f.suffix[1:]))
    if len(dumps) != len(names):
        sys.exit(f"{tree}: {len(names)} parts but {len(dumps)} callgrind dumps")
    lines = [f"{tree}: {scenario}, {played} decisions; k instructions a decision (a call)"]
    for name, dump in zip(names, dumps, strict=True):
        found = _totals(dump, step_missing=0)
        lines.append(
            f"  {name:52s} {found['total'] / played / 1e3:8.1f}"
            + (
                f"  = {found['step'] / played / 1e3:.1f} in SUMO's simulation.step + "
                f"{(found['total'] - found['step']) / played / 1e3:.1f} the rest"
                if found["step"]
                else ""
            )
        )
    return lines


def count_window(tree: Path, scenario: str, resets: int, out: Path, *extra: str) -> dict[str, Any]:
    """Instructions of ``play_resets``' counted resets alone: callgrind started with its
    instrumentation off (the warm-ups are simulated at valgrind's plain speed), switched on
    between "ready" and "played" (``callgrind_control``)."""
    command = [
        "valgrind", "--tool=callgrind", "--instr-atstart=no", f"--callgrind-out-file={out}",
        sys.executable, __file__, "--one", scenario, "--decisions", str(resets), *extra,
    ]  # fmt: skip
    environment = {**os.environ, "PYTHONHASHSEED": "0", "PYTHONPATH": str(tree)}
    with subprocess.Popen(
        command, cwd=tree, env=environment, text=True, stdin=subprocess.PIPE,
        stdout=subprocess.PIPE, stderr=subprocess.DEVNULL,
    ) as run:  # fmt: skip
        assert run.stdin is not None and run.stdout is not None
        played = ""
        for line in run.stdout:
            if line.startswith("ready"):
                _instrument(run.pid, "on")
                run.stdin.write("\n")
                run.stdin.flush()
            elif line.startswith("played"):
                _instrument(run.pid, "off")
                played = line.strip()
                run.stdin.write("\n")
                run.stdin.flush()
        if run.wait() != 0 or not played:
            sys.exit(f"{tree}: the counted resets failed (exit {run.returncode})")
    return {**_totals(out, step_missing=0), "played": played}


def _instrument(pid: int, state: str) -> None:
    """Switch callgrind's instrumentation of process ``pid`` on or off."""
    subprocess.run(["callgrind_control", "-i", state, str(pid)], capture_output=True, check=True)


def count(tree: Path, scenario: str, decisions: int, out: Path, *extra: str) -> dict[str, Any]:
    """Instructions of one run's decisions under callgrind (``play`` or ``play_raw``, between
    their "ready" and "played" lines: the instrumentation switched on there only): in all,
    inside SUMO's step and load, and the number played. Before, the count was the difference
    of two whole processes (with and without the decisions), and their starts, resets and
    exits differed from run to run by up to 140 k instructions a decision of 120 on the same
    tree."""
    command = [
        "valgrind", "--tool=callgrind", "--instr-atstart=no", f"--callgrind-out-file={out}",
        *(["--cache-sim=yes", "--branch-sim=yes"] if CACHE_SIM else []),
        sys.executable, __file__, "--one", scenario, "--decisions", str(decisions), *extra,
    ]  # fmt: skip
    environment = {**os.environ, "PYTHONHASHSEED": "0", "PYTHONPATH": str(tree)}
    with subprocess.Popen(
        command, cwd=tree, env=environment, text=True, stdin=subprocess.PIPE,
        stdout=subprocess.PIPE, stderr=subprocess.PIPE,
    ) as run:  # fmt: skip
        assert run.stdin is not None and run.stdout is not None and run.stderr is not None
        played = None
        for line in run.stdout:
            if line.startswith("ready"):
                _instrument(run.pid, "on")
            elif line.startswith("played"):
                _instrument(run.pid, "off")
                played = int(line.split()[1])
            else:
                continue
            run.stdin.write("\n")
            run.stdin.flush()
        errors = run.stderr.read()
        if run.wait() != 0 or played is None:
            sys.exit(f"{tree}: the counted run failed:\n{errors[-2000:]}")
    return {**_totals(out), "played": played}


def _totals(out: Path, step_missing: int | None = None) -> dict[str, int]:
    """Instructions of callgrind's output file ``out``: in all, inside SUMO's step and load
    (a run with no step, ``step_missing`` for it; none: a missing step is an error)."""
    report = subprocess.run(
        ["callgrind_annotate", "--inclusive=yes", "--threshold=100", str(out)],
        capture_output=True,
        text=True,
        check=True,
    ).stdout
    found = {
        "total": _instructions(report, "PROGRAM TOTALS"),
        "step": _instructions(report, f"???:{_STEP} ", missing=step_missing),
        "load": _instructions(report, f"???:{_LOAD} ", missing=0),
        **{f"call {name}": int(n.replace(",", "")) for n, name in _WRAPPED.findall(report)},
    }
    if CACHE_SIM:  # the simulated misses, in all and inside SUMO's step
        events = re.search(r"^Events shown:\s+(.+)$", report, re.MULTILINE)
        assert events is not None, "callgrind_annotate's report names no events"
        names = events.group(1).split()
        for where, label in (("total", "PROGRAM TOTALS"), ("step", f"???:{_STEP} ")):
            line = next((x for x in report.splitlines() if label in x), "")
            values = re.sub(r"\([^)]*\)", "", line.split(label.split()[0])[0]).split()
            counts = dict(zip(names, values, strict=False))
            for name in _CACHE_EVENTS:
                found[f"{where} {name}"] = int(counts.get(name, "0").replace(",", "").strip("."))
    return found


_WRAPPED = re.compile(r"^\s*([\d,]+) \([^)]*\)[^?\n]*\?\?\?:_wrap_(\w+) ", re.MULTILINE)
"""A line of callgrind_annotate's inclusive report for one of libsumo's compiled calls (its
first column: instructions)."""


def _instructions(report: str, label: str, missing: int | None = None) -> int:
    for line in report.splitlines():
        if label in line:
            return int(line.split()[0].replace(",", ""))
    if missing is not None:
        return missing
    sys.exit(f"callgrind_annotate's report has no line with {label.strip()!r}")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scenario", default=None, help="sumo-arterial; with --resets sumo-grid")
    parser.add_argument("--decisions", type=int, default=300)
    parser.add_argument("--resets", type=int, default=0, help="count K resets instead")
    parser.add_argument("--tree", type=Path, nargs="+", default=[REPO])
    parser.add_argument("--raw", action="store_true", help="count the raw libsumo loop too")
    parser.add_argument("--functions", type=int, default=0, help="the N costliest libsumo calls")
    parser.add_argument("--cache-sim", action="store_true", help="simulated cache misses too")
    parser.add_argument("--parts", action="store_true", help="count a decision part by part")
    parser.add_argument("--with-resets", type=int, default=0, help="count D decisions, resets in")
    parser.add_argument("--jobs", type=int, default=1, help="valgrind processes at once (1)")
    parser.add_argument("--maneuvers", default="", help=argparse.SUPPRESS)
    parser.add_argument("--episodes", default="", help=argparse.SUPPRESS)
    parser.add_argument("--one", default=None, help=argparse.SUPPRESS)
    parser.add_argument("--side", default=None, help=argparse.SUPPRESS)
    parser.add_argument("--seeds", default="", help=argparse.SUPPRESS)
    args = parser.parse_args()
    global CACHE_SIM, JOBS
    CACHE_SIM, JOBS = args.cache_sim, max(1, args.jobs)
    scenario = args.scenario or (
        "sumo-grid" if args.resets or args.with_resets else "sumo-arterial"
    )
    if args.one is not None:
        # The counted tree's drive_rl (PYTHONPATH) imported first: the tool modules imported
        # below (bench_sumo, profile_sumo) put their own checkout first on sys.path, and the
        # parts of every tree were counted on that checkout's code.
        import drive_rl  # noqa: F401

        if args.side == "raw-loop":
            play_raw(args.one, args.decisions, args.maneuvers)
        elif args.side == "parts":
            play_parts(args.one, args.decisions)
        elif args.side in ("env-episodes", "raw-episodes"):
            play_episodes(args.side, args.one, args.decisions, args.episodes)
        elif args.side is None:
            play(args.one, args.decisions)
        else:
            seeds = [int(s) for s in args.seeds.split(",") if s]
            play_resets(args.side, args.one, args.decisions, seeds)
        return
    for tool in ("valgrind", "callgrind_annotate"):
        if shutil.which(tool) is None:
            sys.exit(f"{tool} not found: this tool counts instructions with valgrind's callgrind")
    if args.resets:
        count_resets(args.tree, scenario, args.resets)
        return
    if args.with_resets:
        count_episodes(args.tree, scenario, args.with_resets)
        return
    if args.parts:
        with ThreadPoolExecutor(JOBS) as runs:
            folders = [Path(tempfile.mkdtemp(prefix="count-parts-")) for _ in args.tree]
            jobs = [
                runs.submit(count_parts, tree.resolve(), scenario, args.decisions, folder)
                for tree, folder in zip(args.tree, folders, strict=True)
            ]
            for job, folder in zip(jobs, folders, strict=True):
                print("\n".join(job.result()))
                shutil.rmtree(folder, ignore_errors=True)
        return
    sides: list[tuple[str, Path, tuple[str, ...]]] = [(str(t), t.resolve(), ()) for t in args.tree]
    if args.raw:
        maneuvers = carried_out(args.tree[0].resolve(), scenario, args.decisions)
        replay = ("--side", "raw-loop", "--maneuvers", maneuvers)
        sides.append(("the raw loop, replaying", args.tree[0].resolve(), replay))
    with tempfile.TemporaryDirectory() as folder, ThreadPoolExecutor(JOBS) as runs:
        jobs = [
            runs.submit(count, tree, scenario, args.decisions, Path(folder) / f"{i}.out", *extra)
            for i, (_name, tree, extra) in enumerate(sides)
        ]
        for (name, _tree, _extra), job in zip(sides, jobs, strict=True):
            found = job.result()
            played = found["played"]
            per = {k: found[k] / played / 1e6 for k in found if k != "played"}
            print(
                f"{name}: {scenario}, {played} decisions (no reset): per decision "
                f"{per['total']:.3f} M instructions = {per['step']:.3f} M in SUMO's "
                f"simulation.step + {per['total'] - per['step']:.3f} M the rest"
            )
            if args.functions:
                _print_calls(per, args.functions)
            if CACHE_SIM:
                _print_misses(per)


def _print_misses(per: dict[str, float]) -> None:
    """A side's simulated misses per decision (``per``: millions), in all and in SUMO's step,
    and valgrind's estimate of cycles from them (KCachegrind's: instructions + 10 per L1 miss
    and per mispredicted branch + 100 per last-level miss)."""
    for where, name in (("total", "in all"), ("step", "in SUMO's simulation.step")):
        l1 = sum(per[f"{where} {e}"] for e in ("I1mr", "D1mr", "D1mw"))
        ll = sum(per[f"{where} {e}"] for e in ("ILmr", "DLmr", "DLmw"))
        branches = per[f"{where} Bcm"] + per[f"{where} Bim"]
        cycles = per[where] + 10 * (l1 + branches) + 100 * ll
        print(
            f"    {name}: L1 misses {l1 * 1e3:.1f} k, last-level {ll * 1e3:.1f} k, "
            f"mispredicted branches {branches * 1e3:.1f} k; estimated {cycles:.3f} M cycles"
        )


def _print_calls(per: dict[str, float], top: int) -> None:
    """The ``top`` costliest libsumo calls of a side's decision (``per``: M instructions)."""
    calls = {k[len("call ") :]: v for k, v in per.items() if k.startswith("call ")}
    outside = per["total"] - sum(calls.values())  # the calls do not nest: libsumo's own API
    ranked = sorted(calls.items(), key=lambda kv: -kv[1])
    for name, m in ranked[:top]:
        print(f"    {m * 1e3:9.1f} k  {name}")
    rest = sum(m for _name, m in ranked[top:])
    print(f"    {rest * 1e3:9.1f} k  the other {max(0, len(ranked) - top)} calls")
    print(f"    {outside * 1e3:9.1f} k  outside libsumo's calls (Python, numpy)")


def count_episodes(trees: list[Path], scenario: str, decisions: int) -> None:
    """``--with-resets``: each tree's env and the raw loop on the same episodes (docstring)."""
    import json

    first = trees[0].resolve()
    probe = subprocess.run(
        [sys.executable, __file__, "--one", scenario, "--side", "env-episodes",
         "--decisions", str(decisions)],
        capture_output=True, text=True, cwd=first, check=False, input="\n\n",
        env={**os.environ, "PYTHONHASHSEED": "0", "PYTHONPATH": str(first)},
    )  # fmt: skip
    noted = re.search(r"^played env (.+)$", probe.stdout, re.MULTILINE)
    if probe.returncode != 0 or noted is None:
        sys.exit(f"{first}: the env's episodes failed:\n{probe.stderr[-2000:]}")
    episodes = noted.group(1)
    resets = len(json.loads(episodes)) - 1
    sides = [(tree.resolve(), "env-episodes") for tree in trees] + [(first, "raw-episodes")]
    with tempfile.TemporaryDirectory() as folder, ThreadPoolExecutor(JOBS) as runs:
        jobs = []
        for i, (tree, side) in enumerate(sides):
            out = Path(folder) / f"{i}.out"
            extra = ("--side", side, "--episodes", episodes)
            jobs.append(runs.submit(count_window, tree, scenario, decisions, out, *extra))
        found = [job.result() for job in jobs]
    for (tree, side), got in zip(sides, found, strict=True):
        if side == "env-episodes" and got["played"] != f"played env {episodes}":
            sys.exit(f"{tree}: the env played other episodes than the first tree's")
    raw = found[-1]
    print(
        f"{scenario}: {decisions} decisions, {resets} resets (episodes of at most 100 "
        f"decisions), the same on every side; M instructions"
    )
    for (tree, side), got in zip(sides, found, strict=True):
        who = f"{tree}: DrivingEnv" if side == "env-episodes" else "raw libsumo, the same episodes"
        per_decision = got["total"] / decisions / 1e6
        print(
            f"{who}: {per_decision:.3f} a decision, resets in ({raw['total'] / got['total']:.3f}x "
            f"the raw loop's rate); in SUMO's simulation.load {got['load'] / resets / 1e6:.1f} a "
            f"reset, in its simulation.step {got['step'] / decisions / 1e6:.3f} a decision, the "
            f"rest {(got['total'] - got['load'] - got['step']) / decisions / 1e6:.3f} a decision"
        )


def count_resets(trees: list[Path], scenario: str, resets: int) -> None:
    """``--resets``: each tree's env resets and the floor's, per reset (see the docstring)."""
    # The env's backend seeds, from a plain run of the first tree, for the floor to replay.
    probe = subprocess.run(
        [sys.executable, __file__, "--one", scenario, "--side", "env", "--decisions", str(resets)],
        capture_output=True, text=True, cwd=trees[0], check=False, input="\n\n",
        env={**os.environ, "PYTHONHASHSEED": "0", "PYTHONPATH": str(trees[0].resolve())},
    )  # fmt: skip
    noted = re.search(r"^played env (.+)$", probe.stdout, re.MULTILINE)
    if probe.returncode != 0 or noted is None:
        sys.exit(f"{trees[0]}: the env's resets failed:\n{probe.stderr[-2000:]}")
    seeds = noted.group(1)
    sides = [(tree.resolve(), "env") for tree in trees] + [(trees[0].resolve(), "raw")]
    with tempfile.TemporaryDirectory() as folder, ThreadPoolExecutor(JOBS) as runs:
        jobs = [
            runs.submit(
                count_window,
                tree,
                scenario,
                resets,
                Path(folder) / f"{i}.out",
                "--side",
                side,
                "--seeds",
                seeds,
            )
            for i, (tree, side) in enumerate(sides)
        ]
        for (tree, side), job in zip(sides, jobs, strict=True):
            found = job.result()
            per = {k: found[k] / resets / 1e6 for k in ("total", "load", "step")}
            who = f"{tree}: DrivingEnv.reset" if side == "env" else "the floor (raw libsumo)"
            print(
                f"{who}, {scenario}, {resets} resets from saved warm-ups: per reset "
                f"{per['total']:.2f} M instructions = {per['load']:.2f} M in SUMO's "
                f"simulation.load + {per['step']:.2f} M in its simulation.step + "
                f"{per['total'] - per['load'] - per['step']:.2f} M the rest"
            )


if __name__ == "__main__":
    main()
