"""Instructions a SUMO DrivingEnv decision executes, counted by valgrind: the machine's load moves
CPU time 20-60 % from run to run on a shared machine; an instruction count does not move.

    .venv/bin/python tools/count_sumo_instructions.py [--scenario sumo-arterial]
        [--decisions 300] [--tree PATH ...]
    .venv/bin/python tools/count_sumo_instructions.py --resets 6 [--scenario sumo-grid]
        [--tree PATH ...]

For each tree (this checkout unless ``--tree`` names others: another checkout to compare with,
in the same run), two fresh processes under ``valgrind --tool=callgrind`` (``PYTHONHASHSEED=0``):
one starts the env and resets it with seed 0, the other does the same and then plays the
seeded random maneuvers of ``--decisions`` decisions, stopping early where the first episode
ends (no reset is counted). Their difference is the decisions' instructions; printed per
decision: all of them, those inside SUMO's ``simulation.step`` (its compiled wrapper, inclusive),
and the rest (the backend's reads of libsumo, its snapshot, the observation, shield, reward and
info). A step info carries its snapshot (as in ``tools/bench_sumo.py``'s env loop).

``--resets K``: resets instead of decisions, from saved warm-ups (made first, as a worker
does), each tree's ``DrivingEnv.reset`` against the floor of ``tools/bench_sumo_resets.py``
(raw libsumo's reload of the same saved state with the same backend seeds, more traffic and
ego: its part 2), counted for 1 and 1 + K resets; per reset: all, inside SUMO's
``simulation.load``, inside its ``simulation.step`` (the more traffic, the ego's insertion) and
the rest: what drive-rl adds to SUMO's own work beside what the floor adds.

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
    played = 0
    for _ in range(decisions):
        _obs, _r, terminated, truncated, _info = env.step(int(rng.integers(0, 5)))
        played += 1
        if terminated or truncated:
            break
    env.close()
    print(f"played {played}")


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
    counted(lambda seed: env.reset(seed=seed), range(100, 100 + resets + 1))
    print(f"played env {','.join(map(str, noted))}", flush=True)
    sys.stdin.readline()
    env.close()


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
    """Instructions of one run under callgrind: in all, inside SUMO's step and load, and what
    the run printed last (``played ...``)."""
    command = [
        "valgrind", "--tool=callgrind", f"--callgrind-out-file={out}",
        sys.executable, __file__, "--one", scenario, "--decisions", str(decisions), *extra,
    ]  # fmt: skip
    environment = {**os.environ, "PYTHONHASHSEED": "0", "PYTHONPATH": str(tree)}
    done = subprocess.run(
        command, capture_output=True, text=True, cwd=tree, env=environment, check=False
    )
    played = re.search(r"^played (.+)$", done.stdout, re.MULTILINE)
    if done.returncode != 0 or played is None:
        sys.exit(f"{tree}: the counted run failed:\n{done.stderr[-2000:]}")
    return {**_totals(out), "played": played.group(1)}


def _totals(out: Path, step_missing: int | None = None) -> dict[str, int]:
    """Instructions of callgrind's output file ``out``: in all, inside SUMO's step and load
    (a run with no step, ``step_missing`` for it; none: a missing step is an error)."""
    report = subprocess.run(
        ["callgrind_annotate", "--inclusive=yes", str(out)],
        capture_output=True,
        text=True,
        check=True,
    ).stdout
    return {
        "total": _instructions(report, "PROGRAM TOTALS"),
        "step": _instructions(report, f"???:{_STEP} ", missing=step_missing),
        "load": _instructions(report, f"???:{_LOAD} ", missing=0),
    }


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
    parser.add_argument("--one", default=None, help=argparse.SUPPRESS)
    parser.add_argument("--side", default=None, help=argparse.SUPPRESS)
    parser.add_argument("--seeds", default="", help=argparse.SUPPRESS)
    args = parser.parse_args()
    scenario = args.scenario or ("sumo-grid" if args.resets else "sumo-arterial")
    if args.one is not None:
        if args.side is None:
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
    with tempfile.TemporaryDirectory() as folder, ThreadPoolExecutor() as runs:
        jobs = {
            (tree, n): runs.submit(
                count, tree.resolve(), scenario, n, Path(folder) / f"{i}-{n}.out"
            )
            for i, tree in enumerate(args.tree)
            for n in (0, args.decisions)
        }
        for tree in args.tree:
            before, after = jobs[(tree, 0)].result(), jobs[(tree, args.decisions)].result()
            played = int(after["played"])
            all_m = (after["total"] - before["total"]) / played / 1e6
            step_m = (after["step"] - before["step"]) / played / 1e6
            print(
                f"{tree}: {scenario}, {played} decisions (no reset): per decision "
                f"{all_m:.3f} M instructions = {step_m:.3f} M in SUMO's simulation.step + "
                f"{all_m - step_m:.3f} M the rest"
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
    with tempfile.TemporaryDirectory() as folder, ThreadPoolExecutor() as runs:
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
