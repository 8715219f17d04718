"""Benchmark: SUMO DrivingEnv against a raw libsumo loop doing the same work, and more.

    .venv/bin/python tools/bench_sumo.py [--scenario sumo-highway sumo-arterial] [--decisions 300]
        [--runs 5] [--replay] [--only-paired] [--split]

Prints, per scenario, as medians of ``--runs`` runs (each in a fresh process, so libsumo starts
clean; the parts interleaved run by run, so drift in the machine's load hits all alike), with
the load average:

1. raw libsumo: the same ``sumo`` command line, warm-up and ego insertion as the backend; per
   decision: issue the command (changeLane / setSpeed), step SUMO one decision period checking
   collisions, teleports and arrivals every step, then read the ego's neighbours with one
   context subscription. This is the floor a hand-written loop gets.
2. SUMO DrivingEnv: ``env.step`` (backend, observation, reward, info), the same maneuvers.
   Episode resets are not timed (they are SUMO warm-ups).
   Parts 1 and 2 run paired (``bench_paired``): two fresh processes taking turns, 25 decisions
   at a time, so the machine's other load hits both alike.
1b. with ``--replay``, beside them: the raw loop replaying in each turn the maneuvers the env
   carried out in it (after its shield: on a road with signals its ego stops at red lights,
   which the seeded raw ego runs), so that both drive alike, each episode from the state the
   env's started from (the env's resets, untimed as the env's: ``ReplayLoop``); an extra row.
   With ``--split``, each side's CPU a decision as SUMO's steps (thread CPU around each
   ``simulation.step``) and the rest: where a gap between them is (docs/benchmarks.md, "Why
   the timed ratio is below the instruction ratio").
3. gymnasium ``AsyncVectorEnv`` with 1 and with 2 workers on the SUMO scenario, in lockstep
   (every step waits for both; a reset in one stalls the other): step infos without the
   snapshot (``info_snapshot`` off: only an env whose episode is recorded sends it, which the
   pool asks for per episode).
4. the training pool with 1 and with 2 workers as PPO / A2C run it (``bench_pool``): each worker
   plays its own rollout chunks of ``--decisions`` decisions, resets included, while the parent
   collects; with each process's CPU per decision (``/proc``; worker 0 plays the same work with
   1 and 2 workers) and the bound the chunks' lockstep sets.
4b. the same seeded decisions in a plain DrivingEnv process alone, and beside a second one
   (``bench_twins``): what the machine itself charges a process for a second one running.
5. highway-env DrivingEnv (``--highway-scenario``) decisions/s beside it.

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

from tools.paired import answer, ask, cpu_s  # noqa: E402  (after the path)


def _actions(n: int, seed: int) -> list[int]:
    import numpy as np

    return [int(a) for a in np.random.default_rng(seed).integers(0, 5, size=n)]


_SUMO_STEP_S = [0.0]
"""``--split``: the thread CPU seconds of SUMO's steps so far, resets' steps not counted."""
_IN_RESET = [False]


def _time_sumo_steps() -> None:
    """``--split``: count the thread CPU time of every ``simulation.step`` of this process
    (libsumo's compiled call, which the raw loop's ``simulation.step`` and the backend both
    reach) outside resets. Two clock reads a step: about 3 us, on every side alike."""
    import libsumo

    native = libsumo.libsumo._libsumo
    step, clock, total, in_reset = native.simulation_step, time.thread_time, _SUMO_STEP_S, _IN_RESET

    def timed_step(*args: float) -> object:
        if in_reset[0]:
            return step(*args)
        start = clock()
        result = step(*args)
        total[0] += clock() - start
        return result

    native.simulation_step = timed_step


def _reset(env: object) -> tuple[float, float]:
    """``env.reset()``, untimed by the benchmark: its wall and CPU seconds, to take out."""
    _IN_RESET[0] = True
    start, cpu_start = time.perf_counter(), time.process_time()
    env.reset()  # type: ignore[attr-defined]
    found = time.perf_counter() - start, time.process_time() - cpu_start
    _IN_RESET[0] = False
    return found


class RawLoop:
    """The raw libsumo loop (part 1), played chunk by chunk (``play``)."""

    def __init__(self, scenario_name: str, seed: int, start: bool = True) -> None:
        import libsumo as ls

        from drive_rl.traffic.scenario import load_scenario
        from drive_rl.traffic.sumo_files import EGO_ID, EGO_ROUTE_ID, EGO_TYPE_ID, prepare

        scenario = load_scenario(scenario_name)
        section = scenario.sumo
        assert section is not None
        self.ls, self.section = ls, section
        self.steps = round(scenario.episode.decision_period_s / section.step_length_s)
        c = ls.constants
        self.variables = [
            c.VAR_POSITION,
            c.VAR_ANGLE,
            c.VAR_SPEED,
            c.VAR_LANE_INDEX,
            c.VAR_ROAD_ID,
            c.VAR_LENGTH,
            c.VAR_WIDTH,
        ]
        self.target = 1
        self.vehicles: list[int] = []
        self.seen = 0
        if not start:  # the replay's: its env starts SUMO (``ReplayLoop``)
            return
        inputs = prepare(scenario)
        ls.start(inputs.sumo_args(seed, section.step_length_s))
        ls.simulation.step(section.warmup_s)
        ls.vehicletype.copy("DEFAULT_VEHTYPE", EGO_TYPE_ID)
        ls.route.add(EGO_ROUTE_ID, list(inputs.ego_edges))
        ls.vehicle.add(
            EGO_ID,
            EGO_ROUTE_ID,
            typeID=EGO_TYPE_ID,
            departLane="best",
            departSpeed=repr(section.ego_depart_speed_mps),
        )
        while EGO_ID not in ls.simulation.getDepartedIDList():
            ls.simulation.step()
        ls.vehicle.setLaneChangeMode(EGO_ID, 0)
        ls.vehicle.setSpeedMode(EGO_ID, 6)

    def play(self, actions: list[int]) -> tuple[float, float]:
        """The chunk's decisions (a new ego where one arrived, timed with them): no resets."""
        from drive_rl.traffic.sumo_files import EGO_ID, EGO_ROUTE_ID, EGO_TYPE_ID

        ls, section, c = self.ls, self.section, self.ls.constants
        speeds = section.target_speeds_mps
        for action in actions:
            road = ls.vehicle.getRoadID(EGO_ID)
            lane = ls.vehicle.getLaneIndex(EGO_ID)
            lanes = ls.edge.getLaneNumber(road) if road else 1  # "" while being inserted
            if action == 0 and lane < lanes - 1:
                ls.vehicle.changeLane(EGO_ID, lane + 1, 1.0)
            elif action == 2 and lane > 0:
                ls.vehicle.changeLane(EGO_ID, lane - 1, 1.0)
            elif action in (3, 4):
                step = 1 if action == 3 else -1
                self.target = max(0, min(len(speeds) - 1, self.target + step))
                ls.vehicle.setSpeed(EGO_ID, speeds[self.target])
            for _ in range(self.steps):
                ls.simulation.step()
                _ = EGO_ID in ls.simulation.getCollidingVehiclesIDList()
                _ = EGO_ID in ls.simulation.getStartingTeleportIDList()
                _ = EGO_ID in ls.simulation.getArrivedIDList()
            if EGO_ID not in ls.vehicle.getIDList():  # arrived: a new ego, as an env reset would
                ls.vehicle.add(EGO_ID, EGO_ROUTE_ID, typeID=EGO_TYPE_ID, departLane="best")
                while EGO_ID not in ls.simulation.getDepartedIDList():
                    ls.simulation.step()
                continue
            radius = section.neighbour_radius_m
            ls.vehicle.subscribeContext(EGO_ID, c.CMD_GET_VEHICLE_VARIABLE, radius, self.variables)
            found = ls.vehicle.getContextSubscriptionResults(EGO_ID)
            ls.vehicle.unsubscribeContext(EGO_ID, c.CMD_GET_VEHICLE_VARIABLE, radius)
            self.seen += len(found) - 1
            self.vehicles.append(ls.vehicle.getIDCount())
        return 0.0, 0.0

    def close(self) -> dict:
        self.ls.close()
        return {
            "vehicles": statistics.mean(self.vehicles),
            "neighbours": self.seen / max(len(self.vehicles), 1),
        }


class EnvLoop:
    """SUMO DrivingEnv (part 2), played chunk by chunk (``play``); its resets timed apart."""

    def __init__(self, scenario_name: str, seed: int) -> None:
        from drive_rl.env.driving_env import DrivingEnv

        self.env = DrivingEnv(scenario_name)
        t0 = time.perf_counter()
        self.env.reset(seed=seed)
        self.reset_s = [time.perf_counter() - t0]
        self.neighbours: list[int] = []
        self.carried_out: list[int] = []  # the maneuvers the env carried out, in order
        self.reset_after: list[int] = []  # how many decisions it had played at each reset

    def play(self, actions: list[int]) -> tuple[float, float]:
        """The chunk's decisions; returns the wall and CPU seconds its resets took in it."""
        resets_s = resets_cpu_s = 0.0
        for action in actions:
            _obs, _r, terminated, truncated, info = self.env.step(action)
            self.neighbours.append(len(info["snapshot"].others))
            self.carried_out.append(info["maneuver"])  # after the shield, for a replay
            if terminated or truncated:
                self.reset_after.append(len(self.carried_out))
                wall, cpu = _reset(self.env)
                self.reset_s.append(wall)
                resets_s += wall
                resets_cpu_s += cpu
        return resets_s, resets_cpu_s

    def close(self) -> dict:
        self.env.close()
        return {
            "neighbours": statistics.mean(self.neighbours),
            "reset_s": statistics.median(self.reset_s),
            "episodes": len(self.reset_s),
            "resets_s": sum(self.reset_s[1:]),
        }


class ReplayLoop(RawLoop):
    """The raw loop replaying the env's episodes (part 1b): the maneuvers the env carried out,
    each episode from the state the env's started from. Its resets are the env's own, in a
    DrivingEnv of its own reset as the env side's is (the same seed, the same resets in the
    same order: the same backend seeds, saved warm-up, more traffic, signal shift and ego),
    timed apart as the env's are; between them only the raw loop's calls run (``play``).
    Before 2026-12-22 the replaying ego was only re-added where it arrived, in a simulation
    going on from the first episode's: from the env's first reset on, the two sides drove
    other traffic."""

    def __init__(self, scenario_name: str, seed: int) -> None:
        from drive_rl.env.driving_env import DrivingEnv

        super().__init__(scenario_name, seed, start=False)
        self.env = DrivingEnv(scenario_name)
        self.env.reset(seed=seed)
        self.episodes = 0
        self._episode_started()

    def _episode_started(self) -> None:
        self.episodes += 1
        backend = self.env.backend
        self.target = backend._target_index  # type: ignore[union-attr]  # the ego's first speed

    def replay(self, actions: list[int], reset_after: list[int]) -> tuple[float, float]:
        """The chunk's decisions, with the env's resets after so many of them (timed apart);
        returns the wall and CPU seconds the resets took."""
        resets_s = resets_cpu_s = 0.0
        done = 0
        for end in reset_after:
            self.play(actions[done:end])
            done = end
            wall, cpu = _reset(self.env)
            self._episode_started()
            resets_s += wall
            resets_cpu_s += cpu
        self.play(actions[done:])
        return resets_s, resets_cpu_s

    def close(self) -> dict:
        self.env.close()
        return {
            "vehicles": statistics.mean(self.vehicles) if self.vehicles else 0.0,
            "neighbours": self.seen / max(len(self.vehicles), 1),
            "episodes": self.episodes,
        }


def bench_highway(scenario_name: str, decisions: int, seed: int) -> dict:
    """highway-env DrivingEnv's decisions/s (part 5), its resets not counted."""
    loop = EnvLoop(scenario_name, seed)
    start = time.perf_counter()
    resets_s, _cpu_s = loop.play(_actions(decisions, seed))
    elapsed = time.perf_counter() - start - resets_s
    loop.close()
    return {"decisions_per_s": decisions / elapsed}


CHUNK = 25
"""Decisions per turn of the paired raw loop and env (``bench_paired``)."""


def serve_side(
    kind: str, scenario_name: str, decisions: int, seed: int, split: bool = False
) -> None:
    """One side of ``bench_paired`` in this process: per line on stdin (a chunk's first and
    last decision), those decisions of the seeded action sequence, then a line with the wall and
    CPU seconds they took (resets in it not counted), its resets' wall seconds and, from the
    env, the maneuvers it carried out and after how many of the chunk's decisions it reset; at
    the end the side's counts. The replay's lines (``"first last m m ... ; r r"``) give it the
    maneuvers to play and the resets. ``split``: also SUMO's steps' CPU seconds in the chunk."""
    if split:
        _time_sumo_steps()
    side: RawLoop | EnvLoop
    if kind == "env":
        side = EnvLoop(scenario_name, seed)
    elif kind == "replay":
        side = ReplayLoop(scenario_name, seed)
    else:
        side = RawLoop(scenario_name, seed)
    actions = _actions(decisions, seed)
    for line in sys.stdin:
        head, _, tail = line.partition(";")
        first, last, *given = (int(x) for x in head.split())
        start, cpu_start, sumo_start = time.perf_counter(), time.process_time(), _SUMO_STEP_S[0]
        if isinstance(side, ReplayLoop):
            resets = side.replay(given, [int(x) for x in tail.split()])
        else:
            resets = side.play(actions[first:last])
        wall, cpu = time.perf_counter() - start, time.process_time() - cpu_start
        carried: list[int] = []
        reset_after: list[int] = []
        if isinstance(side, EnvLoop):
            carried = side.carried_out[first:last]
            reset_after = [n - first for n in side.reset_after if first < n <= last]
        sumo_s = _SUMO_STEP_S[0] - sumo_start
        answer([wall - resets[0], cpu - resets[1], resets[0], carried, reset_after, sumo_s])
    answer(side.close())


def bench_paired(
    args: argparse.Namespace, scenario: str, seed: int, replay: bool = False
) -> tuple[dict, dict, dict | None]:
    """Parts 1 and 2 paired: two fresh processes taking turns, ``CHUNK`` decisions at a time
    (the raw loop's, then the env's), so what else runs on the machine hits both alike (before,
    each ran whole in its own process, seconds apart, and their ratio moved with the load in
    between). An env's resets are timed apart, wall and CPU. ``replay``: a third process, the
    raw loop again, plays in each turn the maneuvers the env carried out in it (after its
    shield, which on a road with signals stops the ego at red lights the seeded raw ego runs),
    so that both drive alike (part 1b)."""

    def start(kind: str) -> subprocess.Popen:
        command = [sys.executable, __file__, "--one", kind, "--scenario", scenario,
                   "--decisions", str(args.decisions), "--seed", str(seed)]  # fmt: skip
        if args.split:
            command.append("--split")
        return subprocess.Popen(
            command, stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True, cwd=REPO
        )

    sides = {"raw": start("raw"), "env": start("env")}
    if replay:
        sides["replay"] = start("replay")
    totals = {kind: [0.0, 0.0, 0.0] for kind in sides}
    for first in range(0, args.decisions, CHUNK):
        span = f"{first} {min(first + CHUNK, args.decisions)}"
        carried: list[int] = []
        reset_after: list[int] = []
        for kind, side in sides.items():  # the env before the replay of its episodes
            request = span
            if kind == "replay":
                request += f" {' '.join(map(str, carried))} ; {' '.join(map(str, reset_after))}"
            wall, cpu, _resets_s, got, resets, sumo_s = ask(side, request)
            if kind == "env":
                carried, reset_after = got, resets
            totals[kind][0] += wall
            totals[kind][1] += cpu
            totals[kind][2] += sumo_s
    found = {}
    for kind, side in sides.items():
        found[kind] = ask(side, None)
        if side.wait() != 0:
            sys.exit(f"the {kind} side of the paired run failed")
        wall, cpu, sumo_s = totals[kind]
        found[kind].update(
            decisions_per_s=args.decisions / wall,
            decisions_per_cpu_s=args.decisions / cpu,
            sumo_step_ms=1000 * sumo_s / args.decisions,  # (--split: else 0)
            rest_ms=1000 * (cpu - sumo_s) / args.decisions,
        )
    env = found["env"]
    env["with_resets_per_s"] = args.decisions / (totals["env"][0] + env["resets_s"])
    return found["raw"], env, found.get("replay")


def _make_env(name: str):
    def make():
        import sys

        import gymnasium as gym

        sys.path.insert(0, str(REPO))
        from drive_rl.env.driving_env import DrivingEnv

        class NoSnapshots(gym.Wrapper):
            """Every episode's step infos without the snapshot (also gymnasium's autoresets)."""

            def reset(self, *, seed=None, options=None):
                return self.env.reset(
                    seed=seed, options={**(options or {}), "info_snapshot": False}
                )

        return NoSnapshots(DrivingEnv(name))

    return make


def bench_vector(scenario_name: str, workers: int, decisions: int, seed: int) -> dict:
    import gymnasium as gym
    import numpy as np

    envs = gym.vector.AsyncVectorEnv([_make_env(scenario_name) for _ in range(workers)])
    envs.reset(seed=seed)
    rng = np.random.default_rng(seed)
    per_env = decisions // workers
    start, cpu_start = time.perf_counter(), time.process_time()
    for _ in range(per_env):
        envs.step(rng.integers(0, 5, size=workers))
    elapsed, cpu = time.perf_counter() - start, time.process_time() - cpu_start
    envs.close()
    return {"decisions_per_s": per_env * workers / elapsed, "parent_cpu_ms": 1000 * cpu / per_env}


def bench_pool(scenario_name: str, workers: int, decisions: int, seed: int) -> dict:
    """The training pool as PPO and A2C use it (``training/rollouts.py``): a ``LocalPool`` of
    ``workers`` SUMO workers, each playing its own rollout chunks (``CHUNK_STEPS`` decisions,
    acting with a numpy policy, its episodes reset where they end), the parent sending and
    collecting them: no worker waits for another's reset."""
    import numpy as np

    from drive_rl.agents.actor import NumpyMLP
    from drive_rl.traffic.scenario import load_scenario
    from drive_rl.training.local_pool import LocalPool
    from drive_rl.training.rollouts import CHUNK_STEPS
    from drive_rl.training.seeds import training_seeds

    pool = LocalPool(load_scenario(scenario_name), workers, workers=True)
    seeds = training_seeds(seed)
    # each worker draws its chunks' random numbers from its own generator and plays
    # ``decisions``: worker 0's work is the same whatever the number of workers
    pool.reset({i: seeds(i, 0)[0] for i in range(workers)}, dict.fromkeys(range(workers), False))
    obs_size, n_actions = int(np.prod(pool.observation_space.shape)), int(pool.action_space.n)
    rng = np.random.default_rng(seed)
    actor = NumpyMLP(
        weights=tuple(
            rng.normal(0, 0.1, s).astype(np.float32) for s in [(obs_size, 64), (64, n_actions)]
        ),
        biases=(np.zeros(64, np.float32), np.zeros(n_actions, np.float32)),
    )
    draws = [np.random.default_rng([seed, i]) for i in range(workers)]
    episode_of_env, left = [0] * workers, decisions
    pids = [p.pid for p in pool.vectors[0].processes]  # type: ignore[attr-defined]
    worker_start = [cpu_s(pid) for pid in pids]
    before, slowest = list(worker_start), 0.0  # each worker's CPU after the last chunk
    start, cpu_start = time.perf_counter(), time.process_time()
    while left > 0:
        steps = min(CHUNK_STEPS, left)
        plans = {
            i: (episode_of_env[i], draws[i].random(steps), False, True) for i in range(workers)
        }
        pool.call_async(0, "rollout_chunk", actor, seeds, plans)
        episode_of_env = [chunk.episode_of_env for chunk in pool.call_wait(0)]
        after = [cpu_s(pid) for pid in pids]  # every worker waits for the next chunk now
        slowest += max(a - b for a, b in zip(after, before, strict=True))
        before = after
        left -= steps
    elapsed, cpu = time.perf_counter() - start, time.process_time() - cpu_start
    worker_cpu = [cpu_s(pid) - s for pid, s in zip(pids, worker_start, strict=True)]
    pool.close()
    per_worker = decisions
    played = per_worker * workers
    return {
        "decisions_per_s": played / elapsed,
        "parent_cpu_ms": 1000 * cpu * workers / played,
        # each worker's CPU per decision it played, and the share of the wall time it ran
        "worker_cpu_ms": [1000 * c / per_worker for c in worker_cpu],
        "worker_busy": [c / elapsed for c in worker_cpu],
        # what the chunks' lockstep allows on a machine with a free core per worker: each
        # chunk takes its slowest worker's CPU (the parent's is negligible), so N workers give
        # at most (their CPU together) / (the slowest's per chunk, summed) times one
        "lockstep_bound": sum(worker_cpu) / slowest if slowest > 0 else 1.0,
        "episodes": episode_of_env,  # each worker's, in the decisions it played
    }


def serve_twin(scenario_name: str, decisions: int, seed: int) -> None:
    """Part 4b's one process: a plain SUMO DrivingEnv (no pool, no pipes) ready, then on the
    parent's word its seeded decisions, resets included, as a pool worker plays them (step infos
    without the snapshot); answers its CPU seconds for them."""
    from drive_rl.env.driving_env import DrivingEnv

    env = DrivingEnv(scenario_name)
    options = {"info_snapshot": False}
    env.reset(seed=seed, options=options)
    actions = _actions(decisions, seed)
    sys.stdin.readline()
    answer("ready")
    sys.stdin.readline()  # go
    cpu_start, episodes = time.process_time(), 0
    for action in actions:
        _obs, _r, terminated, truncated, _info = env.step(action)
        if terminated or truncated:
            env.reset(options=options)
            episodes += 1
    cpu = time.process_time() - cpu_start
    env.close()
    answer([cpu, episodes])


def bench_twins(scenario_name: str, decisions: int, seed: int, twins: int) -> dict:
    """Part 4b: the same seeded decisions played by one process alone and, at the same time,
    by ``twins`` processes that share nothing (the second with the next seed): the CPU the
    first needs for them. What a second process costs the first on this machine (caches,
    memory, the host's cores), with no pool, pipes or parent in between: the floor under the
    training pool's 2 workers, whose worker 0 plays the same work (part 4)."""

    def start(twin_seed: int) -> subprocess.Popen:
        command = [sys.executable, __file__, "--one", "twin", "--scenario", scenario_name,
                   "--decisions", str(decisions), "--seed", str(twin_seed)]  # fmt: skip
        return subprocess.Popen(
            command, stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True, cwd=REPO
        )

    sides = [start(seed + i) for i in range(twins)]
    for side in sides:
        ask(side, "ready?")  # each set up (its first reset done) before any plays
    for side in sides:
        assert side.stdin is not None
        side.stdin.write("go\n")
        side.stdin.flush()
    found = [ask(side, None) for side in sides]
    for side in sides:
        side.wait()
    return {
        "cpu_ms": [1000 * cpu / decisions for cpu, _episodes in found],
        "episodes": [episodes for _cpu, episodes in found],
    }


def _in_subprocess(
    kind: str, args: argparse.Namespace, scenario: str, seed: int, workers: int = 1
) -> dict:
    """One measurement in a fresh interpreter: libsumo allows one simulation per process."""
    command = [
        sys.executable,
        __file__,
        "--one",
        kind,
        "--scenario",
        scenario,
        "--highway-scenario",
        args.highway_scenario,
        "--decisions",
        str(args.decisions),
        "--seed",
        str(seed),
        "--workers",
        str(workers),
    ]
    done = subprocess.run(command, capture_output=True, text=True, check=True, cwd=REPO)
    return json.loads(done.stdout.strip().splitlines()[-1])


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scenario", nargs="+", default=["sumo-highway", "sumo-arterial"])
    parser.add_argument("--highway-scenario", default="highway")
    parser.add_argument("--decisions", type=int, default=300)
    parser.add_argument("--runs", type=int, default=5)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--workers", type=int, default=1)
    parser.add_argument(
        "--replay",
        action="store_true",
        help="also pair the env with a raw loop replaying the maneuvers it carried out",
    )
    parser.add_argument("--only-paired", action="store_true", help="skip parts 3-5")
    parser.add_argument(
        "--split",
        action="store_true",
        help="time SUMO's steps apart on each paired side (CPU a decision: SUMO's step, the "
        "rest; about 30 us a decision more on every side)",
    )
    parser.add_argument("--one", default=None, help=argparse.SUPPRESS)
    args = parser.parse_args()

    if args.one is not None:
        (scenario,) = args.scenario
        if args.one in ("raw", "env", "replay"):
            serve_side(args.one, scenario, args.decisions, args.seed, args.split)
            return
        if args.one == "twin":
            serve_twin(scenario, args.decisions, args.seed)
            return
        if args.one == "vector":
            result = bench_vector(scenario, args.workers, args.decisions, args.seed)
        elif args.one == "pool":
            result = bench_pool(scenario, args.workers, args.decisions, args.seed)
        else:
            result = bench_highway(args.highway_scenario, args.decisions, args.seed)
        print(json.dumps(result))
        return
    for scenario in args.scenario:
        _report(scenario, args)
    if args.only_paired:
        return
    highway = [
        _in_subprocess("highway", args, args.highway_scenario, args.seed + run)
        for run in range(max(1, args.runs // 2))
    ]
    print(
        f"highway-env {args.highway_scenario}: "
        f"{statistics.median(r['decisions_per_s'] for r in highway):.0f} decisions/s "
        "(DrivingEnv, same loop)"
    )


def _report(scenario: str, args: argparse.Namespace) -> None:
    """Measure the SUMO parts on ``scenario`` and print them."""

    rows: dict[str, list[dict]] = {name: [] for name in ("raw", "env", "vector1", "vector2")}
    rows.update(pool1=[], pool2=[], replay=[], alone=[], twins=[])
    for run in range(args.runs):  # interleaved, so drift in machine load hits all alike
        seed = args.seed + run
        raw, env, replay = bench_paired(args, scenario, seed, replay=args.replay)
        rows["raw"].append(raw)
        rows["env"].append(env)
        if replay is not None:
            rows["replay"].append(replay)
        if args.only_paired:
            continue
        rows["vector1"].append(_in_subprocess("vector", args, scenario, seed, workers=1))
        rows["vector2"].append(_in_subprocess("vector", args, scenario, seed, workers=2))
        rows["pool1"].append(_in_subprocess("pool", args, scenario, seed, workers=1))
        rows["pool2"].append(_in_subprocess("pool", args, scenario, seed, workers=2))
        rows["alone"].append(bench_twins(scenario, args.decisions, seed, 1))
        rows["twins"].append(bench_twins(scenario, args.decisions, seed, 2))

    def median(kind: str, key: str = "decisions_per_s") -> float:
        values = (r[key] for r in rows[kind])  # a per-worker list: its mean
        return statistics.median(statistics.mean(v) if isinstance(v, list) else v for v in values)

    raw, env = median("raw"), median("env")
    raw_cpu, env_cpu = median("raw", "decisions_per_cpu_s"), median("env", "decisions_per_cpu_s")
    load = ", ".join(f"{x:.1f}" for x in os.getloadavg())
    print(
        f"scenario {scenario}: {args.decisions} decisions per run, median of {args.runs}; "
        f"{os.cpu_count()} CPUs, load average {load}"
    )
    print(
        f"  raw libsumo loop      {raw:8.0f} decisions/s  "
        f"({median('raw', 'vehicles'):.0f} vehicles in the simulation, "
        f"{median('raw', 'neighbours'):.1f} within the radius)"
    )
    print(
        f"  SUMO DrivingEnv       {env:8.0f} decisions/s  = {env / raw:.2f}x raw  "
        f"(reset {median('env', 'reset_s') * 1000:.0f} ms, not timed)"
    )
    print(
        f"    with its resets     {median('env', 'with_resets_per_s'):8.0f} decisions/s  "
        f"({median('env', 'episodes'):.0f} episodes per run)"
    )
    print(
        f"  per CPU-second (independent of other load): raw {raw_cpu:.0f}, "
        f"DrivingEnv {env_cpu:.0f} decisions/s = {env_cpu / raw_cpu:.2f}x raw"
    )
    if rows["replay"]:
        replay, replay_cpu = median("replay"), median("replay", "decisions_per_cpu_s")
        print(
            f"  raw loop replaying the env's maneuvers (--replay, part 1b) {replay:.0f} "
            f"decisions/s: DrivingEnv = {env / replay:.2f}x it; per CPU-second {replay_cpu:.0f}: "
            f"DrivingEnv = {env_cpu / replay_cpu:.2f}x it"
        )
    if args.split:
        parts = [("raw", "raw loop"), ("env", "DrivingEnv")]
        if rows["replay"]:
            parts.append(("replay", "replaying loop"))
        print(
            "  CPU a decision (--split), SUMO's step + the rest: "
            + "; ".join(
                f"{label} {median(kind, 'sumo_step_ms'):.2f} + {median(kind, 'rest_ms'):.2f} ms"
                for kind, label in parts
            )
        )
    if args.only_paired:
        return
    one, two = median("vector1"), median("vector2")
    parent1, parent2 = median("vector1", "parent_cpu_ms"), median("vector2", "parent_cpu_ms")
    print(f"  AsyncVectorEnv 1 env  {one:8.0f} decisions/s  (parent CPU {parent1:.2f} ms a step)")
    print(
        f"  AsyncVectorEnv 2 envs {two:8.0f} decisions/s  = {two / one:.2f}x one worker  "
        f"(parent CPU {parent2:.2f} ms a step)"
    )
    pool1, pool2 = median("pool1"), median("pool2")
    print(
        f"  training pool, rollout chunks: 1 worker {pool1:.0f}, 2 workers {pool2:.0f} "
        f"decisions/s = {pool2 / pool1:.2f}x one (parent CPU "
        f"{median('pool1', 'parent_cpu_ms'):.2f} / {median('pool2', 'parent_cpu_ms'):.2f} ms a "
        "decision)"
    )
    one_cpu = median("pool1", "worker_cpu_ms")
    two_cpu = statistics.median(c for r in rows["pool2"] for c in r["worker_cpu_ms"])
    first_cpu = statistics.median(r["worker_cpu_ms"][0] for r in rows["pool2"])
    print(
        f"    CPU per decision (steadier than wall time): 1 worker {one_cpu:.2f} ms, 2 workers "
        f"{two_cpu:.2f} ms each (worker 0, the same work as the 1 worker's: {first_cpu:.2f} "
        f"ms = {first_cpu / one_cpu - 1:+.0%}); share of the wall time each worker ran: 1 worker "
        f"{median('pool1', 'worker_busy'):.2f}, 2 workers "
        + " / ".join(f"{b:.2f}" for b in rows["pool2"][len(rows["pool2"]) // 2]["worker_busy"])
        + f"; the chunks' lockstep allows at most {median('pool2', 'lockstep_bound'):.2f}x one "
        "worker with a free core each"
    )
    alone = statistics.median(r["cpu_ms"][0] for r in rows["alone"])
    beside = statistics.median(r["cpu_ms"][0] for r in rows["twins"])
    print(
        f"    the same decisions in a plain DrivingEnv process (part 4b, no pool): alone "
        f"{alone:.2f} ms of CPU a decision, beside a second such process {beside:.2f} ms = "
        f"{beside / alone - 1:+.0%} (what the machine charges a second process; the pool's "
        "worker 0 beyond that is the pool's)"
    )


if __name__ == "__main__":
    main()
