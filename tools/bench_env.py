"""Decisions per second: DrivingEnv on highway-env against raw ``gym.make`` highway-env.

Both run the same configuration (the default ``highway`` scenario: highway-fast-v0, 3 lanes,
20 vehicles, 1 Hz decisions), the same seeds and the same random maneuvers, interleaved in one
process so machine noise hits both alike. Prints the median of several runs and the ratio.

    .venv/bin/python tools/bench_env.py [--decisions 600] [--runs 5]
"""

from __future__ import annotations

import argparse
import os
import statistics
import time

os.environ.setdefault("SDL_VIDEODRIVER", "dummy")

import gymnasium as gym
import highway_env  # noqa: F401
import numpy as np

import drive_rl  # noqa: F401
from drive_rl.traffic.highway import validate_highway_config
from drive_rl.traffic.scenario import load_scenario


def run(env: gym.Env, decisions: int, seed: int) -> float:
    rng = np.random.default_rng(seed)
    env.reset(seed=seed)
    start = time.perf_counter()
    for _ in range(decisions):
        _, _, terminated, truncated, _ = env.step(int(rng.integers(5)))
        if terminated or truncated:
            env.reset()
    return decisions / (time.perf_counter() - start)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--decisions", type=int, default=600)
    parser.add_argument("--runs", type=int, default=5)
    parser.add_argument("--scenario", default="highway")
    args = parser.parse_args()

    scenario = load_scenario(args.scenario)
    assert scenario.highway is not None
    config = validate_highway_config(scenario.highway, scenario)
    config.pop("observation")  # the raw peer computes highway-env's own observation, as users do
    raw = gym.make(scenario.highway.env_id, config=config)
    ours = gym.make("drive_rl/Driving-v0", scenario=args.scenario)
    rates: dict[str, list[float]] = {"raw highway-env": [], "DrivingEnv": []}
    for i in range(args.runs):
        rates["raw highway-env"].append(run(raw, args.decisions, seed=i))
        rates["DrivingEnv"].append(run(ours, args.decisions, seed=i))
    medians = {name: statistics.median(values) for name, values in rates.items()}
    for name, values in rates.items():
        print(
            f"{name:<16} median {medians[name]:7.1f} decisions/s  runs "
            + " ".join(f"{v:.1f}" for v in values)
        )
    ratio = medians["DrivingEnv"] / medians["raw highway-env"]
    print(
        f"ratio DrivingEnv / raw: {ratio:.2f}  (target >= 0.95) "
        f"[{args.scenario}: {scenario.highway.env_id}, {args.decisions} decisions x {args.runs}]"
    )


if __name__ == "__main__":
    main()
