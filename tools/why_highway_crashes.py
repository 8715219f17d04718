"""What kind of collisions does a checkpoint drive into on a highway-env scenario? Drive it
greedily with the scenario's shield only judging (it replaces nothing, so the traffic is that of
``--shield off``) and sort every collision into one of three kinds, each split by whether the
judge failed one of the last two picks (docs/generalisation-log.md, "Steadier learning"):

- a lane change (LANE_LEFT or LANE_RIGHT) among the last two picks;
- boxed in: SLOWER unavailable (the ego at its lowest target speed, 20 m/s on highway-fast-v0)
  behind an own-lane leader slower than that target, where the judge's fallback passes IDLE
  because nothing else is left;
- in lane otherwise.

Each lane change is also split by where the car the ego hit (the nearest one at the collision)
was when the ego picked a lane change among the last three decisions: two lanes over, on the far
side of the lane the ego moved to ("the lane beyond": it changed into the same lane at the same
time; the judge's ``watch_lane_beyond`` checks it), or elsewhere.

``--approach K`` also counts the collisions where the judge failed one of the last K picks
(the approach: a judge with ``trap_horizon_s`` fails keeping the lane while a lane is still
open), and at how many decisions of all the episodes the judge passed only lane changes
(every available keep-lane maneuver failed, one lane change passed: what the trap check asks).

    .venv/bin/python tools/why_highway_crashes.py RUN/checkpoints/step-N.pt [MORE ...] \\
        --scenario highway-teacher --episodes 50 --seed 20000

Prints, per collision, the seed and the last five decisions (pick, U where the judge failed it,
ego speed [m/s]); per checkpoint and over all of them, the counts as JSON.
"""

from __future__ import annotations

import argparse
import json
from collections import Counter
from typing import Any

_NAMES = ("LL", "ID", "LR", "FA", "SL")
_LANE_CHANGES = (0, 2)  # Maneuver.LANE_LEFT, Maneuver.LANE_RIGHT


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("targets", nargs="+", help="checkpoint files or run directories")
    parser.add_argument("--scenario", default="highway-teacher", help="whose shield judges")
    parser.add_argument("--episodes", type=int, default=50)
    parser.add_argument("--seed", type=int, default=20000, help="first evaluation seed")
    parser.add_argument(
        "--approach", type=int, default=10, help="decisions before a collision for the approach"
    )
    args = parser.parse_args(argv)

    from drive_rl.commands.evaluate import build_policy, find_candidates
    from drive_rl.config import with_safety
    from drive_rl.env.driving_env import DrivingEnv, env_spaces
    from drive_rl.traffic.checks import validate_scenario
    from drive_rl.types import Maneuver

    scenario = with_safety(validate_scenario(args.scenario), shield=True, intervene=False)
    total: Counter[str] = Counter()
    approach: Counter[str] = Counter()  # collisions with a failed pick in the approach
    decisions = leave_lane = 0
    for candidate in find_candidates(args.targets, []):
        agent = build_policy(candidate, env_spaces(scenario), args.seed)
        env = DrivingEnv(scenario)
        kinds: Counter[str] = Counter()
        try:
            for seed in range(args.seed, args.seed + args.episodes):
                obs, info = env.reset(seed=seed)
                picks: list[tuple[int, bool, float]] = []  # (maneuver, judged unsafe, speed)
                lanes: list[dict[str, int]] = []  # per decision: vehicle -> lane - the ego's
                boxed = False
                done = False
                while not done:
                    action = int(
                        agent.act(obs[None], info["action_mask"][None], explore=False).actions[0]
                    )
                    snapshot, ego = env._snapshot, env._snapshot.ego
                    leaders = [
                        v
                        for v in snapshot.others
                        if v.lane_index == ego.lane_index and 0.0 < v.x_m - ego.x_m < 40.0
                    ]
                    leader = min(leaders, key=lambda v: v.x_m, default=None)
                    boxed = (
                        Maneuver.SLOWER not in snapshot.available
                        and leader is not None
                        and leader.speed_mps < snapshot.target_speed_mps
                    )
                    unsafe = info.get("unsafe_mask")
                    decisions += 1
                    if unsafe is not None:
                        passing = snapshot.action_mask() & ~unsafe
                        leave_lane += bool(passing.any() and not passing[[1, 3, 4]].any())
                    picks.append(
                        (action, bool(unsafe is not None and unsafe[action]), ego.speed_mps)
                    )
                    lanes.append(
                        {v.vehicle_id: v.lane_index - ego.lane_index for v in snapshot.others}
                    )
                    obs, _, terminated, truncated, info = env.step(action)
                    done = terminated or truncated
                if info["outcome"] != "collision":
                    continue
                last_two = picks[-2:]
                if any(a in _LANE_CHANGES for a, _, _ in last_two):
                    kind = "lane change"
                    if _from_the_lane_beyond(env._snapshot, picks[-3:], lanes[-3:]):
                        kind += " (a car from the lane beyond)"
                elif boxed:
                    kind = "boxed in at the lowest target speed"
                else:
                    kind = "in lane"
                judged = any(u for _, u, _ in last_two)
                kinds[f"{kind}, judge {'failed a pick' if judged else 'passed'}"] += 1
                if any(u for _, u, _ in picks[-args.approach :]):
                    approach[kind] += 1
                shown = " ".join(f"{_NAMES[a]}{'U' if u else '.'}{v:.1f}" for a, u, v in picks[-5:])
                print(f"{candidate.label} seed {seed}: {kind}: {shown}")
        finally:
            env.close()
        print(candidate.label, json.dumps(kinds))
        total.update(kinds)
    print(f"the judge passed only lane changes at {leave_lane} of {decisions} decisions")
    print(f"judge failed one of the last {args.approach} picks:", json.dumps(approach))
    print("all", sum(total.values()), "collisions:", json.dumps(total))
    return 0


def _from_the_lane_beyond(
    crash: Any, picks: list[tuple[int, bool, float]], lanes: list[dict[str, int]]
) -> bool:
    """Whether the car the ego hit (the nearest to it in the collision's snapshot) was two lanes
    over, on the far side of the lane the ego moved to, at one of these lane-change picks
    (highway-env's lane 0 is the leftmost: LANE_LEFT moves to the lane index one lower)."""
    ego = crash.ego
    partner = min(
        crash.others,
        key=lambda v: (v.x_m - ego.x_m) ** 2 + (v.y_m - ego.y_m) ** 2,
        default=None,
    )
    if partner is None:
        return False
    beyond = {_LANE_CHANGES[0]: -2, _LANE_CHANGES[1]: 2}
    return any(
        a in beyond and seen.get(partner.vehicle_id) == beyond[a]
        for (a, _, _), seen in zip(picks, lanes, strict=True)
    )


if __name__ == "__main__":
    raise SystemExit(main())
