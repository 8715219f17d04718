"""Profile SUMO DrivingEnv decisions: where a decision's time goes (cProfile).

    .venv/bin/python tools/profile_sumo.py [--scenario sumo-highway] [--decisions 500]
        [--top 25] [--sort tottime|cumulative] [--resets] [--out profile.pstats]

First, unprofiled, the split of a decision's CPU time: inside SUMO's ``simulation.step`` and
everything else (the backend's reads and Python, observation, reward, info), per decision.
Then resets the env (not profiled unless ``--resets``), and profiles ``--decisions`` calls of
``env.step`` with a seeded random policy over maneuvers (an episode that ends is reset, and that
reset is profiled only with ``--resets``). Prints the total, the time per decision, and the top
functions by self time (``tottime``, where the time is spent) and by cumulative time (which of
our functions lead to it). libsumo's own calls show as ``{built-in method ...}`` rows: that is
the time spent inside SUMO.

Not a test: figures depend on the machine and on what else runs on it.
"""

from __future__ import annotations

import argparse
import cProfile
import io
import os
import pstats
import sys
import time
from collections.abc import Callable
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))


def split(scenario: str, decisions: int, seed: int) -> tuple[float, float, float]:
    """CPU seconds per decision (all of ``env.step``, in ``simulation.step``) and wall seconds
    per decision of ``env.step``, resets not counted: no profiler, one wrapper on the step."""
    import numpy as np

    from drive_rl.env.driving_env import DrivingEnv
    from drive_rl.traffic.sumo import _libsumo

    ls = _libsumo()
    # the backend steps through libsumo's compiled function (traffic/sumo.py's _advance),
    # resets through its Python wrapper: both timed
    native = ls.libsumo._libsumo
    simulation, step, native_step = ls.simulation, ls.simulation.step, native.simulation_step
    in_sumo = [0.0]

    def timed(function: Callable[[float], None]) -> Callable[..., None]:
        def timed_step(*args: float) -> None:
            start = time.process_time()
            function(*args)
            in_sumo[0] += time.process_time() - start

        return timed_step

    env = DrivingEnv(scenario)
    rng = np.random.default_rng(seed)
    env.reset(seed=seed)
    cpu = wall = sumo = 0.0
    simulation.step, native.simulation_step = timed(step), timed(native_step)
    try:
        for _ in range(decisions):
            in_sumo[0] = 0.0
            w0, c0 = time.perf_counter(), time.process_time()
            _obs, _r, terminated, truncated, _info = env.step(int(rng.integers(0, 5)))
            cpu += time.process_time() - c0
            wall += time.perf_counter() - w0
            sumo += in_sumo[0]
            if terminated or truncated:
                env.reset()
    finally:
        simulation.step, native.simulation_step = step, native_step
        env.close()
    return cpu / decisions, sumo / decisions, wall / decisions


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scenario", default="sumo-highway")
    parser.add_argument("--decisions", type=int, default=500)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--top", type=int, default=25)
    parser.add_argument("--sort", choices=("tottime", "cumulative", "both"), default="both")
    parser.add_argument("--resets", action="store_true", help="profile episode resets too")
    parser.add_argument("--out", type=Path, help="also write the raw profile (pstats) here")
    args = parser.parse_args()

    import numpy as np

    from drive_rl.env.driving_env import DrivingEnv

    cpu, sumo, wall = split(args.scenario, args.decisions, args.seed)
    print(
        f"unprofiled, per decision: {1000 * cpu:.3f} ms CPU = {1000 * sumo:.3f} in SUMO's "
        f"simulation.step + {1000 * (cpu - sumo):.3f} the rest ({(cpu - sumo) / cpu:.0%}); "
        f"{1000 * wall:.3f} ms wall; load average {_load()}"
    )
    env = DrivingEnv(args.scenario)
    rng = np.random.default_rng(args.seed)
    env.reset(seed=args.seed)
    profile = cProfile.Profile()
    resets = 0
    start = time.perf_counter()
    profile.enable()
    for _ in range(args.decisions):
        _obs, _r, terminated, truncated, _info = env.step(int(rng.integers(0, 5)))
        if terminated or truncated:
            resets += 1
            if not args.resets:
                profile.disable()
            env.reset()
            profile.enable()
    profile.disable()
    elapsed = time.perf_counter() - start
    env.close()

    load = _load()
    print(
        f"scenario {args.scenario}: {args.decisions} decisions, {resets} resets "
        f"({'profiled' if args.resets else 'not profiled'}); {elapsed:.2f} s wall under the "
        f"profiler; load average {load}"
    )
    stats = pstats.Stats(profile)
    total = stats.total_tt  # type: ignore[attr-defined]
    print(f"profiled time {total:.3f} s = {1000 * total / args.decisions:.3f} ms per decision")
    if args.out is not None:
        stats.dump_stats(str(args.out))
    for key in ("tottime", "cumulative") if args.sort == "both" else (args.sort,):
        text = io.StringIO()
        pstats.Stats(profile, stream=text).strip_dirs().sort_stats(key).print_stats(args.top)
        body = text.getvalue()
        print(f"\n--- top {args.top} by {key} ---")
        print(body[body.find("   ncalls") :].rstrip())


def _load() -> str:
    return ", ".join(f"{x:.1f}" for x in os.getloadavg())


if __name__ == "__main__":
    main()
