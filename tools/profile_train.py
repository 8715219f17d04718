"""Where a ``drive-rl train`` command's parent spends its time, phase by phase.

Runs ``python -m drive_rl train ARGS`` in this process with timers around the phases of a run
(wall seconds and this process's CPU seconds each): the imports before the command, the
forkserver's start, building the agent, the training pool, the first resets, the parent's
waits on the workers, acting, learning (``observe``), the step bookkeeping, the evaluation
(its pool, its episodes), the recordings, checkpoints, the learning curve, closing the pools.
What is left of the command's time is the rest of the loop. With ``--cprofile FILE`` the
parent is also profiled (pstats file; it slows the Python-heavy parts).

    .venv/bin/python tools/profile_train.py -- --scenario highway --agent dqn --steps 3000 \\
        --envs 2 --seed 0 --out /tmp/run --no-progress
"""

from __future__ import annotations

import argparse
import functools
import os
import sys
import time
from collections import defaultdict
from collections.abc import Callable
from typing import Any

STARTED = time.perf_counter()
TOTALS: dict[str, list[float]] = defaultdict(lambda: [0.0, 0.0, 0])  # wall, cpu, calls
_ACTIVE: list[str] = []


def timed(name: str, function: Callable[..., Any]) -> Callable[..., Any]:
    """``function`` with its wall and CPU seconds added to ``TOTALS[name]`` (an outer timed
    phase's own figures include it: nested phases are shown indented by their caller)."""

    @functools.wraps(function)
    def wrapper(*args: Any, **kwargs: Any) -> Any:
        wall, cpu = time.perf_counter(), time.process_time()
        _ACTIVE.append(name)
        try:
            return function(*args, **kwargs)
        finally:
            _ACTIVE.pop()
            entry = TOTALS[name]
            entry[0] += time.perf_counter() - wall
            entry[1] += time.process_time() - cpu
            entry[2] += 1

    return wrapper


def patch(owner: Any, attribute: str, name: str) -> None:
    setattr(owner, attribute, timed(name, getattr(owner, attribute)))


def install() -> None:
    from drive_rl.agents.dqn import DQN
    from drive_rl.training import local_pool, pool, run, train
    from drive_rl.training.loop import EpisodeLoop
    from drive_rl.viz import curves, recording

    patch(train, "start_workers_early", "forkserver start")
    patch(DQN, "__init__", "agent built")
    patch(local_pool.LocalPoolMaker, "training_pool", "training pool started")
    patch(local_pool.LocalPoolMaker, "pool", "evaluation pool started")
    patch(EpisodeLoop, "start", "first resets")
    patch(local_pool, "_await_answers", "waits on the workers")
    patch(pool.BasePool, "reset", "resets (the parent waits)")
    patch(DQN, "act", "act")
    patch(DQN, "observe", "observe (learning)")
    patch(DQN, "_gradient_step", "gradient steps")
    patch(EpisodeLoop, "record_step", "step bookkeeping (metrics, hooks)")
    patch(EpisodeLoop, "take_step", "take_step (obs, resets)")
    patch(run.Run, "_evaluate", "evaluation")
    patch(run.Run, "_checkpoint", "checkpoints")
    patch(recording, "write_episode", "recordings written")
    patch(recording.RunRecording, "write", "train.rrd curves")
    patch(curves, "plot_learning_curve", "learning curve")
    patch(local_pool.LocalPool, "close", "pools closed")
    patch(run.Run, "drive", "run.drive (all of the run)")


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--cprofile", default=None, help="write the parent's pstats here")
    parser.add_argument("train_args", nargs=argparse.REMAINDER)
    args = parser.parse_args()
    train_args = [a for a in args.train_args if a != "--"]
    before = time.perf_counter(), time.process_time()
    from drive_rl import cli

    install()
    imports = time.perf_counter() - before[0], time.process_time() - before[1]
    profiler = None
    if args.cprofile:
        import cProfile

        profiler = cProfile.Profile()
        profiler.enable()
    wall, cpu = time.perf_counter(), time.process_time()
    sys.argv = ["drive-rl", "train", *train_args]
    try:
        code = cli.main()
    except SystemExit as stop:
        code = stop.code if isinstance(stop.code, int) else 1
    command = time.perf_counter() - wall, time.process_time() - cpu
    if profiler is not None:
        profiler.disable()
        profiler.dump_stats(args.cprofile)
    print(f"\nload average {'/'.join(f'{x:.1f}' for x in os.getloadavg())}", file=sys.stderr)
    print(f"{'phase':<40} {'wall s':>8} {'CPU s':>8} {'calls':>7}", file=sys.stderr)
    print(
        f"{'imports (cli, the patched modules)':<40} {imports[0]:8.2f} {imports[1]:8.2f}",
        file=sys.stderr,
    )
    for name, (w, c, n) in TOTALS.items():
        print(f"{name:<40} {w:8.2f} {c:8.2f} {n:7d}", file=sys.stderr)
    print(f"{'the whole command':<40} {command[0]:8.2f} {command[1]:8.2f}", file=sys.stderr)
    return int(code or 0)


if __name__ == "__main__":
    sys.exit(main())
