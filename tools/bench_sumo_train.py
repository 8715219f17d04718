"""Benchmark: a whole SUMO training command, timed, on one tree or two (issue 29, SUMO item B).

    .venv/bin/python tools/bench_sumo_train.py [--scenario sumo-generated-teacher] [--agent dqn]
        [--envs 2] [--steps 3000] [--before PATH] [--cold]

Runs ``drive-rl train --scenario S --agent A --envs N --steps K --eval-every 0
--eval-episodes 1 --record-every 0 --no-progress`` in a fresh process with this tree's code (and
first with the tree at ``--before``, a checkout of another commit, where given), and prints per
run its wall time, decisions per wall second over the whole command (start-up, the workers'
first maps and warm-ups, the final one-episode evaluation included: what a user waits for) and
the load average before and after, and the CPU seconds of each of its processes (the parent,
its SUMO workers: read from ``/proc`` while it runs), per decision: steadier than wall
time under load, and it shows which process the run waits for.
``--cold`` deletes the generated maps' shared warm-ups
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
sys.path.insert(0, str(REPO))

from tools.paired import cpu_s  # noqa: E402  (after the path)


def _load() -> str:
    return ", ".join(f"{x:.1f}" for x in os.getloadavg())


def _tree_cpu(root: int) -> dict[int, tuple[str, float]]:
    """Every process below ``root`` (and it): its role in the run and CPU seconds so far."""
    found: dict[int, tuple[str, float]] = {}
    parents: dict[int, int] = {}
    for entry in Path("/proc").iterdir():
        if entry.name.isdigit():
            try:
                stat = (entry / "stat").read_text()
            except OSError:
                continue  # it ended meanwhile
            parents[int(entry.name)] = int(stat.rpartition(")")[2].split()[1])
    below = {root}
    grew = True
    while grew:
        grew = False
        for pid, parent in parents.items():
            if parent in below and pid not in below:
                below.add(pid)
                grew = True
    for pid in below:
        try:
            cmdline = Path(f"/proc/{pid}/cmdline").read_bytes().replace(b"\0", b" ").decode()
            found[pid] = (_role(pid, root, parents.get(pid), cmdline), cpu_s(pid))
        except OSError:
            continue
    return found


def _role(pid: int, root: int, parent: int | None, cmdline: str) -> str:
    """The parent (the command), its forkserver and resource tracker, or a worker (an env's
    process, forked by the forkserver: it shows the forkserver's command line)."""
    if pid == root:
        return "parent"
    if "resource_tracker" in cmdline:
        return "resource tracker"
    if parent == root and "forkserver import main" in cmdline:
        return "forkserver"
    return "worker"


def run(tree: Path, args: argparse.Namespace, out: Path) -> tuple[float, dict[int, tuple]]:
    """One whole training command with ``tree``'s code; its wall seconds and, per process of
    it, its role and CPU seconds (read every 0.2 s until it ends: a worker's last 0.2 s
    may be missing)."""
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
    seen: dict[int, tuple[str, float]] = {}
    with subprocess.Popen(
        command, cwd=tree, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE
    ) as process:
        while process.poll() is None:
            seen.update(_tree_cpu(process.pid))
            time.sleep(0.2)
        if process.returncode != 0:
            sys.exit(f"the training command failed:\n{process.stderr.read().decode()[-2000:]}")
    return time.perf_counter() - start, seen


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
            wall, seen = run(tree, args, Path(scratch) / f"run-{n}")
            metrics.append((Path(scratch) / f"run-{n}" / "metrics.jsonl").read_bytes())
            parent = sum(cpu for role, cpu in seen.values() if role == "parent")
            workers = sorted((cpu for role, cpu in seen.values() if role == "worker"), reverse=True)
            total = sum(cpu for _role, cpu in seen.values())
            print(
                f"{label}: {wall:.1f} s wall = {args.steps / wall:.1f} decisions/s "
                f"(load {load} before, {_load()} after); CPU {total:.1f} s in all = "
                f"{1000 * total / args.steps:.2f} ms a decision: the parent {parent:.1f} s "
                f"({1000 * parent / args.steps:.2f} ms a decision), workers "
                + ", ".join(f"{w:.1f}" for w in workers)
                + f" s ({1000 * sum(workers) / args.steps:.2f} ms a decision together)",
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
