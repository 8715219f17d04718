"""Benchmark (issue 24): env workers on Ray beside the local pool, same machine and budget.

For each agent (DQN: two staggered groups; PPO: rollouts played in the workers) and each
scenario, train ``--decisions`` on 2 envs through ``training.train.train`` (what
``drive-rl train`` runs) once on local worker processes and once with every env in a Ray actor
(a local Ray started on 127.0.0.1, or ``--ray ADDRESS``), and report decisions per second of the
training loop (from the pool being ready to its last decision: the workers' and actors'
start-up is reported apart), their ratio, and the round trip of one actor call (a no-op
method) against one call through a local worker's pipe: the overhead every step pays on Ray.

    .venv/bin/python tools/bench_ray.py --decisions 600
    .venv/bin/python tools/bench_ray.py --decisions 600 --scenarios highway sumo-highway

Timings on a shared machine are noisy: run it on an idle one, several times.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

os.environ.setdefault("SDL_VIDEODRIVER", "dummy")
os.environ.setdefault("OMP_NUM_THREADS", "1")
os.environ.setdefault("RAY_AUTH_MODE", "token")  # Ray 2.60: read at import


class Clock:
    """A training hook that notes the time of its first and last step call."""

    def __init__(self) -> None:
        self.first: float | None = None
        self.last = 0.0

    def keeps(self, episode: int) -> bool:
        return False

    def episode_start(self, *args: Any) -> None:
        pass

    def step(self, *args: Any) -> None:
        now = time.perf_counter()
        if self.first is None:
            self.first = now
        self.last = now

    def episode_end(self, *args: Any) -> None:
        pass

    def close(self) -> None:
        pass


class TimedPools:
    """A ``PoolMaker`` that notes when the training pool is ready (the loop starts then)."""

    def __init__(self, inner: Any) -> None:
        self.inner, self.ready = inner, 0.0

    def training_pool(self, scenario: Any, n_envs: int, agent: object) -> Any:
        pool = self.inner.training_pool(scenario, n_envs, agent)
        self.ready = time.perf_counter()
        return pool

    def pool(self, scenario: Any, n_envs: int) -> Any:
        return self.inner.pool(scenario, n_envs)


def train_once(scenario: str, agent: str, decisions: int, remote: Any) -> dict[str, float]:
    from drive_rl.agents.registry import get_agent
    from drive_rl.training.hooks import RunOutputs
    from drive_rl.training.presets import resolve_config
    from drive_rl.training.train import TrainSettings, train

    settings = TrainSettings(
        scenario=scenario,
        agent=agent,
        steps=decisions,
        seed=0,
        envs=2,
        checkpoint_every=10**9,
        eval_every=0,
        eval_episodes=0,
        record_every=1,  # the clock hook sees every step; it keeps no episode
    )
    config_cls, _ = get_agent(agent)
    from drive_rl.traffic.scenario import load_scenario

    config = resolve_config(config_cls, agent, load_scenario(scenario).name, None, [])
    from drive_rl.training.local_pool import LocalPoolMaker

    clock = Clock()
    pools = TimedPools(remote or LocalPoolMaker())
    with tempfile.TemporaryDirectory() as folder:
        started = time.perf_counter()
        train(
            settings,
            config,
            Path(folder),
            progress=False,
            outputs=RunOutputs(episode_recorder=lambda *args: clock),
            remote=pools,
        )
        total = time.perf_counter() - started
    loop_s = clock.last - pools.ready  # first reset to last step (PPO's chunks: whole rollouts)
    return {
        "decisions_per_s": decisions / loop_s if loop_s > 0 else float("nan"),
        "start_s": pools.ready - started,
        "total_s": total,
    }


def call_overhead_ms(scenario: str, calls: int) -> dict[str, float]:
    """Round trip of one no-op call: to a Ray actor, and through a local worker's pipe."""
    import ray

    from drive_rl.traffic.scenario import load_scenario
    from drive_rl.training.local_pool import LocalPool
    from drive_rl.training.ray_pool import RayPool

    loaded = load_scenario(scenario)
    pool = RayPool(loaded, 1)
    try:
        actor = pool.actors[0]
        ray.get(actor.place.remote())
        started = time.perf_counter()
        for _ in range(calls):
            ray.get(actor.place.remote())
        ray_ms = (time.perf_counter() - started) / calls * 1e3
    finally:
        pool.close()
    local = LocalPool(loaded, 1, workers=True)
    try:
        vector = local.vectors[0]
        vector.get_attr("index")  # type: ignore[attr-defined]
        started = time.perf_counter()
        for _ in range(calls):
            vector.get_attr("index")  # type: ignore[attr-defined]
        pipe_ms = (time.perf_counter() - started) / calls * 1e3
    finally:
        local.close()
    return {"ray_actor_call_ms": ray_ms, "local_pipe_call_ms": pipe_ms}


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--decisions", type=int, default=600, help="per run, over 2 envs")
    parser.add_argument("--agents", nargs="+", default=["dqn", "ppo"])
    parser.add_argument("--scenarios", nargs="+", default=["highway"])
    parser.add_argument("--calls", type=int, default=200, help="no-op calls timed")
    parser.add_argument("--ray", default=None, metavar="ADDRESS", help="default: a local Ray")
    parser.add_argument("--json", type=Path, default=None, help="also write the results here")
    args = parser.parse_args(argv)

    from drive_rl.training.ray_pool import RayPoolMaker

    remote = RayPoolMaker(args.ray)
    rows = []
    for scenario in args.scenarios:
        for agent in args.agents:
            local = train_once(scenario, agent, args.decisions, None)
            on_ray = train_once(scenario, agent, args.decisions, remote)
            rows.append({"scenario": scenario, "agent": agent, "local": local, "ray": on_ray})
    overhead = call_overhead_ms(args.scenarios[0], args.calls)
    print(f"{args.decisions} decisions on 2 envs; decisions/s of the training loop")
    print("| scenario | agent | local | Ray | Ray / local | start local / Ray [s] |")
    print("| --- | --- | --- | --- | --- | --- |")
    for row in rows:
        lo, ra = row["local"], row["ray"]
        ratio = ra["decisions_per_s"] / lo["decisions_per_s"]
        print(
            f"| {row['scenario']} | {row['agent']} | {lo['decisions_per_s']:.0f} | "
            f"{ra['decisions_per_s']:.0f} | {ratio:.2f} | "
            f"{lo['start_s']:.1f} / {ra['start_s']:.1f} |"
        )
    print(
        f"one no-op call: Ray actor {overhead['ray_actor_call_ms']:.2f} ms, "
        f"local worker pipe {overhead['local_pipe_call_ms']:.2f} ms"
    )
    if args.json is not None:
        args.json.write_text(json.dumps({"runs": rows, "overhead": overhead}, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
