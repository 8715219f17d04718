"""Why do a checkpoint's episodes fail? Drive it greedily with the scenario's shield only judging
(it replaces nothing, so the traffic is that of ``--shield off``) and print, for every episode
that did not complete its route, its signal timeline, its maneuvers and its last decisions with
what the judge said of each (docs/generalisation-log.md, "Why the episodes fail").

    .venv/bin/python tools/why_episodes_fail.py RUN --scenario sumo-arterial --episodes 25

Each decision line: time [s], the pick, U where the judge failed it, the maneuvers it failed
(L I R F S), ego speed and target speed [m/s], lane, own-lane leader (gap [m], speed [m/s]),
signal (state, stop-line distance [m], next switch [s], red in [s]), junction distance [m],
route lanes (present, continues, metres left) and junction foes. The timelines: the signal's
state per decision (G: green, g: a green that gives way, y: yellow, r: red, -: none), the
pick (upper case: the ego stood) and x where the judge failed FASTER.

``--yield-greens M`` also counts, at each decision within M metres of a signal whose state for
the ego is a green that gives way (SUMO's ``g``, a left turn across oncoming traffic), the
junction foes the snapshot lists (``vehicle.getJunctionFoes``, what ``yield_green =
"give_way"`` leaves the decision to), those the ego must give way to, and oncoming vehicles
(heading within 30 degrees of the opposite of the ego's, ahead of it, within the neighbour
radius) such a green yields to (docs/generalisation-log.md, "The arterial's collisions").
"""

from __future__ import annotations

import argparse
import json
import math
from collections import Counter
from typing import Any

_NAMES = ("LL", "ID", "LR", "FA", "SL")
_STATE = {"green": "G", "yield": "g", "yellow": "y", "red": "r"}


def _decision(snapshot: Any, info: dict[str, Any], action: int, observation: Any) -> tuple:
    from drive_rl.env.observation import lane_neighbours

    own = lane_neighbours(snapshot, observation.lane_width_m, observation.range_m)[2]
    signal = snapshot.signal
    unsafe = info["unsafe_mask"]
    return (
        round(snapshot.time_s, 1),
        _NAMES[action],
        "U" if unsafe[action] else ".",
        "".join(_NAMES[k][0] if unsafe[k] else "-" for k in range(len(_NAMES))),
        round(snapshot.ego.speed_mps, 1),
        round(snapshot.target_speed_mps, 1),
        snapshot.ego.lane_index,
        None if own is None else (round(own.gap_m, 1), round(own.forward_mps, 1)),
        None
        if signal is None
        else (
            _STATE[signal.state],
            round(signal.distance_m, 1),
            signal.switch_in_s,
            signal.red_in_s,
        ),
        round(min(9999.0, snapshot.junction_distance_m)),  # inf: no junction (highway-env)
        tuple(
            (int(x.present), int(x.continues), int(min(999.0, x.distance_m)))
            for x in snapshot.lanes_ahead
        ),
        len(snapshot.junction_foes),
    )


def _oncoming(snapshot: Any) -> int:
    """Vehicles ahead of the ego heading within 30 degrees of the opposite of its heading."""
    ego = snapshot.ego
    count = 0
    for other in snapshot.others:
        turn = (other.heading_rad - ego.heading_rad + math.pi) % (2 * math.pi) - math.pi
        dx, dy = other.x_m - ego.x_m, other.y_m - ego.y_m
        ahead = dx * math.cos(ego.heading_rad) + dy * math.sin(ego.heading_rad) > 0
        count += int(abs(turn) > math.radians(150) and ahead)
    return count


def _count_yield_green(snapshot: Any, near_m: float, counts: Counter[str]) -> None:
    signal = snapshot.signal
    if signal is None or signal.state != "yield" or signal.distance_m >= near_m:
        return
    oncoming = _oncoming(snapshot) > 0
    to_yield = any(f.ego_yields for f in snapshot.junction_foes)
    counts["decisions"] += 1
    counts["with_oncoming"] += int(oncoming)
    counts["foes_listed"] += int(bool(snapshot.junction_foes))
    counts["foes_to_yield_to"] += int(to_yield)
    counts["oncoming_but_no_foe_to_yield_to"] += int(oncoming and not to_yield)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("target", help="a checkpoint file or run directory")
    parser.add_argument("--scenario", required=True)
    parser.add_argument("--episodes", type=int, default=25)
    parser.add_argument("--seed", type=int, default=10000, help="first evaluation seed")
    parser.add_argument("--last", type=int, default=8, help="decisions shown per failed episode")
    parser.add_argument("--yield-greens", type=float, metavar="M", help="count foes at g (above)")
    args = parser.parse_args()

    from drive_rl.commands.evaluate import build_policy, find_candidates
    from drive_rl.config import with_safety
    from drive_rl.env.driving_env import DrivingEnv, env_spaces
    from drive_rl.traffic.checks import validate_scenario

    scenario = with_safety(validate_scenario(args.scenario), shield=True, intervene=False)
    candidate = find_candidates([args.target], [])[0]
    agent = build_policy(candidate, env_spaces(scenario), args.seed)
    env = DrivingEnv(scenario)
    outcomes: Counter[str] = Counter()
    at_yield_greens: Counter[str] = Counter()
    try:
        for seed in range(args.seed, args.seed + args.episodes):
            obs, info = env.reset(seed=seed)
            history: list[tuple] = []
            done = False
            while not done:
                action = int(
                    agent.act(obs[None], info["action_mask"][None], explore=False).actions[0]
                )
                history.append(_decision(env._snapshot, info, action, scenario.observation))
                if args.yield_greens is not None:
                    _count_yield_green(env._snapshot, args.yield_greens, at_yield_greens)
                obs, _, terminated, truncated, info = env.step(action)
                done = terminated or truncated
            outcomes[info["outcome"]] += 1
            if info["outcome"] == "route_completed":
                continue
            print(f"=== seed {seed} map {env.map_seed} {info['outcome']} at {history[-1][0]} s")
            if env._snapshot.events:  # e.g. "collision with westbound.15": who was hit
                print("    events:", ", ".join(env._snapshot.events))
            print("    signal:", "".join(h[8][0] if h[8] else "-" for h in history))
            print(
                "    picks: ", "".join(h[1][0] if h[4] < 0.1 else h[1][0].lower() for h in history)
            )
            print("    judge: ", "".join("x" if h[3][3] == "F" else "." for h in history))
            for line in history[-args.last :]:
                print("   ", line)
    finally:
        env.close()
    print(json.dumps(outcomes))
    if args.yield_greens is not None:
        print("at greens that give way:", json.dumps(at_yield_greens))


if __name__ == "__main__":
    main()
