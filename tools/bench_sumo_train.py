"""Benchmark: a whole SUMO training command, timed, on one tree or two (issue 29, SUMO item B).

    .venv/bin/python tools/bench_sumo_train.py [--scenario sumo-generated-teacher] [--agent dqn]
        [--envs 2] [--steps 3000] [--before PATH] [--cold]

Runs ``drive-rl train --scenario S --agent A --envs N --steps K --eval-every 0
--eval-episodes 1 --record-every 0 --no-progress`` in a fresh process with this tree's code (and
first with the tree at ``--before``, a checkout of another commit, where given), and prints per
run its wall time, decisions per wall second over the whole command (start-up, the workers'
first maps and warm-ups, the final one-episode evaluation included: what a user waits for) and
the load average before and after. ``--cold`` deletes the generated maps' shared warm-ups
(``warmup-*.xml`` in the cache folder) before this tree's run, as on a machine that never
trained on these maps; a second run of this tree then finds them (warm). The runs' metrics.jsonl
must be identical (the same episodes and updates); the tool says whether they are.

Not a test: figures depend on the machine and on what else runs on it.
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]


def _load() -> str:
    return ", ".join(f"{x:.1f}" for x in os.getloadavg())


def run(tree: Path, args: argparse.Namespace, out: Path) -> float:
    """One whole training command with ``tree``'s code; its wall seconds."""
    command = [
        sys.executable,
        "-m",
        "drive_rl",
        "train",
        *("--scenario", args.scenario, "--agent", args.agent),
        *("--envs", str(args.envs), "--steps", str(args.steps), "--seed", str(args.seed)),
        *("--eval-every", "0", "--eval-episodes", "1", "--record-every", "0", "--no-progress"),
        *("--out", str(out)),
    ]
    env = {**os.environ, "PYTHONPATH": str(tree)}
    start = time.perf_counter()
    subprocess.run(command, cwd=tree, env=env, check=True, capture_output=True)
    return time.perf_counter() - start


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scenario", default="sumo-generated-teacher")
    parser.add_argument("--agent", default="dqn")
    parser.add_argument("--envs", type=int, default=2)
    parser.add_argument("--steps", type=int, default=3000)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--before", type=Path, help="a checkout of the tree to compare with")
    parser.add_argument("--cold", action="store_true", help="delete shared warm-ups first")
    args = parser.parse_args()

    sys.path.insert(0, str(REPO))
    from drive_rl.traffic.sumo_files import cache_dir

    runs: list[tuple[str, Path]] = []
    if args.before is not None:
        runs.append(("before", args.before.resolve()))
    runs += [("this tree", REPO), ("this tree again", REPO)]
    with tempfile.TemporaryDirectory(prefix="bench-sumo-train-") as scratch:
        metrics = []
        for n, (label, tree) in enumerate(runs):
            if args.cold and tree == REPO and label == "this tree":
                for saved in (cache_dir() / "generated").glob("*/warmup-*.xml"):
                    saved.unlink()
                label += " (cold: shared warm-ups deleted)"
            load = _load()
            wall = run(tree, args, Path(scratch) / f"run-{n}")
            metrics.append((Path(scratch) / f"run-{n}" / "metrics.jsonl").read_bytes())
            print(
                f"{label}: {wall:.1f} s wall = {args.steps / wall:.1f} decisions/s "
                f"(load {load} before, {_load()} after)",
                flush=True,
            )
        same = all(m == metrics[0] for m in metrics)
        print(f"metrics.jsonl {'identical' if same else 'DIFFERENT'} across the runs")
        print(
            f"drive-rl train --scenario {args.scenario} --agent {args.agent} --envs {args.envs} "
            f"--steps {args.steps}; {os.cpu_count()} CPUs"
        )


if __name__ == "__main__":
    main()
