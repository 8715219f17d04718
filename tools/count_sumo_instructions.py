"""Instructions a SUMO DrivingEnv decision executes, counted by valgrind: the machine's load moves
CPU time 20-60 % from run to run on a shared machine; an instruction count does not move.

    .venv/bin/python tools/count_sumo_instructions.py [--scenario sumo-arterial]
        [--decisions 300] [--tree PATH ...]

For each tree (this checkout unless ``--tree`` names others: another checkout to compare with,
in the same run), two fresh processes under ``valgrind --tool=callgrind`` (``PYTHONHASHSEED=0``):
one starts the env and resets it with seed 0, the other does the same and then plays the
seeded random maneuvers of ``--decisions`` decisions, stopping early where the first episode
ends (no reset is counted). Their difference is the decisions' instructions; printed per
decision: all of them, those inside SUMO's ``simulation.step`` (its compiled wrapper, inclusive),
and the rest (the backend's reads of libsumo, its snapshot, the observation, shield, reward and
info). A step info carries its snapshot (as in ``tools/bench_sumo.py``'s env loop).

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
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
_STEP = "_wrap_simulation_step"  # libsumo's compiled simulation.step, SUMO's whole step in it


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


def count(tree: Path, scenario: str, decisions: int, out: Path) -> tuple[int, int, int]:
    """(instructions in all, inside SUMO's step, decisions played) of one run under callgrind."""
    command = [
        "valgrind", "--tool=callgrind", f"--callgrind-out-file={out}",
        sys.executable, __file__, "--one", scenario, "--decisions", str(decisions),
    ]  # fmt: skip
    environment = {**os.environ, "PYTHONHASHSEED": "0", "PYTHONPATH": str(tree)}
    done = subprocess.run(
        command, capture_output=True, text=True, cwd=tree, env=environment, check=False
    )
    played = re.search(r"^played (\d+)$", done.stdout, re.MULTILINE)
    if done.returncode != 0 or played is None:
        sys.exit(f"{tree}: the counted run failed:\n{done.stderr[-2000:]}")
    report = subprocess.run(
        ["callgrind_annotate", "--inclusive=yes", str(out)],
        capture_output=True,
        text=True,
        check=True,
    ).stdout
    total = _instructions(report, "PROGRAM TOTALS")
    step = _instructions(report, f"???:{_STEP} ")
    return total, step, int(played.group(1))


def _instructions(report: str, label: str) -> int:
    for line in report.splitlines():
        if label in line:
            return int(line.split()[0].replace(",", ""))
    sys.exit(f"callgrind_annotate's report has no line with {label.strip()!r}")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scenario", default="sumo-arterial")
    parser.add_argument("--decisions", type=int, default=300)
    parser.add_argument("--tree", type=Path, nargs="+", default=[REPO])
    parser.add_argument("--one", default=None, help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.one is not None:
        play(args.one, args.decisions)
        return
    for tool in ("valgrind", "callgrind_annotate"):
        if shutil.which(tool) is None:
            sys.exit(f"{tool} not found: this tool counts instructions with valgrind's callgrind")
    with tempfile.TemporaryDirectory() as folder, ThreadPoolExecutor() as runs:
        jobs = {
            (tree, n): runs.submit(
                count, tree.resolve(), args.scenario, n, Path(folder) / f"{i}-{n}.out"
            )
            for i, tree in enumerate(args.tree)
            for n in (0, args.decisions)
        }
        for tree in args.tree:
            total_0, step_0, _ = jobs[(tree, 0)].result()
            total, step, played = jobs[(tree, args.decisions)].result()
            all_m = (total - total_0) / played / 1e6
            step_m = (step - step_0) / played / 1e6
            print(
                f"{tree}: {args.scenario}, {played} decisions (no reset): per decision "
                f"{all_m:.3f} M instructions = {step_m:.3f} M in SUMO's simulation.step + "
                f"{all_m - step_m:.3f} M the rest"
            )


if __name__ == "__main__":
    main()
