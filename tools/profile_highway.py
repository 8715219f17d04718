"""Profile highway DrivingEnv decisions: CPU per decision, then where it goes (cProfile).

    .venv/bin/python tools/profile_highway.py [--scenario highway] [--decisions 600]
        [--repeats 3] [--top 30] [--sort tottime|cumulative] [--no-profile]

What a PPO worker does per decision, less the policy's forward pass: ``env.step`` of the
scenario with a seeded policy (IDLE six times in ten, else a random available maneuver, so
episodes last), an ended episode reset at once with the next seed (resets counted, as in
training). First the CPU milliseconds per decision unprofiled (the best of ``--repeats`` runs
of ``--decisions``: the least disturbed by other load), then one run under cProfile, its top
functions by self time (``tottime``) and by cumulative time. Not a test: the figures depend on
the machine and on what else runs on it.
"""

from __future__ import annotations

import argparse
import cProfile
import os
import pstats
import sys
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))
os.environ.setdefault("SDL_VIDEODRIVER", "dummy")


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scenario", default="highway")
    parser.add_argument("--decisions", type=int, default=600)
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--top", type=int, default=30)
    parser.add_argument("--sort", choices=["tottime", "cumulative"], default=None)
    parser.add_argument("--no-profile", action="store_true", help="the CPU figure only")
    args = parser.parse_args()

    import numpy as np

    from drive_rl.env.driving_env import DrivingEnv

    env = DrivingEnv(args.scenario)

    def play() -> None:
        rng = np.random.default_rng(0)
        _, info = env.reset(seed=0)
        episode = 0
        for _ in range(args.decisions):
            mask = info["action_mask"]
            action = 1 if rng.random() < 0.6 else int(rng.choice(np.flatnonzero(mask)))
            _, _, terminated, truncated, info = env.step(action)
            if terminated or truncated:
                episode += 1
                _, info = env.reset(seed=episode)

    play()  # imports, first reset
    best = float("inf")
    for _ in range(args.repeats):
        start = time.process_time()
        play()
        best = min(best, (time.process_time() - start) / args.decisions)
    load = "/".join(f"{x:.1f}" for x in os.getloadavg())
    print(
        f"{args.scenario}: {best * 1e3:.2f} ms CPU a decision, resets included "
        f"(best of {args.repeats} x {args.decisions}; load {load})"
    )
    if not args.no_profile:
        profile = cProfile.Profile()
        profile.enable()
        play()
        profile.disable()
        stats = pstats.Stats(profile)
        for key in [args.sort] if args.sort else ["tottime", "cumulative"]:
            stats.sort_stats(key).print_stats(args.top)
    env.close()
    return 0


if __name__ == "__main__":
    sys.exit(main())
