"""Training speed, whole commands: ``drive-rl train`` against Stable-Baselines3 as users run it.

Each job is a fresh process timed from its start to its exit, imports, env start-up, learning,
evaluation and writing included, one after the other (never two at once):

- ``drive-rl dqn`` / ``drive-rl ppo``: ``python -m drive_rl train --agent A --steps N --envs E
  --seed S`` with every default (the shipped presets, checkpoints, the final evaluation of 10
  episodes, a recording every 50th episode, the learning curve); ``--no-progress`` only.
- ``sb3 dqn raw`` / ``sb3 ppo raw``: the highway-env documentation's script: raw
  ``gym.make("highway-fast-v0")`` (PPO: ``make_vec_env`` with E ``SubprocVecEnv`` workers),
  SB3's DQN / PPO with the documented settings, ``learn(N)``, ``save``; SB3's own torch
  threads, as the script leaves them.
- ``sb3 dqn ours-env`` / ``sb3 ppo ours-env``: the same SB3 on drive-rl's ``highway`` DrivingEnv
  with our hyperparameters (``agents/peers.py``).

Per job: the median over ``--repeats`` (each repeat a new seed) of the wall-clock seconds and
of the CPU seconds of the whole process tree (workers and forkserver included: this script is
their sub-reaper, so orphans are waited for and counted); the load average beside every figure.
On a shared machine the CPU seconds are the steadier figure.

    .venv/bin/python tools/bench_train.py                       # DQN 3000, PPO 6144, 3 repeats
    .venv/bin/python tools/bench_train.py --agents dqn --repeats 1 --steps-dqn 600
"""

from __future__ import annotations

import argparse
import ctypes
import json
import os
import resource
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

PR_SET_CHILD_SUBREAPER = 36


# --- the SB3 scripts, one job per process -----------------------------------------------------
def sb3_job(agent: str, env_kind: str, steps: int, envs: int, seed: int, out: Path) -> None:
    """What highway-env's documentation runs (``raw``), or SB3 on our env (``ours-env``)."""
    import gymnasium as gym
    import highway_env  # noqa: F401  (registers highway-fast-v0, as the docs' script does)
    from stable_baselines3 import DQN, PPO
    from stable_baselines3.common.env_util import make_vec_env
    from stable_baselines3.common.vec_env import SubprocVecEnv

    from drive_rl.agents.peers import highway_env_docs_ppo_kwargs, sb3_dqn_kwargs, sb3_ppo_kwargs

    # SB3's logger makes a folder in the temp folder (``SB3-<date>``) and leaves it there:
    # this job's own folder instead, removed with it
    os.environ["SB3_LOGDIR"] = str(out / "sb3-log")
    raw = env_kind == "raw"
    # "module:id": SubprocVecEnv's forkserver workers import the module that registers the id
    env_id = "highway_env:highway-fast-v0" if raw else "drive_rl:drive_rl/Driving-v0"
    env_kwargs = None if raw else {"scenario": "highway"}
    if agent == "dqn":
        kwargs = sb3_dqn_kwargs(None if raw else _our_config("dqn"))  # (the same values)
        model: Any = DQN("MlpPolicy", gym.make(env_id, **(env_kwargs or {})), **kwargs, seed=seed)
    else:
        vec = make_vec_env(
            env_id,
            n_envs=envs,
            seed=seed,
            env_kwargs=env_kwargs,
            vec_env_cls=SubprocVecEnv if envs > 1 else None,
        )
        kwargs = highway_env_docs_ppo_kwargs(envs) if raw else sb3_ppo_kwargs(_our_config("ppo"))
        model = PPO("MlpPolicy", vec, **kwargs, seed=seed)
    model.learn(total_timesteps=steps)
    model.save(out / "model")
    model.get_env().close()


def _our_config(agent: str) -> Any:
    from drive_rl.agents.registry import get_agent
    from drive_rl.training.presets import resolve_config

    return resolve_config(get_agent(agent)[0], agent, "highway")


# --- timing a whole process tree ---------------------------------------------------------------
def timed(command: list[str]) -> tuple[float, float]:
    """Wall seconds from start to exit of ``command``, and CPU seconds of it and every process
    it started (reaped here as their sub-reaper)."""
    libc = ctypes.CDLL(None, use_errno=True)
    if libc.prctl(PR_SET_CHILD_SUBREAPER, 1, 0, 0, 0) != 0:
        print("bench_train: not a sub-reaper: worker CPU seconds may be missed", file=sys.stderr)
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    start = time.perf_counter()
    done = subprocess.run(command, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    wall = time.perf_counter() - start
    if done.returncode != 0:
        raise SystemExit(f"{' '.join(command)}: exit {done.returncode}\n{done.stderr[-3000:]}")
    deadline = time.monotonic() + 30.0  # orphans (a forkserver, its workers) end on their own
    while time.monotonic() < deadline:
        try:
            pid, _ = os.waitpid(-1, os.WNOHANG)
        except ChildProcessError:
            break
        if pid == 0:
            time.sleep(0.05)
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    cpu = (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)
    return wall, cpu


def _command(job: str, steps: int, envs: int, seed: int, folder: Path) -> list[str]:
    tool, agent, side = job.split()
    if tool == "drive-rl":
        return [
            sys.executable, "-m", "drive_rl", "train", "--scenario", "highway", "--agent",
            agent, "--steps", str(steps), "--envs", str(envs), "--seed", str(seed),
            "--out", str(folder / "run"), "--no-progress",
        ]  # fmt: skip
    return [
        sys.executable, __file__, "--job", agent, side, "--steps-dqn", str(steps),
        "--envs", str(envs), "--seed", str(seed), "--out", str(folder),
    ]  # fmt: skip


def _load() -> str:
    return "/".join(f"{x:.1f}" for x in os.getloadavg())


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--agents", nargs="+", default=["dqn", "ppo"], choices=["dqn", "ppo"])
    parser.add_argument(
        "--peers",
        nargs="+",
        default=["raw", "ours-env"],
        choices=["raw", "ours-env"],
        help="SB3 on raw highway-fast-v0 / on ours",
    )
    parser.add_argument("--steps-dqn", type=int, default=3000, help="DQN decisions per run")
    parser.add_argument("--steps-ppo", type=int, default=6144, help="PPO decisions per run")
    parser.add_argument("--envs", type=int, default=2, help="envs, both sides (SB3 DQN: 1)")
    parser.add_argument("--repeats", type=int, default=3, help="fresh processes per job")
    parser.add_argument("--json", default=None, help="write every figure here")
    parser.add_argument("--job", nargs=2, default=None, help=argparse.SUPPRESS)
    parser.add_argument("--seed", type=int, default=0, help=argparse.SUPPRESS)
    parser.add_argument("--out", default=None, help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.job is not None:
        sb3_job(*args.job, args.steps_dqn, args.envs, args.seed, Path(args.out))
        return 0
    jobs = []
    for agent in args.agents:
        jobs.append(f"drive-rl {agent} ours")
        jobs += [f"sb3 {agent} {peer}" for peer in args.peers]
    figures: dict[str, list[dict[str, float]]] = {job: [] for job in jobs}
    print(f"cores {os.cpu_count()}, load average {_load()} at the start", flush=True)
    for repeat in range(args.repeats):
        for job in jobs:  # interleaved: a change of load hits every job alike
            steps = args.steps_dqn if " dqn " in job else args.steps_ppo
            with tempfile.TemporaryDirectory(prefix="bench-train-") as tmp:
                load = _load()
                wall, cpu = timed(_command(job, steps, args.envs, repeat, Path(tmp)))
            figures[job].append({"wall_s": wall, "cpu_s": cpu, "seed": repeat})
            print(
                f"{job:<22} seed {repeat}: {wall:6.1f} s wall, {cpu:6.1f} CPU s "
                f"({steps} decisions; load before {load}, after {_load()})",
                flush=True,
            )
    print(f"\nmedians of {args.repeats} (load average now {_load()}):")
    median = {
        job: {k: statistics.median(r[k] for r in runs) for k in ("wall_s", "cpu_s")}
        for job, runs in figures.items()
    }
    for job, m in median.items():
        line = f"{job:<22} {m['wall_s']:6.1f} s wall, {m['cpu_s']:6.1f} CPU s"
        ours = median.get(f"drive-rl {job.split()[1]} ours")
        if ours is not None and not job.startswith("drive-rl"):
            line += (
                f"   drive-rl is {m['wall_s'] / ours['wall_s']:.2f}x faster wall, "
                f"{m['cpu_s'] / ours['cpu_s']:.2f}x per CPU second"
            )
        print(line)
    if args.json:
        Path(args.json).write_text(json.dumps({"runs": figures, "medians": median}, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
