"""Benchmark (issue 5): our PPO against Stable-Baselines3's PPO on the default highway scenario,
with our A2C and REINFORCE beside them and the IDLE / always-SLOWER baselines as yardsticks.

The full protocol (about 12 minutes per seed and algorithm on one core of the reference machine)::

    .venv/bin/python tools/bench_ppo.py --steps 50000 --seeds 0 1 2 --eval-episodes 50

Targets for PPO: collision rate <= 15 %, mean speed above IDLE's, return above always-SLOWER's;
against SB3's PPO (same env, budget and number of envs): at least as good on collision rate and
return, and at least 1.5x faster in wall-clock training time.

Our agents train through the one training loop (``LocalPool`` + ``EpisodeLoop``, what
``drive-rl train`` runs, without its checkpoints and logs) with the shipped presets. SB3's PPO
trains on the same ``DrivingEnv`` with our PPO's hyperparameters for the scenario (the shipped
presets and ``--set``, turned into SB3's keywords by ``agents/peers.sb3_ppo_kwargs``: [256, 256],
lr 5e-4, minibatches of 64, 10 epochs, 768 decisions per env per rollout, entropy 0.01, gamma 0.9
on ``highway``; before 2026-12-20 its rollout was 768 decisions over all envs and its entropy
SB3's 0), so the two differ in their implementations, not in the task's horizon. Every policy is
then evaluated greedily through the same loop on the same held-out seeds. Training time counts
building the envs and the agent as well as learning, for both.

Each (algorithm, seed) runs in a process of its own and writes ``OUT/<algorithm>-s<seed>.json``;
a run that is stopped keeps what it finished, rerunning skips it, and ``--report`` only
re-reads OUT.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

OURS = ("ppo", "a2c", "reinforce")
ALGORITHMS = ("ppo", "sb3-ppo", "a2c", "reinforce")
REPORTED = (
    "return",
    "collision",
    "success",
    "mean_speed_mps",
    "distance_m",
    "lane_changes_per_km",
    "length",
)


# --- one job per process ----------------------------------------------------------------------
def _evaluate(agent: Any, args: argparse.Namespace) -> dict[str, dict[str, float]]:
    from drive_rl.traffic.scenario import load_scenario
    from drive_rl.training.evaluate import evaluate_on

    result = evaluate_on(
        agent,
        load_scenario(args.eval_scenario or args.scenario),
        args.eval_episodes,
        first_seed=args.eval_seed,
        n_envs=args.envs,
    )
    return result.metrics


def _our_config(agent: str, args: argparse.Namespace) -> Any:
    """Our agent's configuration for the scenario: the shipped presets, then ``--set``."""
    from drive_rl.agents.registry import get_agent
    from drive_rl.traffic.scenario import load_scenario
    from drive_rl.training.presets import resolve_config

    name = load_scenario(args.scenario).name
    return resolve_config(get_agent(agent)[0], agent, name, sets=args.set)


def _train_ours(args: argparse.Namespace) -> dict[str, Any]:
    from drive_rl.agents.registry import get_agent
    from drive_rl.env.driving_env import env_spaces
    from drive_rl.traffic.scenario import load_scenario
    from drive_rl.training.forkserver import start_workers_early
    from drive_rl.training.local_pool import training_pool
    from drive_rl.training.loop import EpisodeLoop
    from drive_rl.training.seeds import training_seeds

    start, start_cpu = time.perf_counter(), time.process_time()
    scenario = load_scenario(args.scenario)
    _, agent_cls = get_agent(args.job)
    config = _our_config(args.job, args)
    start_workers_early(scenario, args.envs)  # as drive-rl train: they start while the agent
    agent = agent_cls(*env_spaces(scenario), config, args.seed)  # is built
    pool = training_pool(scenario, args.envs, agent_cls)  # as drive-rl train
    loop = EpisodeLoop(
        pool, agent, training_seeds(args.seed), explore=True, learn=True, max_decisions=args.steps
    )
    loop.start()
    returns: list[float] = []
    while loop.decisions < args.steps:
        returns += [f.summary["return"] for f in loop.step().finished]
    pool.close()
    train_s = time.perf_counter() - start
    # CPU seconds of this process: with one env (no workers) all the work, and less at the mercy
    # of other processes sharing the cores than wall-clock
    train_cpu_s = time.process_time() - start_cpu
    return {
        "decisions": loop.decisions,
        "train_s": train_s,
        "train_cpu_s": train_cpu_s,
        "train_returns": returns,
        "config": repr(config),
        "metrics": _evaluate(agent, args),
    }


class _SB3Policy:
    """An SB3 model behind our Agent protocol, so it is evaluated by the same loop."""

    name = "sb3-ppo"

    def __init__(self, model: Any) -> None:
        self.model = model

    def act(self, obs: Any, mask: Any, *, explore: bool) -> Any:
        import numpy as np

        from drive_rl.agents.base import ActOutput

        actions, _ = self.model.predict(obs, deterministic=not explore)
        return ActOutput(actions=np.asarray(actions, np.int64))

    def observe(self, transition: Any) -> dict[str, float]:
        return {}

    def state_dict(self) -> dict[str, Any]:
        return {}

    def load_state_dict(self, state: dict[str, Any]) -> None:
        pass


def _train_sb3(args: argparse.Namespace) -> dict[str, Any]:
    from stable_baselines3 import PPO
    from stable_baselines3.common.env_util import make_vec_env
    from stable_baselines3.common.logger import Logger
    from stable_baselines3.common.vec_env import DummyVecEnv, SubprocVecEnv

    from drive_rl.agents.peers import sb3_ppo_kwargs
    from drive_rl.env.driving_env import DrivingEnv

    start, start_cpu = time.perf_counter(), time.process_time()
    subproc = args.envs > 1  # as our pool: one worker process per env where there are several
    vec = make_vec_env(
        DrivingEnv,
        n_envs=args.envs,
        seed=args.seed,
        env_kwargs={"scenario": args.scenario},
        vec_env_cls=SubprocVecEnv if subproc else DummyVecEnv,
        vec_env_kwargs={"start_method": "forkserver"} if subproc else None,
    )
    config = _our_config("ppo", args)  # SB3 gets our hyperparameters (agents/peers.py)
    model = PPO("MlpPolicy", vec, **sb3_ppo_kwargs(config), seed=args.seed, device="cpu", verbose=0)
    model.set_logger(Logger(folder=None, output_formats=[]))  # no SB3-* folder left in /tmp
    model.learn(total_timesteps=args.steps)
    returns = [float(e["r"]) for e in model.ep_info_buffer or []]
    vec.close()
    train_s = time.perf_counter() - start
    # CPU seconds of this process: with one env (no workers) all the work, and less at the mercy
    # of other processes sharing the cores than wall-clock
    train_cpu_s = time.process_time() - start_cpu
    return {
        "decisions": int(model.num_timesteps),
        "train_s": train_s,
        "train_cpu_s": train_cpu_s,
        "train_returns": returns,
        "config": f"sb3_ppo_kwargs of {config!r}",
        "metrics": _evaluate(_SB3Policy(model), args),
    }


def _baselines(args: argparse.Namespace) -> dict[str, Any]:
    from drive_rl.agents.baselines import Idle, Slower

    out = {}
    for cls in (Idle, Slower):
        out[cls.name] = _evaluate(cls(None, None), args)  # type: ignore[arg-type]
    return out


def run_job(args: argparse.Namespace) -> None:
    import torch

    torch.set_num_threads(1)  # both sides: one thread is as fast for these networks
    out = Path(args.out)
    if args.job == "baselines":
        result: dict[str, Any] = _baselines(args)
        path = out / "baselines.json"
    else:
        result = _train_sb3(args) if args.job == "sb3-ppo" else _train_ours(args)
        result.update(algorithm=args.job, seed=args.seed, steps=args.steps, envs=args.envs)
        path = out / f"{args.job}-s{args.seed}.json"
    path.write_text(json.dumps(result, indent=1))


# --- orchestration and the report ---------------------------------------------------------------
def _mean(xs: list[float]) -> float:
    return sum(xs) / len(xs) if xs else float("nan")


def _std(xs: list[float]) -> float:
    m = _mean(xs)
    return (sum((x - m) ** 2 for x in xs) / len(xs)) ** 0.5 if xs else float("nan")


def report(out: Path) -> str:
    rows = {}
    for algorithm in ALGORITHMS:
        runs = [json.loads(p.read_text()) for p in sorted(out.glob(f"{algorithm}-s*.json"))]
        if not runs:
            continue
        row: dict[str, Any] = {
            "seeds": [r["seed"] for r in runs],
            "decisions": [r["decisions"] for r in runs],
        }
        for key in REPORTED:
            per_seed = [r["metrics"][key]["mean"] for r in runs]
            row[key] = {"mean": _mean(per_seed), "std_over_seeds": _std(per_seed)}
        row["train_s"] = _mean([r["train_s"] for r in runs])
        if all("train_cpu_s" in r for r in runs):
            row["cpu_s_per_decision"] = _mean([r["train_cpu_s"] / r["decisions"] for r in runs])
        row["decisions_per_s"] = _mean([r["decisions"] / r["train_s"] for r in runs])
        rows[algorithm] = row
    baselines_path = out / "baselines.json"
    baselines = json.loads(baselines_path.read_text()) if baselines_path.is_file() else {}

    lines = [
        "| policy | seeds | return | collision | success | mean speed m/s | lane changes/km"
        " | train s | decisions/s |",
        "|---" * 9 + "|",
    ]
    for name, row in rows.items():
        lines.append(
            f"| {name} | {len(row['seeds'])} | {row['return']['mean']:.2f} "
            f"+- {row['return']['std_over_seeds']:.2f} | {row['collision']['mean']:.2f} "
            f"| {row['success']['mean']:.2f} | {row['mean_speed_mps']['mean']:.2f} "
            f"| {row['lane_changes_per_km']['mean']:.2f} | {row['train_s']:.0f} "
            f"| {row['decisions_per_s']:.1f} |"
        )
    for name, metrics in baselines.items():
        lines.append(
            f"| {name} (baseline) | - | {metrics['return']['mean']:.2f} "
            f"| {metrics['collision']['mean']:.2f} | {metrics['success']['mean']:.2f} "
            f"| {metrics['mean_speed_mps']['mean']:.2f} "
            f"| {metrics['lane_changes_per_km']['mean']:.2f} | - | - |"
        )
    checks = []
    ppo, sb3 = rows.get("ppo"), rows.get("sb3-ppo")
    if ppo:
        checks.append(("PPO collision rate <= 0.15", ppo["collision"]["mean"] <= 0.15))
        if "idle" in baselines:
            checks.append(
                (
                    "PPO mean speed > IDLE's",
                    ppo["mean_speed_mps"]["mean"] > baselines["idle"]["mean_speed_mps"]["mean"],
                )
            )
        if "slower" in baselines:
            checks.append(
                (
                    "PPO return > always-SLOWER's",
                    ppo["return"]["mean"] > baselines["slower"]["return"]["mean"],
                )
            )
    if ppo and sb3:
        checks.append(
            ("PPO collision <= SB3 PPO's", ppo["collision"]["mean"] <= sb3["collision"]["mean"])
        )
        checks.append(("PPO return >= SB3 PPO's", ppo["return"]["mean"] >= sb3["return"]["mean"]))
        # per decision: SB3 rounds its budget up to whole rollouts (768 decisions)
        speedup = ppo["decisions_per_s"] / sb3["decisions_per_s"]
        checks.append(
            (f"PPO >= 1.5x faster than SB3 per decision (measured {speedup:.2f}x)", speedup >= 1.5)
        )
        if "cpu_s_per_decision" in ppo and "cpu_s_per_decision" in sb3:
            cpu = sb3["cpu_s_per_decision"] / ppo["cpu_s_per_decision"]
            checks.append(
                (
                    f"PPO >= 1.5x less CPU per decision than SB3 (measured {cpu:.2f}x, "
                    "one env only)",
                    cpu >= 1.5,
                )
            )
    lines.append("")
    lines += [f"- [{'x' if ok else ' '}] {text}" for text, ok in checks]
    text = "\n".join(lines)
    (out / "summary.json").write_text(
        json.dumps({"rows": rows, "baselines": baselines, "checks": dict(checks)}, indent=1)
    )
    (out / "report.md").write_text(text + "\n")
    return text


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scenario", default="highway")
    parser.add_argument(
        "--eval-scenario",
        default=None,
        help="evaluate the trained agents and the baselines here (default: --scenario); e.g. "
        "train on highway-intervene, evaluate on highway",
    )
    parser.add_argument("--steps", type=int, default=50_000, help="training decisions per run")
    parser.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    parser.add_argument("--envs", type=int, default=1, help="envs per run, both sides")
    parser.add_argument("--eval-episodes", type=int, default=50)
    parser.add_argument("--eval-seed", type=int, default=10_000, help="first held-out seed")
    parser.add_argument("--algorithms", nargs="+", default=list(ALGORITHMS), choices=ALGORITHMS)
    parser.add_argument(
        "--set",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="override a hyperparameter of our agents (repeatable)",
    )
    parser.add_argument(
        "--parallel",
        type=int,
        default=1,
        help="jobs at once, one process each (timings then share the cores)",
    )
    parser.add_argument("--out", default="runs/bench-ppo")
    parser.add_argument("--report", action="store_true", help="only rebuild the report from OUT")
    parser.add_argument("--job", default=None, help=argparse.SUPPRESS)
    parser.add_argument("--seed", type=int, default=0, help=argparse.SUPPRESS)
    args = parser.parse_args()
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    if args.job is not None:
        run_job(args)
        return
    if not args.report:
        jobs = [("baselines", 0)] + [(a, s) for s in args.seeds for a in args.algorithms]
        running: list[tuple[str, float, subprocess.Popen]] = []
        for job, seed in jobs:
            name = "baselines.json" if job == "baselines" else f"{job}-s{seed}.json"
            if (out / name).is_file():
                print(f"{name}: done already, skipped", flush=True)
                continue
            command = [
                sys.executable,
                __file__,
                "--job",
                job,
                "--seed",
                str(seed),
                "--scenario",
                args.scenario,
                "--eval-scenario",
                args.eval_scenario or args.scenario,
                "--steps",
                str(args.steps),
                "--envs",
                str(args.envs),
                "--eval-episodes",
                str(args.eval_episodes),
                "--eval-seed",
                str(args.eval_seed),
                "--out",
                str(out),
            ]
            for item in args.set:
                command += ["--set", item]
            while len(running) >= args.parallel:
                running = _reap(running)
            running.append((name, time.perf_counter(), subprocess.Popen(command)))
        while running:
            running = _reap(running)
    print(report(out))


def _reap(
    running: list[tuple[str, float, subprocess.Popen]],
) -> list[tuple[str, float, subprocess.Popen]]:
    """Wait a moment; report and drop the jobs that finished (a failed one stops the run)."""
    time.sleep(1.0)
    still = []
    for name, start, process in running:
        code = process.poll()
        if code is None:
            still.append((name, start, process))
        elif code != 0:
            raise SystemExit(f"{name}: job failed with exit code {code}")
        else:
            print(f"{name}: {time.perf_counter() - start:.0f} s", flush=True)
    return still


if __name__ == "__main__":
    main()
