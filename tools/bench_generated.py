"""Time the generated maps of a family, stage by stage, in a fresh cache folder: netgenerate,
randomTrips (with duarouter), the ego's route, and the validation pass
(``map_check.check_map``: sumo runs the warm-up and an episode); then a reset on a map already
built and a map switch.

    .venv/bin/python tools/bench_generated.py [--scenario sumo-generated-urban] [--maps 6]
"""

from __future__ import annotations

import argparse
import os
import resource
import statistics
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scenario", default="sumo-generated-urban")
    parser.add_argument("--maps", type=int, default=6)
    args = parser.parse_args()
    with tempfile.TemporaryDirectory(prefix="bench-maps-") as cache:
        os.environ["DRIVE_RL_CACHE"] = cache
        from drive_rl.env.driving_env import DrivingEnv
        from drive_rl.traffic import generated, map_check
        from drive_rl.traffic.scenario import load_scenario

        family = load_scenario(args.scenario)
        stages: dict[str, list[tuple[float, float]]] = {}  # (wall, CPU of this and its tools)

        def cpu_s() -> float:
            me, tools = (
                resource.getrusage(resource.RUSAGE_SELF),
                resource.getrusage(resource.RUSAGE_CHILDREN),
            )
            return me.ru_utime + me.ru_stime + tools.ru_utime + tools.ru_stime

        def timed(name: str, function):  # type: ignore[no-untyped-def]
            def wrapper(*a, **k):  # type: ignore[no-untyped-def]
                t0, c0 = time.perf_counter(), cpu_s()
                try:
                    return function(*a, **k)
                finally:
                    spent = (time.perf_counter() - t0, cpu_s() - c0)
                    stages.setdefault(name, []).append(spent)

            return wrapper

        generated.run_tool = timed("netgenerate + randomTrips", generated.run_tool)  # type: ignore[assignment]
        generated.ego_route = timed("ego route", generated.ego_route)  # type: ignore[assignment]
        map_check.check_map = timed("validation pass", map_check.check_map)  # type: ignore[assignment]
        totals = []
        for map_seed in range(args.maps):
            t0 = time.perf_counter()
            concrete = generated.map_scenario(family, map_seed)
            totals.append(time.perf_counter() - t0)
            print(f"{time.perf_counter() - t0:6.2f} s  {concrete.description}")
        for name, values in stages.items():
            wall = sum(v[0] for v in values) / args.maps
            cpu = sum(v[1] for v in values) / args.maps
            print(f"{name}: {wall:.2f} s per map ({cpu:.2f} CPU-s)")
        print(f"a new map, all of it: median {statistics.median(totals):.2f} s")
        env = DrivingEnv(family)
        resets: dict[str, list[float]] = {"same map": [], "another map": []}
        try:
            train = 2**31
            seeds = [train + 0, train + 0, train + 1, train + 1, train + 0, train + 2, train + 2]
            last = None
            for seed in seeds:
                t0 = time.perf_counter()
                env.reset(seed=seed)
                kind = "same map" if env.map_seed == last else "another map"
                resets[kind].append(time.perf_counter() - t0)
                last = env.map_seed
        finally:
            env.close()
        for kind, values in resets.items():
            print(f"reset on {kind} (maps built): median {statistics.median(values) * 1000:.0f} ms")
    print(f"load average {os.getloadavg()[0]:.1f} on {os.cpu_count()} cores")
    return 0


if __name__ == "__main__":
    sys.exit(main())
