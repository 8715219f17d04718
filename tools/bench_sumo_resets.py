"""Benchmark: episode resets and decisions/s on a signalised SUMO network, against raw libsumo.

    .venv/bin/python tools/bench_sumo_resets.py [--scenario sumo-grid] [--warmup-s 300]
        [--resets 40] [--decisions 1000] [--episode-decisions 100] [--runs 6]

Side by side, each part in a fresh process (libsumo starts clean), ``--runs`` times with the
parts interleaved run by run (drift in the machine's load hits all alike); printed: the median
of the runs with their range, wall time and per CPU-second (which other load on the machine
changes less), and the load average before and after each run:

1. raw libsumo, the usual way: ``simulation.load`` with a new seed, then the whole warm-up
   (``sumo.warmup_s`` of traffic), per reset. What drive-rl did before saved warm-ups, and what
   sumo-rl and hand-written loops do.
2. raw libsumo, the floor of a reset from a saved warm-up: ``simulation.load`` with the seed and
   ``--load-state`` of one of ``sumo.warmup_states`` saved warm-ups, the seed's 0-9 s more
   traffic, the ego added and stepped until it departs (what drive-rl's reset must do at least).
3. drive-rl's ``SumoBackend.reset``: the same reload plus what drive-rl adds (signal shift, the
   ego's modes, subscriptions, the first snapshot); the same seeds as part 2. Making the saved
   states (once per worker) is reported apart and not timed in the resets.
4. decisions/s of the SUMO ``DrivingEnv`` with a seeded random policy over maneuvers, resets
   included (episodes end as they end: crash, red light, time limit, or are reset after
   ``--episode-decisions``, so a run has resets enough to weigh), and
5. a raw libsumo loop playing the very same episodes: per episode the same reload as part 2
   with that seed, then as many decision periods of SUMO steps, a context subscription read
   per decision. Parts 4 and 5 run paired: two fresh processes taking turns episode by
   episode (the episodes planned first by one untimed run of the env's side; which side plays
   an episode first goes env, raw, raw, env over each four, and the other way round in every
   other run), so the machine's other load hits both alike and each side plays first, second
   and after itself as often as the other; both sides play the same
   resets and decisions, in every run (the env part is seeded, and its episodes are checked
   to be the same in each run). The ratio is printed run by run in order beside its median,
   and pooled over the runs (all decisions over all seconds, each side): the headline is the
   pooled ratio of many runs (``--runs 6`` or more, an even number: each order and its
   reverse as often; and episodes enough in each, ``--decisions 1200``), not one run's.
   ``tools/count_sumo_instructions.py --with-resets`` counts the same work's instructions on
   both sides: the ratio without the machine in it.

Not a test: figures depend on the machine and on what else runs on it.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from tools.paired import answer, ask  # noqa: E402  (after the path)

WARMUP_S: float | None = None  # --warmup-s: the scenario's warm-up replaced
EPISODE_DECISIONS = 100  # --episode-decisions: an episode still running after these is reset
EXTRA_TRAFFIC_S = 10  # as drive_rl.traffic.sumo.EXTRA_TRAFFIC_S (imported late: keep it light)


def _scenario(name: str):
    import dataclasses

    from drive_rl.traffic.scenario import load_scenario

    scenario = load_scenario(name)
    if WARMUP_S is not None:
        assert scenario.sumo is not None
        sumo = dataclasses.replace(scenario.sumo, warmup_s=WARMUP_S)
        scenario = dataclasses.replace(scenario, sumo=sumo)
    return scenario


def _timed(samples: list[float], cpu: list[float]):
    """A context that appends the wall and CPU seconds of its block."""
    import contextlib

    @contextlib.contextmanager
    def block():
        start, cpu_start = time.perf_counter(), time.process_time()
        yield
        samples.append(time.perf_counter() - start)
        cpu.append(time.process_time() - cpu_start)

    return block()


def raw_resets(scenario_name: str, count: int) -> dict:
    import libsumo as ls

    from drive_rl.traffic.sumo_files import prepare

    scenario = _scenario(scenario_name)
    section = scenario.sumo
    assert section is not None
    inputs = prepare(scenario)
    ls.start(inputs.sumo_args(0, section.step_length_s))
    times: list[float] = []
    cpu: list[float] = []
    for seed in range(count):
        with _timed(times, cpu):
            ls.simulation.load(inputs.sumo_args(seed, section.step_length_s)[1:])
            ls.simulation.step(inputs.begin_s + section.warmup_s)
    ls.close()
    return {
        "reset_ms": 1000 * statistics.median(times),
        "reset_cpu_ms": 1000 * statistics.median(cpu),
    }


class _RawReload:
    """Raw libsumo with saved warm-ups: the floor of drive-rl's reset (same reload, same more
    traffic, the ego added), nothing of drive-rl's on top."""

    def __init__(self, scenario_name: str) -> None:
        import libsumo as ls

        from drive_rl.traffic.sumo_files import prepare

        self.ls = ls
        self.scenario = _scenario(scenario_name)
        self.section = self.scenario.sumo
        assert self.section is not None
        self.inputs = prepare(self.scenario)
        self.steps = round(self.scenario.episode.decision_period_s / self.section.step_length_s)
        self.dir = tempfile.mkdtemp(prefix="bench-raw-warmups-")
        self.states: list[str] = []
        ls.start(self.inputs.sumo_args(0, self.section.step_length_s))
        for slot in range(self.section.warmup_states):  # made once, as drive-rl does: not timed
            ls.simulation.load(self.inputs.sumo_args(slot, self.section.step_length_s)[1:])
            ls.simulation.step(self.inputs.begin_s + self.section.warmup_s)
            self.states.append(os.path.join(self.dir, f"warmup-{slot}.xml"))
            ls.simulation.saveState(self.states[-1])

    def reset(self, seed: int) -> None:
        from drive_rl.traffic.sumo_files import EGO_ID, EGO_ROUTE_ID

        ls, slots = self.ls, len(self.states)
        args = self.inputs.sumo_args(seed, self.section.step_length_s)[1:]
        ls.simulation.load([*args, "--load-state", self.states[seed % slots]])
        extra_s = (seed // slots) % EXTRA_TRAFFIC_S
        if extra_s:
            ls.simulation.step(ls.simulation.getTime() + extra_s)
        ls.route.add(EGO_ROUTE_ID, list(self.inputs.ego_edges))
        speed = str(
            min(
                self.section.ego_depart_speed_mps,
                ls.lane.getMaxSpeed(f"{self.inputs.ego_edges[0]}_0"),
            )
        )
        ls.vehicle.add(EGO_ID, EGO_ROUTE_ID, departLane="best", departSpeed=speed)
        while EGO_ID not in ls.simulation.getDepartedIDList():
            ls.simulation.step()

    def decide(self) -> None:
        """One decision period of SUMO steps, then the ego's surroundings read once."""
        from drive_rl.traffic.sumo_files import EGO_ID

        ls, c = self.ls, self.ls.constants
        for _ in range(self.steps):
            ls.simulation.step()
        if EGO_ID in ls.vehicle.getIDList():
            radius = self.section.neighbour_radius_m
            ls.vehicle.subscribeContext(
                EGO_ID, c.CMD_GET_VEHICLE_VARIABLE, radius, [c.VAR_POSITION, c.VAR_SPEED]
            )
            ls.vehicle.getContextSubscriptionResults(EGO_ID)
            ls.vehicle.unsubscribeContext(EGO_ID, c.CMD_GET_VEHICLE_VARIABLE, radius)

    def close(self) -> None:
        import shutil

        self.ls.close()
        shutil.rmtree(self.dir, ignore_errors=True)


def _reset_seeds(slots: int, count: int) -> range:
    """Seeds of the timed resets: after the slots (whose first use makes the states), so each
    reset loads a saved one, and with every amount of more traffic."""
    return range(slots, slots + count)


def _time_resets(reset, seeds: range) -> dict:
    """The median wall and CPU milliseconds of ``reset(seed)`` over ``seeds``."""
    times: list[float] = []
    cpu: list[float] = []
    for seed in seeds:
        with _timed(times, cpu):
            reset(seed)
    return {
        "reset_ms": 1000 * statistics.median(times),
        "reset_cpu_ms": 1000 * statistics.median(cpu),
    }


def raw_reloads(scenario_name: str, count: int) -> dict:
    raw = _RawReload(scenario_name)
    timed = _time_resets(raw.reset, _reset_seeds(len(raw.states), count))
    raw.close()
    return timed


def drive_rl_resets(scenario_name: str, count: int) -> dict:
    from drive_rl.traffic.sumo import SumoBackend

    scenario = _scenario(scenario_name)
    assert scenario.sumo is not None
    slots = scenario.sumo.warmup_states
    backend = SumoBackend(scenario)
    start = time.perf_counter()
    for slot in range(slots):
        backend.reset(slot)
    making_s = time.perf_counter() - start
    timed = _time_resets(backend.reset, _reset_seeds(slots, count))
    backend.close()
    return {**timed, "making_states_s": making_s}


def env_decisions(scenario_name: str, decisions: int) -> None:
    """The env's side of the paired decisions (``_paired_decisions``): per line on stdin (the
    most decisions the episode may have), one episode with a seeded random policy over
    maneuvers, reset first (the first reset untimed); per episode a line on stdout: the backend
    seed it was reset with, its decisions, wall and CPU seconds."""
    import numpy as np

    from drive_rl.env.driving_env import DrivingEnv

    env = DrivingEnv(_scenario(scenario_name))
    assert env.scenario.sumo is not None and env.backend is not None
    for slot in range(env.scenario.sumo.warmup_states):  # made once per worker: not timed
        env.backend.reset(slot)
    seeds: list[int] = []
    backend_reset = env.backend.reset

    def reset_and_note(seed: int):  # the backend seeds the env draws, for the raw side
        seeds.append(seed)
        return backend_reset(seed)

    env.backend.reset = reset_and_note  # type: ignore[method-assign]
    rng = np.random.default_rng(0)
    env.reset(seed=0)
    first = True
    for line in sys.stdin:
        most = int(line)
        times: list[float] = []
        cpu: list[float] = []
        played = 0
        with _timed(times, cpu):
            if not first:
                env.reset()
            while played < most:
                _obs, _r, terminated, truncated, _info = env.step(int(rng.integers(0, 5)))
                played += 1
                if terminated or truncated or played >= EPISODE_DECISIONS:
                    break
        first = False
        answer([seeds[-1], played, times[0], cpu[0]])
    env.close()


def raw_decisions(scenario_name: str, decisions: int) -> None:
    """The floor's side of the paired decisions: per line on stdin (an episode the env played:
    its backend seed and decisions), the same reload as part 2 with that seed (the first one
    untimed), then as many decision periods of SUMO steps and a context subscription each;
    per episode a line on stdout: its decisions, wall and CPU seconds."""
    raw = _RawReload(scenario_name)
    first = True
    for line in sys.stdin:
        seed, count = json.loads(line)
        if first:
            raw.reset(seed)
        times: list[float] = []
        cpu: list[float] = []
        with _timed(times, cpu):
            if not first:
                raw.reset(seed)
            for _ in range(count):
                raw.decide()
        first = False
        answer([seed, count, times[0], cpu[0]])
    raw.close()


def _start_side(args: argparse.Namespace, part: str) -> subprocess.Popen:
    """A fresh process playing one side of the paired decisions (``env_decisions`` or
    ``raw_decisions``), answering episode by episode."""
    return subprocess.Popen(
        [sys.executable, __file__, "--part", part, "--scenario", args.scenario,
         "--decisions", str(args.decisions), "--episode-decisions",
         str(args.episode_decisions),
         *(["--warmup-s", str(args.warmup_s)] if args.warmup_s is not None else [])],
        stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True, bufsize=1,
    )  # fmt: skip


def _planned_episodes(args: argparse.Namespace) -> list[list[int]]:
    """The episodes the env plays (its backend seed and decisions, each), from one untimed
    run of its side alone: they are the same in every run (the env part is seeded), and
    knowing them first lets either side play each episode first."""
    env = _start_side(args, "env_decisions")
    episodes: list[list[int]] = []
    left = args.decisions
    while left > 0:
        seed, played, _wall, _cpu = ask(env, str(left))
        episodes.append([seed, played])
        left -= played
    assert env.stdin is not None
    env.stdin.close()
    if env.wait() != 0:
        sys.exit("the env's side failed while planning the episodes")
    return episodes


def _paired_decisions(
    args: argparse.Namespace, episodes: list[list[int]], run: int
) -> tuple[dict, dict]:
    """The env's and the raw loop's decisions with resets, in two fresh processes taking turns
    episode by episode: the env plays one, the raw loop the very same one (its seed, as many
    decisions), so what else runs on the machine hits both sides alike, at the scale of an
    episode (before, each side ran whole in its own process, seconds apart, and a run's
    ratio moved with the load in between: 0.35x-0.91x on the same tree). Which side plays an
    episode first goes env, raw, raw, env over each four episodes (the other way round in
    every other run): each side plays first and second as often, and follows its own turn
    (its data still in the caches) as often, in every run. Before, whole runs took one order
    (8a577c7 against main 1a9b1ce, docs/benchmarks.md: the runs with the env first read
    0.80-0.85x, those with the raw loop first 0.88-1.35x), and a median of runs fell on either
    side; alternating plainly (env, raw, then raw, env, ...) let one side follow itself once
    more than the other in each run, and the runs' ratios still alternated (0.94, 1.10, 0.84,
    1.15, 0.86)."""
    env, raw = _start_side(args, "env_decisions"), _start_side(args, "raw_decisions")
    totals = {"env": [0.0, 0.0], "raw": [0.0, 0.0]}
    left = args.decisions
    for index, expected in enumerate(episodes):
        env_first = (index + 2 * run) % 4 in (0, 3)  # env, raw, raw, env; then the other way
        for side in ("env", "raw") if env_first else ("raw", "env"):
            if side == "env":
                seed, played, wall, cpu = ask(env, str(left))
                if [seed, played] != expected:
                    sys.exit("the env played another episode than planned: not deterministic")
            else:
                _seed, _played, wall, cpu = ask(raw, json.dumps(expected))
            totals[side][0] += wall
            totals[side][1] += cpu
        left -= expected[1]
    for process in (env, raw):
        assert process.stdin is not None
        process.stdin.close()
        if process.wait() != 0:
            sys.exit("a side of the paired decisions failed")
    results = tuple(
        {
            "decisions_per_s": args.decisions / totals[name][0],
            "decisions_per_cpu_s": args.decisions / totals[name][1],
            "wall_s": totals[name][0],
            "cpu_s": totals[name][1],
            "resets": len(episodes) - 1,
            "episodes": episodes,
        }
        for name in ("env", "raw")
    )
    return results[0], results[1]


PARTS = {
    "raw_resets": raw_resets,
    "raw_reloads": raw_reloads,
    "drive_rl_resets": drive_rl_resets,
    "env_decisions": env_decisions,  # the paired decisions' two sides (_paired_decisions)
    "raw_decisions": raw_decisions,
}
_RESET_PARTS = ("raw_resets", "raw_reloads", "drive_rl_resets")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scenario", default="sumo-grid")
    parser.add_argument("--warmup-s", type=float, help="replace the scenario's warm-up [s]")
    parser.add_argument("--resets", type=int, default=40)
    parser.add_argument("--decisions", type=int, default=1000)
    parser.add_argument("--runs", type=int, default=6, help="an even number (default 6)")
    parser.add_argument(
        "--episode-decisions",
        type=int,
        default=100,
        help="reset an episode still running after this many decisions (default %(default)s)",
    )
    parser.add_argument(
        "--decisions-only",
        action="store_true",
        help="only parts 4 and 5, the paired decisions/s with resets (no reset timings)",
    )
    parser.add_argument("--part", choices=sorted(PARTS), help=argparse.SUPPRESS)
    args = parser.parse_args()
    global WARMUP_S, EPISODE_DECISIONS
    WARMUP_S, EPISODE_DECISIONS = args.warmup_s, args.episode_decisions
    if args.part:  # one part, in this (fresh) process
        count = args.decisions if args.part.endswith("decisions") else args.resets
        result = PARTS[args.part](args.scenario, count)
        if result is not None:  # (the paired sides answer episode by episode)
            print(json.dumps(result))
        return
    loads = [_load()]
    results: dict[str, list[dict]] = {part: [] for part in PARTS}
    episodes: list[list[int]] | None = None
    for run in range(args.runs):
        for part in () if args.decisions_only else _RESET_PARTS:
            done = subprocess.run(
                [sys.executable, __file__, "--part", part, "--scenario", args.scenario,
                 "--resets", str(args.resets), "--decisions", str(args.decisions),
                 "--episode-decisions", str(args.episode_decisions),
                 *(["--warmup-s", str(args.warmup_s)] if args.warmup_s is not None else [])],
                capture_output=True, text=True, check=True,
            )  # fmt: skip
            results[part].append(json.loads(done.stdout.strip().splitlines()[-1]))
        if episodes is None:
            episodes = _planned_episodes(args)
        env, raw = _paired_decisions(args, episodes, run)
        results["env_decisions"].append(env)
        results["raw_decisions"].append(raw)
        loads.append(_load())
    played = {
        json.dumps(r["episodes"]) for p in ("env_decisions", "raw_decisions") for r in results[p]
    }
    if len(played) != 1:
        sys.exit("the env played other episodes in another run: not deterministic")

    median, spread = _summaries(results)

    def ratios(key: str) -> str:
        """Median and range of the run-by-run ratio env / raw (each run's pair ran back to back)
        and the pooled one: all runs' decisions over all their time, each side."""
        pairs = list(zip(results["env_decisions"], results["raw_decisions"], strict=True))
        in_order = [e[key] / r[key] for e, r in pairs]
        paired = sorted(in_order)
        runs = " ".join(f"{x:.2f}" for x in in_order)
        seconds = "wall_s" if key == "decisions_per_s" else "cpu_s"
        pooled = sum(r[seconds] for _e, r in pairs) / sum(e[seconds] for e, _r in pairs)
        return (
            f"{statistics.median(paired):.2f}x ({paired[0]:.2f}-{paired[-1]:.2f}; in order: "
            f"{runs}); pooled over the runs {pooled:.3f}x"
        )

    warmup = f", warm-up {args.warmup_s:g} s" if args.warmup_s is not None else ""
    print(
        f"scenario {args.scenario}{warmup}: medians of {args.runs} runs (range), "
        f"{args.resets} resets and {args.decisions} decisions per run (episodes of at most "
        f"{args.episode_decisions}); {os.cpu_count()} CPUs, "
        f"load average (1, 5, 15 min) before and after each run: {' | '.join(loads)}"
    )
    if not args.decisions_only:
        _print_resets(args, results)
    episodes = results["env_decisions"][0]["episodes"]
    print(
        f"decisions/s with resets (the same {len(episodes) - 1} resets and {args.decisions} "
        f"decisions on both sides): DrivingEnv {median('env_decisions', 'decisions_per_s'):.0f} "
        f"({spread('env_decisions', 'decisions_per_s')}), raw libsumo "
        f"{median('raw_decisions', 'decisions_per_s'):.0f} "
        f"({spread('raw_decisions', 'decisions_per_s')}) "
        f"= {ratios('decisions_per_s')}"
    )
    print(
        f"  per CPU-second: DrivingEnv {median('env_decisions', 'decisions_per_cpu_s'):.0f} "
        f"({spread('env_decisions', 'decisions_per_cpu_s')}), raw libsumo "
        f"{median('raw_decisions', 'decisions_per_cpu_s'):.0f} "
        f"({spread('raw_decisions', 'decisions_per_cpu_s')}) = {ratios('decisions_per_cpu_s')}"
    )


def _print_resets(args: argparse.Namespace, results: dict[str, list[dict]]) -> None:
    """The reset rows (parts 1-3)."""

    median, spread = _summaries(results)

    full, floor = median("raw_resets", "reset_ms"), median("raw_reloads", "reset_ms")
    ours = median("drive_rl_resets", "reset_ms")
    print(
        f"reset, raw libsumo (load + warm-up):        {full:8.1f} ms "
        f"({spread('raw_resets', 'reset_ms')}), "
        f"CPU {median('raw_resets', 'reset_cpu_ms'):.1f} ms"
    )
    print(
        f"reset, raw libsumo (load of a saved state): {floor:8.1f} ms "
        f"({spread('raw_reloads', 'reset_ms')}), CPU {median('raw_reloads', 'reset_cpu_ms'):.1f} ms"
    )
    print(
        f"reset, drive-rl (saved warm-up):            {ours:8.1f} ms "
        f"({spread('drive_rl_resets', 'reset_ms')}), "
        f"CPU {median('drive_rl_resets', 'reset_cpu_ms'):.1f} ms  ({full / ours:.1f}x faster than "
        "load + warm-up; making the states once: "
        f"{median('drive_rl_resets', 'making_states_s'):.1f} s)"
    )


def _summaries(
    results: dict[str, list[dict]],
) -> tuple[Callable[[str, str], float], Callable[[str, str], str]]:
    """``median(part, key)`` and ``spread(part, key)`` ("low-high") over a part's runs."""

    def median(part: str, key: str) -> float:
        return statistics.median(r[key] for r in results[part])

    def spread(part: str, key: str) -> str:
        values = sorted(r[key] for r in results[part])
        return f"{values[0]:.0f}-{values[-1]:.0f}"

    return median, spread


def _load() -> str:
    return ", ".join(f"{x:.1f}" for x in os.getloadavg())


if __name__ == "__main__":
    main()
