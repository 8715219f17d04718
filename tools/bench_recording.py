"""Benchmark: rollout time with and without episode recording, on highway-env and SUMO.

Each backend runs the same seeded episodes (a cautious random policy: SLOWER or IDLE mostly, a
random available maneuver 30% of the time, so episodes run to their time limit like a trained
policy's rather than ending in an early crash) two ways: no recorder, and
``EpisodeRecorder(every=1)`` (every episode recorded, as evaluation does). Figures:

- wall: the whole rollout's wall-clock time (noisy on a shared machine; modes are interleaved
  per round and the best of ``--rounds`` is kept);
- hooks: the time spent inside the recorder's calls (step appends + the file written at episode
  end), measured around each call, as a share of the rollout without recording. This is the
  cost the recorder adds and is much less noisy;
- at every=K: the hooks' share when only every K-th training episode is recorded (the other
  episodes cost one dict lookup per step), i.e. hooks % / K, for training's default K.

Usage: ``.venv/bin/python tools/bench_recording.py [--episodes 10] [--rounds 2] [--every 50]``
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np

from drive_rl.types import Maneuver

SCENARIOS = ("highway", "sumo-highway")


class _Timed:
    """Wraps a hook and adds up the seconds spent in its calls."""

    def __init__(self, hook: Any) -> None:
        self.hook = hook
        self.seconds = 0.0

    def __getattr__(self, name: str) -> Any:
        method = getattr(self.hook, name)

        def timed(*args: Any) -> Any:
            t0 = time.perf_counter()
            try:
                return method(*args)
            finally:
                self.seconds += time.perf_counter() - t0

        return timed


def rollout(env: Any, hook: Any, seeds: list[int]) -> tuple[float, int]:
    """Episodes on ``seeds``; (wall seconds, decisions)."""
    decisions = 0
    t0 = time.perf_counter()
    road = env.road() if hook is not None else None
    for episode, seed in enumerate(seeds):
        rng = np.random.default_rng(seed)
        _, info = env.reset(seed=seed)
        slower = int(Maneuver.SLOWER)
        if hook is not None:
            if road is None or episode == 0:
                road = env.road()
            hook.episode_start(0, episode, road, info)
        while True:
            mask = info["action_mask"]
            if rng.random() < 0.3:
                action = int(rng.choice(np.flatnonzero(mask)))
            else:
                action = slower if mask[slower] else int(Maneuver.IDLE)
            _, reward, terminated, truncated, info = env.step(action)
            decisions += 1
            if hook is not None:
                hook.step(0, action, float(reward), info, {"q_values": rng.normal(size=5)})
            if terminated or truncated:
                break
        if hook is not None:
            hook.episode_end(0, episode, {})
    return time.perf_counter() - t0, decisions


def bench(scenario: str, episodes: int, rounds: int, every: int) -> dict[str, Any]:
    from drive_rl.env.driving_env import DrivingEnv
    from drive_rl.viz.recording import EpisodeRecorder

    env = DrivingEnv(scenario)
    seeds = list(range(100, 100 + episodes))
    best: dict[str, float] = {}
    hook_s: dict[str, float] = {}
    decisions = 0
    try:
        rollout(env, None, seeds[:1])  # warm-up: imports, first simulator start
        with tempfile.TemporaryDirectory() as scratch:
            warm = EpisodeRecorder(Path(scratch) / "warm", 1, scenario, "warm")
            rollout(env, warm, seeds[:1])
            for r in range(rounds):
                for mode in ("none", "every=1"):
                    hook = None
                    if mode != "none":
                        hook = _Timed(
                            EpisodeRecorder(Path(scratch) / f"{mode}-{r}", 1, scenario, "bench")
                        )
                    wall_s, decisions = rollout(env, hook, seeds)
                    best[mode] = min(best.get(mode, float("inf")), wall_s)
                    if hook is not None:
                        hook_s[mode] = min(hook_s.get(mode, float("inf")), hook.seconds)
    finally:
        env.close()
    return {"scenario": scenario, "decisions": decisions, "wall_s": best, "hook_s": hook_s}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--episodes", type=int, default=10)
    parser.add_argument("--rounds", type=int, default=2)
    parser.add_argument("--every", type=int, default=50, help="training's recording period")
    parser.add_argument("--scenarios", nargs="*", default=list(SCENARIOS))
    args = parser.parse_args()
    rows = [bench(s, args.episodes, args.rounds, args.every) for s in args.scenarios]
    print(
        f"{args.episodes} episodes per case, best of {args.rounds} rounds (cautious random policy)"
    )
    header = (
        f"{'scenario':<14} {'decisions':>9} {'mode':<9} {'rollout s':>9} "
        f"{'wall +%':>8} {'hooks s':>8} {'hooks %':>8} {'ms/episode':>10} "
        f"{f'at every={args.every}':>14}"
    )
    print(header)
    print("-" * len(header))
    for row in rows:
        base = row["wall_s"]["none"]
        for mode, wall_s in row["wall_s"].items():
            if mode == "none":
                print(f"{row['scenario']:<14} {row['decisions']:>9} {mode:<9} {wall_s:>9.2f}")
                continue
            hooks = row["hook_s"][mode]
            print(
                f"{'':<14} {'':>9} {mode:<9} {wall_s:>9.2f} "
                f"{100 * (wall_s - base) / base:>+7.1f}% {hooks:>8.3f} "
                f"{100 * hooks / base:>7.2f}% {1000 * hooks / args.episodes:>10.1f} "
                f"{100 * hooks / base / args.every:>13.2f}%"
            )


if __name__ == "__main__":
    main()
