"""Benchmark: episode resets and decisions/s on a signalised SUMO network, against raw libsumo.

    .venv/bin/python tools/bench_sumo_resets.py [--scenario sumo-grid] [--warmup-s 300]
        [--resets 40] [--decisions 1000] [--runs 5]

Side by side, each part in a fresh process (libsumo starts clean), ``--runs`` times with the
parts interleaved run by run (drift in the machine's load hits all alike); printed: the median
of the runs with their range, wall time and per CPU-second (which other load on the machine
changes less), and the load average before and after:

1. raw libsumo, the usual way: ``simulation.load`` with a new seed, then the whole warm-up
   (``sumo.warmup_s`` of traffic), per reset. What drive-rl did before saved warm-ups, and what
   sumo-rl and hand-written loops do.
2. drive-rl's ``SumoBackend.reset``: a reload from one of ``sumo.warmup_states`` saved warm-ups
   (once each are made) plus 0-9 s of traffic. Reported: the median reset once the states exist,
   and what making them cost.
3. decisions/s of the SUMO ``DrivingEnv`` with a random policy over maneuvers, resets included
   (episodes end as they end: crash, red light, time limit), beside a raw libsumo loop that steps
   the same decision periods with a context subscription per decision and the same reset.

Not a test: figures depend on the machine and on what else runs on it.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))


WARMUP_S: float | None = None  # --warmup-s: the scenario's warm-up replaced


def _scenario(name: str):
    import dataclasses

    from drive_rl.traffic.scenario import load_scenario

    scenario = load_scenario(name)
    if WARMUP_S is not None:
        assert scenario.sumo is not None
        sumo = dataclasses.replace(scenario.sumo, warmup_s=WARMUP_S)
        scenario = dataclasses.replace(scenario, sumo=sumo)
    return scenario


def raw_resets(scenario_name: str, resets: int) -> dict:
    import libsumo as ls

    from drive_rl.traffic.sumo_files import prepare

    scenario = _scenario(scenario_name)
    section = scenario.sumo
    assert section is not None
    inputs = prepare(scenario)
    ls.start(inputs.sumo_args(0, section.step_length_s))
    times, cpu = [], []
    for seed in range(resets):
        start, cpu_start = time.perf_counter(), time.process_time()
        ls.simulation.load(inputs.sumo_args(seed, section.step_length_s)[1:])
        ls.simulation.step(inputs.begin_s + section.warmup_s)
        times.append(time.perf_counter() - start)
        cpu.append(time.process_time() - cpu_start)
    ls.close()
    return {
        "reset_ms": 1000 * statistics.median(times),
        "reset_cpu_ms": 1000 * statistics.median(cpu),
    }


def drive_rl_resets(scenario_name: str, resets: int) -> dict:
    from drive_rl.traffic.sumo import SumoBackend

    scenario = _scenario(scenario_name)
    assert scenario.sumo is not None
    slots = scenario.sumo.warmup_states
    backend = SumoBackend(scenario)
    start = time.perf_counter()
    for slot in range(slots):
        backend.reset(slot)
    making_s = time.perf_counter() - start
    times, cpu = [], []
    for seed in range(slots, slots + resets):
        start, cpu_start = time.perf_counter(), time.process_time()
        backend.reset(seed)
        times.append(time.perf_counter() - start)
        cpu.append(time.process_time() - cpu_start)
    backend.close()
    return {
        "reset_ms": 1000 * statistics.median(times),
        "reset_cpu_ms": 1000 * statistics.median(cpu),
        "making_states_s": making_s,
    }


def env_decisions(scenario_name: str, decisions: int) -> dict:
    import numpy as np

    from drive_rl.env.driving_env import DrivingEnv

    env = DrivingEnv(_scenario(scenario_name))
    assert env.scenario.sumo is not None
    for slot in range(env.scenario.sumo.warmup_states):  # made once per worker: not timed
        env.backend.reset(slot)
    rng = np.random.default_rng(0)
    env.reset(seed=0)
    resets = 0
    start, cpu_start = time.perf_counter(), time.process_time()
    for _ in range(decisions):
        _obs, _r, terminated, truncated, _info = env.step(int(rng.integers(0, 5)))
        if terminated or truncated:
            env.reset()
            resets += 1
    elapsed, cpu = time.perf_counter() - start, time.process_time() - cpu_start
    env.close()
    return {
        "decisions_per_s": decisions / elapsed,
        "decisions_per_cpu_s": decisions / cpu,
        "resets": resets,
    }


def raw_decisions(scenario_name: str, decisions: int) -> dict:
    """The floor: SUMO stepping the same decision periods, a context subscription per decision,
    episodes of the scenario's length, each reset by a reload of one saved state."""
    import libsumo as ls

    from drive_rl.traffic.sumo_files import EGO_ID, EGO_ROUTE_ID, prepare

    scenario = _scenario(scenario_name)
    section = scenario.sumo
    assert section is not None
    inputs = prepare(scenario)
    steps = round(scenario.episode.decision_period_s / section.step_length_s)
    args = inputs.sumo_args(0, section.step_length_s)
    ls.start(args)
    ls.simulation.step(inputs.begin_s + section.warmup_s)
    state = str(Path("/tmp") / "bench-raw-warmup.xml")
    ls.simulation.saveState(state)
    c = ls.constants

    def reset() -> None:
        ls.simulation.load([*args[1:], "--load-state", state])
        ls.route.add(EGO_ROUTE_ID, list(inputs.ego_edges))
        ls.vehicle.add(EGO_ID, EGO_ROUTE_ID, departLane="best", departSpeed="10")
        while EGO_ID not in ls.simulation.getDepartedIDList():
            ls.simulation.step()

    reset()
    in_episode = resets = 0
    start, cpu_start = time.perf_counter(), time.process_time()
    for _ in range(decisions):
        for _ in range(steps):
            ls.simulation.step()
        gone = EGO_ID not in ls.vehicle.getIDList()
        if not gone:
            ls.vehicle.subscribeContext(
                EGO_ID, c.CMD_GET_VEHICLE_VARIABLE, 120.0, [c.VAR_POSITION, c.VAR_SPEED]
            )
            ls.vehicle.getContextSubscriptionResults(EGO_ID)
            ls.vehicle.unsubscribeContext(EGO_ID, c.CMD_GET_VEHICLE_VARIABLE, 120.0)
        in_episode += 1
        if gone or in_episode >= scenario.episode.max_decisions:
            reset()
            in_episode = 0
            resets += 1
    elapsed, cpu = time.perf_counter() - start, time.process_time() - cpu_start
    ls.close()
    return {
        "decisions_per_s": decisions / elapsed,
        "decisions_per_cpu_s": decisions / cpu,
        "resets": resets,
    }


PARTS = {
    "raw_resets": raw_resets,
    "drive_rl_resets": drive_rl_resets,
    "env_decisions": env_decisions,
    "raw_decisions": raw_decisions,
}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scenario", default="sumo-grid")
    parser.add_argument("--warmup-s", type=float, help="replace the scenario's warm-up [s]")
    parser.add_argument("--resets", type=int, default=40)
    parser.add_argument("--decisions", type=int, default=1000)
    parser.add_argument("--runs", type=int, default=5)
    parser.add_argument("--part", choices=sorted(PARTS), help=argparse.SUPPRESS)
    args = parser.parse_args()
    global WARMUP_S
    WARMUP_S = args.warmup_s
    if args.part:  # one part, in this (fresh) process
        count = args.resets if args.part.endswith("resets") else args.decisions
        print(json.dumps(PARTS[args.part](args.scenario, count)))
        return
    load_before = _load()
    results: dict[str, list[dict]] = {part: [] for part in PARTS}
    for _run in range(args.runs):
        for part in PARTS:
            done = subprocess.run(
                [sys.executable, __file__, "--part", part, "--scenario", args.scenario,
                 "--resets", str(args.resets), "--decisions", str(args.decisions),
                 *(["--warmup-s", str(args.warmup_s)] if args.warmup_s is not None else [])],
                capture_output=True, text=True, check=True,
            )  # fmt: skip
            results[part].append(json.loads(done.stdout.strip().splitlines()[-1]))

    def median(part: str, key: str) -> float:
        return statistics.median(r[key] for r in results[part])

    def spread(part: str, key: str) -> str:
        values = sorted(r[key] for r in results[part])
        return f"{values[0]:.0f}-{values[-1]:.0f}"

    warmup = f", warm-up {args.warmup_s:g} s" if args.warmup_s is not None else ""
    print(
        f"scenario {args.scenario}{warmup}: medians of {args.runs} runs (range), "
        f"{args.resets} resets and {args.decisions} decisions per run; {os.cpu_count()} CPUs, "
        f"load average before {load_before}, after {_load()}"
    )
    raw, ours = median("raw_resets", "reset_ms"), median("drive_rl_resets", "reset_ms")
    print(
        f"reset, raw libsumo (load + warm-up): {raw:8.1f} ms ({spread('raw_resets', 'reset_ms')}), "
        f"CPU {median('raw_resets', 'reset_cpu_ms'):.1f} ms"
    )
    print(
        f"reset, drive-rl (saved warm-up):     {ours:8.1f} ms "
        f"({spread('drive_rl_resets', 'reset_ms')}), "
        f"CPU {median('drive_rl_resets', 'reset_cpu_ms'):.1f} ms  ({raw / ours:.1f}x faster; "
        f"making the states once: {median('drive_rl_resets', 'making_states_s'):.1f} s)"
    )
    env, floor = (
        median("env_decisions", "decisions_per_s"),
        median("raw_decisions", "decisions_per_s"),
    )
    print(
        f"decisions/s with resets: DrivingEnv {env:.0f} "
        f"({spread('env_decisions', 'decisions_per_s')}; "
        f"{median('env_decisions', 'resets'):.0f} resets), raw libsumo {floor:.0f} "
        f"({spread('raw_decisions', 'decisions_per_s')}; "
        f"{median('raw_decisions', 'resets'):.0f} resets) = {env / floor:.2f}x"
    )
    env_cpu = median("env_decisions", "decisions_per_cpu_s")
    floor_cpu = median("raw_decisions", "decisions_per_cpu_s")
    print(
        f"  per CPU-second: DrivingEnv {env_cpu:.0f}, raw libsumo {floor_cpu:.0f} "
        f"= {env_cpu / floor_cpu:.2f}x"
    )


def _load() -> str:
    return ", ".join(f"{x:.1f}" for x in os.getloadavg())


if __name__ == "__main__":
    main()
