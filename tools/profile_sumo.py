"""Profile SUMO DrivingEnv decisions: where a decision's time goes (cProfile).

    .venv/bin/python tools/profile_sumo.py [--scenario sumo-highway] [--decisions 500]
        [--top 25] [--sort tottime|cumulative] [--resets] [--out profile.pstats] [--parts]
        [--cold [--tree PATH ... [--rounds 3]]]

First, unprofiled, the split of a decision's CPU time: inside SUMO's ``simulation.step`` and
everything else (the backend's reads and Python, observation, reward, info), per decision.
Then resets the env (not profiled unless ``--resets``), and profiles ``--decisions`` calls of
``env.step`` with a seeded random policy over maneuvers (an episode that ends is reset, and that
reset is profiled only with ``--resets``). Prints the total, the time per decision, and the top
functions by self time (``tottime``, where the time is spent) and by cumulative time (which of
our functions lead to it). libsumo's own calls show as ``{built-in method ...}`` rows: that is
the time spent inside SUMO.

``--parts``: instead, the env's own per-decision functions (observation, shield, ego frame,
lane slots, reward terms, time to collision) timed one by one on the snapshots of ``--decisions``
seeded decisions, their per-snapshot caches cleared before each call: CPU microseconds a call,
the best of 9 passes (run it with ``PYTHONPATH`` on two trees to compare them).

``--cold``: instead, the env's reward terms, shield checks and observation timed as they run in
``env.step``, right after SUMO's steps (cold: SUMO's data and code in the caches), and the same
calls on the same arguments again right after the step (warm), the snapshot's caches cleared
first, in the step's order: the median microseconds of each and their ratio. What an
instruction count does not show (docs/benchmarks.md, "Why the timed ratio is below the
instruction ratio"). Also, in the step only: the whole step, the backend's step and the step
info, each less the time inside SUMO's ``simulation.step`` (what the env adds to SUMO's work, as
it runs). ``--tree A B ...`` with ``--cold``: a fresh process per checkout and round
(``--rounds``, seeds 0, 1, ...), the checkouts taking turns, and the median over rounds of each
row: two trees compared in one run, under the same load.

Not a test: figures depend on the machine and on what else runs on it.
"""

from __future__ import annotations

import argparse
import cProfile
import io
import math
import os
import pstats
import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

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


def snapshot_caches() -> list[list]:
    """The env's per-snapshot caches (where the tree has them: an older one may lack some),
    to clear before each call of a part, so that each call does its whole work."""
    from drive_rl.env import ego_frame, metrics, observation

    return [
        getattr(module, name, [])
        for module, name in (
            (ego_frame, "_last"),
            (observation, "_last_slots"),
            (metrics, "_last_ahead"),
        )
    ]


def part_calls(config: Any, before: Any) -> dict[str, Callable[[Any], object]]:
    """The env's pure per-decision functions of a snapshot, by label, for scenario ``config``
    (the reward's previous snapshot: ``before``)."""
    from drive_rl.env import ego_frame, metrics, observation, reward, safety

    obs, period_s = config.observation, config.episode.decision_period_s
    return {
        "observe (with the ego frame, lane slots)": lambda s: observation.observe(s, obs),
        "safe_mask (with the ego frame, lane slots)": lambda s: safety.safe_mask(
            s, config.safety, obs
        ),
        "ego_frame": ego_frame.ego_frame,
        "lane_neighbours (with the ego frame)": lambda s: observation.lane_neighbours(
            s, obs.lane_width_m, obs.range_m
        ),
        "reward_terms": lambda s: reward.reward_terms(s, before, period_s, config.reward),
        "time_to_collision_s": metrics.time_to_collision_s,
    }


def cold(scenario: str, decisions: int, seed: int) -> dict[str, list[float]]:
    """``--cold``: the env's per-decision functions timed in the step and again warm; and, in
    the step only, the whole step, the backend's step and the step info, each less the time
    inside SUMO's ``simulation.step``. Medians [us] by row, as (cold, warm or NaN)."""
    import statistics

    import numpy as np

    from drive_rl.env import driving_env
    from drive_rl.env.driving_env import DrivingEnv
    from drive_rl.traffic.sumo import _libsumo

    names = ("reward_terms", "safe_maneuvers", "observe")  # in the order env.step calls them
    originals = {name: getattr(driving_env, name) for name in names}
    in_step: dict[str, list[float]] = {name: [] for name in names}
    warm: dict[str, list[float]] = {name: [] for name in names}
    last_call: dict[str, tuple[Any, ...]] = {}
    clock = time.perf_counter
    whole = {STEP_REST: [], BACKEND_REST: [], INFO: []}  # in the step only
    native = _libsumo().libsumo._libsumo
    native_step = native.simulation_step
    in_sumo = [0.0]

    def sumo_step(*args: float) -> None:
        start = clock()
        native_step(*args)
        in_sumo[0] += clock() - start

    def timed(name: str) -> Callable[..., Any]:
        function = originals[name]

        def call(*args: Any) -> Any:
            start = clock()
            found = function(*args)
            in_step[name].append(clock() - start)
            last_call[name] = args
            return found

        return call

    env = DrivingEnv(scenario)
    rng = np.random.default_rng(seed)
    env.reset(seed=seed)
    assert env.backend is not None
    backend_step, info = env.backend.step, env._info
    backend_spent, info_spent = [0.0], [0.0]

    def timed_backend(*args: Any, **kwargs: Any) -> Any:
        start = clock()
        found = backend_step(*args, **kwargs)
        backend_spent[0] += clock() - start
        return found

    def timed_info(*args: Any, **kwargs: Any) -> Any:
        start = clock()
        found = info(*args, **kwargs)
        info_spent[0] += clock() - start
        return found

    caches = snapshot_caches()
    for name in names:
        setattr(driving_env, name, timed(name))
    native.simulation_step = sumo_step
    env.backend.step, env._info = timed_backend, timed_info  # type: ignore[method-assign]
    try:
        for _ in range(decisions):
            last_call.clear()
            in_sumo[0] = backend_spent[0] = info_spent[0] = 0.0
            start = clock()
            _obs, _r, terminated, truncated, _info = env.step(int(rng.integers(0, 5)))
            spent = clock() - start
            whole[STEP_REST].append(spent - in_sumo[0])
            whole[BACKEND_REST].append(backend_spent[0] - in_sumo[0])
            whole[INFO].append(info_spent[0])
            for cache in caches:
                cache.clear()
            for name in names:
                if name in last_call:
                    start = clock()
                    originals[name](*last_call[name])
                    warm[name].append(clock() - start)
            if terminated or truncated:
                env.reset()
    finally:
        for name, function in originals.items():
            setattr(driving_env, name, function)
        native.simulation_step = native_step
        del env.backend.step, env._info
        env.close()
    found = {
        name: [1e6 * statistics.median(in_step[name]), 1e6 * statistics.median(warm[name])]
        for name in names
        if in_step[name] and warm[name]
    }
    found.update({name: [1e6 * statistics.median(v), math.nan] for name, v in whole.items()})
    return found


STEP_REST = "env.step less SUMO's steps"
BACKEND_REST = "backend.step less SUMO's steps"
INFO = "the step info (_info)"


def print_cold(scenario: str, decisions: int, found: dict[str, list[float]]) -> None:
    print(
        f"scenario {scenario}: {decisions} decisions, wall us a call (median): in env.step "
        f"(cold) and again right after it (warm); load average {_load()}"
    )
    for name, (cold_us, warm_us) in found.items():
        if math.isnan(warm_us):
            print(f"  {name} (in the step only) {cold_us:8.1f}")
        else:
            print(
                f"  {name:16s} cold {cold_us:8.1f}  warm {warm_us:8.1f}  = {cold_us / warm_us:.1f}x"
            )


def cold_trees(trees: list[Path], scenario: str, decisions: int, rounds: int) -> None:
    """``--cold --tree A B ...``: a fresh process per tree and round (seeds 0, 1, ...), the
    trees taking turns in each round; per tree, the median over rounds of each row's median."""
    import json
    import statistics
    import subprocess

    rows: dict[Path, list[dict[str, list[float]]]] = {tree: [] for tree in trees}
    for round_ in range(rounds):
        order = trees if round_ % 2 == 0 else trees[::-1]
        for tree in order:
            done = subprocess.run(
                [sys.executable, __file__, "--cold", "--json", "--scenario", scenario,
                 "--decisions", str(decisions), "--seed", str(round_),
                 "--checkout", str(tree.resolve())],
                capture_output=True, text=True, check=False, cwd=tree,
            )  # fmt: skip
            if done.returncode != 0:
                sys.exit(f"{tree}: --cold failed:\n{done.stderr[-2000:]}")
            found = json.loads(done.stdout.strip().splitlines()[-1])
            where = found.pop("drive_rl")
            if not where[0].startswith(str(tree.resolve())):
                sys.exit(f"{tree}: the run imported another checkout's drive_rl: {where[0]}")
            rows[tree].append(found)
    print(
        f"scenario {scenario}: {rounds} rounds x {decisions} decisions (seeds 0..{rounds - 1}), "
        f"the trees in turns; medians over rounds of the wall us a call; load average {_load()}"
    )
    names = list(rows[trees[0]][0])
    print(f"  {'':32s} " + "  ".join(f"{str(t)[-24:]:>24s}" for t in trees))
    for name in names:
        cells = []
        for tree in trees:
            cold_us = statistics.median(r[name][0] for r in rows[tree] if name in r)
            warm = [r[name][1] for r in rows[tree] if name in r]
            warm_us = statistics.median(warm) if warm else math.nan
            text = f"{cold_us:.1f}" + ("" if math.isnan(warm_us) else f" (warm {warm_us:.1f})")
            cells.append(f"{text:>24s}")
        print(f"  {name:32s} " + "  ".join(cells))


def parts(scenario: str, decisions: int, seed: int) -> None:
    """``--parts``: CPU microseconds per call of the env's pure per-decision functions."""
    import numpy as np

    from drive_rl.env.driving_env import DrivingEnv

    env = DrivingEnv(scenario)
    rng = np.random.default_rng(seed)
    env.reset(seed=seed)
    snapshots = []
    for _ in range(decisions):
        _obs, _r, terminated, truncated, info = env.step(int(rng.integers(0, 5)))
        snapshots.append(info["snapshot"])
        if terminated or truncated:
            env.reset()
    env.close()
    caches = snapshot_caches()

    def timed(call: Callable[..., object]) -> float:
        best = math.inf
        for _ in range(9):
            spent = 0.0
            for snapshot in snapshots:
                for cache in caches:
                    cache.clear()
                start = time.process_time()
                call(snapshot)
                spent += time.process_time() - start
            best = min(best, spent)
        return 1e6 * best / len(snapshots)

    rows = part_calls(env.scenario, snapshots[0])
    others = sum(len(s.others) for s in snapshots) / len(snapshots)
    print(
        f"scenario {scenario}: {len(snapshots)} snapshots, {others:.1f} other vehicles each; "
        f"CPU us a call (best of 9 passes); load average {_load()}"
    )
    for label, call in rows.items():
        print(f"  {label:44s} {timed(call):8.2f}")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scenario", default="sumo-highway")
    parser.add_argument("--decisions", type=int, default=500)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--top", type=int, default=25)
    parser.add_argument("--sort", choices=("tottime", "cumulative", "both"), default="both")
    parser.add_argument("--resets", action="store_true", help="profile episode resets too")
    parser.add_argument("--out", type=Path, help="also write the raw profile (pstats) here")
    parser.add_argument(
        "--parts", action="store_true", help="time the env's own functions one by one instead"
    )
    parser.add_argument(
        "--cold",
        action="store_true",
        help="time the env's functions as they run in the step and again warm, instead",
    )
    parser.add_argument(
        "--tree", type=Path, nargs="+", help="with --cold: these checkouts, in turns (fresh each)"
    )
    parser.add_argument("--rounds", type=int, default=3, help="with --cold --tree: rounds")
    parser.add_argument("--json", action="store_true", help=argparse.SUPPRESS)
    parser.add_argument("--checkout", type=Path, help=argparse.SUPPRESS)  # --tree's runs
    args = parser.parse_args()
    if args.checkout is not None:  # before drive_rl's first import: that checkout's
        sys.path.insert(0, str(args.checkout))
    if args.parts:
        parts(args.scenario, args.decisions, args.seed)
        return
    if args.cold and args.tree:
        cold_trees(args.tree, args.scenario, args.decisions, args.rounds)
        return
    if args.cold:
        found = cold(args.scenario, args.decisions, args.seed)
        if args.json:
            import json

            import drive_rl

            print(json.dumps({**found, "drive_rl": [drive_rl.__file__, math.nan]}))
        else:
            print_cold(args.scenario, args.decisions, found)
        return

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
