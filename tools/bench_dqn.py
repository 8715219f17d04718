"""Benchmark: drive-rl's DQN against Stable-Baselines3's DQN and the baselines, on highway.

Same env (drive-rl's ``highway`` scenario: highway-fast-v0's configuration, drive-rl's shared
observation and normalised reward), same budget of decisions, same evaluation (the one loop,
greedy, on held-out seeds 10000..). SB3 takes our DQNConfig's hyperparameters
(``agents/peers.py``), the highway-env documentation's: MlpPolicy [256, 256], lr 5e-4, buffer
15000, learning_starts 200, batch 32, gamma 0.8, train_freq 1, target_update_interval 50 (SB3's
default exploration: 1.0 -> 0.05 over 10 %).

Targets (issue 4): collision rate <= 15 %, mean speed above IDLE's, return above always-SLOWER's;
at least as good as SB3 on collision rate and return, and at least 1.5x faster in wall-clock.

    .venv/bin/python tools/bench_dqn.py                      # 20,000 decisions, seeds 0 1 2
    .venv/bin/python tools/bench_dqn.py --steps 2000 --seeds 0 --eval-episodes 5   # a smoke run
    .venv/bin/python tools/bench_dqn.py --scenario highway-intervene --eval-scenario highway

Training speed of whole commands against SB3 as users run it: tools/bench_train.py. The
training wall-clock here excludes evaluation and one-off imports for both (ours: ``drive-rl
train``'s own code path from building the env pool and agent to the last checkpoint, with
metrics.jsonl, recordings off; SB3: building its env and model, then ``model.learn``). One torch
thread each.
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np

SCENARIO = "highway"  # --scenario; the targets' baselines always run on "highway" as well
EVAL_SCENARIO = "highway"  # --eval-scenario: where both trained agents are evaluated


def _ours(steps: int, seed: int, envs: int, eval_episodes: int, overrides: list[str]) -> dict:
    from drive_rl.agents.registry import get_agent
    from drive_rl.traffic.scenario import load_scenario
    from drive_rl.training.checkpoint import load_checkpoint
    from drive_rl.training.evaluate import evaluate_on
    from drive_rl.training.presets import resolve_config
    from drive_rl.training.train import TrainSettings, train

    scenario = load_scenario(SCENARIO)
    config_cls, agent_cls = get_agent("dqn")
    config = resolve_config(config_cls, "dqn", scenario.name, None, overrides)
    settings = TrainSettings(
        scenario=SCENARIO,
        agent="dqn",
        steps=steps,
        seed=seed,
        envs=envs,
        checkpoint_every=max(steps // 4, 1),
        eval_every=0,
        eval_episodes=0,
        record_every=0,
    )
    with tempfile.TemporaryDirectory() as tmp:
        run_dir = Path(tmp) / "run"
        run_dir.mkdir()
        t0, cpu0 = time.perf_counter(), time.process_time()
        train(settings, config, run_dir, progress=False)
        train_s, train_cpu_s = time.perf_counter() - t0, time.process_time() - cpu0
        state = load_checkpoint(run_dir / "checkpoints" / "latest.pt")
    from drive_rl.commands.evaluate import Candidate, build_policy
    from drive_rl.env.driving_env import env_spaces

    spaces: tuple[Any, Any] = env_spaces(scenario)
    agent = build_policy(Candidate("dqn", "bench", "dqn", state, SCENARIO), spaces, seed)
    del agent_cls
    if eval_episodes == 0:
        return {"train_s": train_s, "train_cpu_s": train_cpu_s}
    evaluation = load_scenario(EVAL_SCENARIO)
    result = evaluate_on(agent, evaluation, eval_episodes, first_seed=10_000, name="dqn")
    return {"train_s": train_s, "train_cpu_s": train_cpu_s, "metrics": result.metrics}


class _SB3Policy:
    """An SB3 model as a drive-rl agent, so it is evaluated by the very same loop."""

    name = "sb3"

    def __init__(self, model: Any) -> None:
        self.model = model

    def act(self, obs: np.ndarray, mask: np.ndarray, *, explore: bool):  # type: ignore[no-untyped-def]
        from drive_rl.agents.base import ActOutput

        actions, _ = self.model.predict(obs, deterministic=True)
        return ActOutput(actions=np.asarray(actions, np.int64).reshape(-1))

    def observe(self, transition: Any) -> dict[str, float]:
        return {}

    def state_dict(self) -> dict[str, Any]:
        return {}

    def load_state_dict(self, state: dict[str, Any]) -> None:
        pass


def _sb3(steps: int, seed: int, eval_episodes: int) -> dict:
    import torch
    from stable_baselines3 import DQN as SB3DQN
    from stable_baselines3.common.logger import Logger

    from drive_rl.agents.peers import sb3_dqn_kwargs
    from drive_rl.env.driving_env import DrivingEnv
    from drive_rl.traffic.scenario import load_scenario
    from drive_rl.training.evaluate import evaluate_on

    torch.set_num_threads(1)
    scenario = load_scenario(SCENARIO)  # a shield replaces SB3's unsafe picks (it has no mask)
    t0, cpu0 = time.perf_counter(), time.process_time()  # as ours: env and agent built, trained
    env = DrivingEnv(scenario)
    model = SB3DQN("MlpPolicy", env, **sb3_dqn_kwargs(), verbose=0, seed=seed, device="cpu")
    model.set_logger(Logger(folder=None, output_formats=[]))  # no SB3-* folder left in /tmp
    model.learn(total_timesteps=steps)
    train_s, train_cpu_s = time.perf_counter() - t0, time.process_time() - cpu0
    env.close()
    if eval_episodes == 0:
        return {"train_s": train_s, "train_cpu_s": train_cpu_s}
    evaluation = load_scenario(EVAL_SCENARIO)
    result = evaluate_on(
        _SB3Policy(model), evaluation, eval_episodes, first_seed=10_000, name="sb3"
    )
    return {"train_s": train_s, "train_cpu_s": train_cpu_s, "metrics": result.metrics}


def _baseline(name: str, eval_episodes: int, scenario_name: str = "highway") -> dict:
    import gymnasium as gym

    from drive_rl.agents.registry import ego_driver_for, get_baseline
    from drive_rl.traffic.scenario import load_scenario
    from drive_rl.training.evaluate import evaluate_on

    scenario = load_scenario(scenario_name)
    agent = get_baseline(name)(gym.spaces.Box(-1, 1, (1,)), gym.spaces.Discrete(5), None, 0)
    result = evaluate_on(
        agent,
        scenario,
        eval_episodes,
        first_seed=10_000,
        ego_driver=ego_driver_for(name),
        name=name,
    )
    return {"metrics": result.metrics}


def _warm_imports() -> None:
    """Pay the one-off imports before either side is timed: the first torch optimizer built in
    a process imports torch._dynamo (about 0.9 s), the first highway env highway-env (0.5 s);
    whichever side ran first would otherwise pay them."""
    import highway_env  # noqa: F401
    import torch

    torch.optim.Adam([torch.zeros(1, requires_grad=True)])


def _mean(runs: list[dict], key: str) -> float:
    return float(np.mean([r["metrics"][key]["mean"] for r in runs]))


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=20_000)
    parser.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    parser.add_argument("--eval-episodes", type=int, default=50)
    parser.add_argument("--envs", type=int, default=2, help="our DQN's parallel envs")
    parser.add_argument("--set", action="append", default=[], help="override a DQN key")
    parser.add_argument("--skip-sb3", action="store_true")
    parser.add_argument(
        "--scenario",
        default="highway",
        help="train and evaluate both agents here (e.g. highway-shielded); the targets' "
        "baselines run on highway, and here as well",
    )
    parser.add_argument(
        "--eval-scenario",
        default=None,
        help="evaluate both trained agents here instead (default: --scenario); e.g. train on "
        "highway-intervene, evaluate on highway",
    )
    parser.add_argument("--json", default="/tmp/bench_dqn.json")
    args = parser.parse_args()
    global SCENARIO, EVAL_SCENARIO
    SCENARIO = args.scenario
    EVAL_SCENARIO = args.eval_scenario or args.scenario
    import torch

    torch.set_num_threads(1)
    _warm_imports()
    report: dict[str, Any] = {
        "steps": args.steps,
        "seeds": args.seeds,
        "envs": args.envs,
        "eval_episodes": args.eval_episodes,
        "overrides": args.set,
        "scenario": args.scenario,
        "eval_scenario": EVAL_SCENARIO,
    }

    def save() -> None:
        Path(args.json).write_text(json.dumps(report, indent=2, default=str))

    report["baselines"] = {}
    runs = [(name, name, "highway") for name in ("idle", "slower", "random")]
    if EVAL_SCENARIO != "highway":  # the targets' baselines above, and where we evaluate
        runs += [
            (f"{name}@{EVAL_SCENARIO}", name, EVAL_SCENARIO)
            for name in ("idle", "slower", "random", "rule")
        ]
    for key, name, scenario_name in runs:
        report["baselines"][key] = _baseline(name, args.eval_episodes, scenario_name)
        m = report["baselines"][key]["metrics"]
        print(
            f"{key:>7}: return {m['return']['mean']:.2f}, collision "
            f"{m['collision']['mean']:.0%}, speed {m['mean_speed_mps']['mean']:.1f}",
            flush=True,
        )
        save()
    report["ours"], report["sb3"] = [], []
    for seed in args.seeds:
        run = _ours(args.steps, seed, args.envs, args.eval_episodes, args.set)
        report["ours"].append({"seed": seed, **run})
        m = run["metrics"]
        print(
            f"ours seed {seed}: train {run['train_s']:.0f} s, return {m['return']['mean']:.2f}, "
            f"collision {m['collision']['mean']:.0%}, speed {m['mean_speed_mps']['mean']:.1f}",
            flush=True,
        )
        save()
        if not args.skip_sb3:
            run = _sb3(args.steps, seed, args.eval_episodes)
            report["sb3"].append({"seed": seed, **run})
            m = run["metrics"]
            print(
                f"sb3  seed {seed}: train {run['train_s']:.0f} s, return "
                f"{m['return']['mean']:.2f}, collision {m['collision']['mean']:.0%}, speed "
                f"{m['mean_speed_mps']['mean']:.1f}",
                flush=True,
            )
            save()
    idle, slower = report["baselines"]["idle"], report["baselines"]["slower"]
    ours = report["ours"]
    summary = {
        "ours_return": _mean(ours, "return"),
        "ours_collision": _mean(ours, "collision"),
        "ours_speed_mps": _mean(ours, "mean_speed_mps"),
        "ours_train_s": float(np.mean([r["train_s"] for r in ours])),
        "idle_speed_mps": idle["metrics"]["mean_speed_mps"]["mean"],
        "slower_return": slower["metrics"]["return"]["mean"],
    }
    checks = {
        "collision <= 15%": summary["ours_collision"] <= 0.15,
        "speed > idle": summary["ours_speed_mps"] > summary["idle_speed_mps"],
        "return > slower": summary["ours_return"] > summary["slower_return"],
    }
    if report["sb3"]:
        sb3 = report["sb3"]
        summary.update(
            sb3_return=_mean(sb3, "return"),
            sb3_collision=_mean(sb3, "collision"),
            sb3_speed_mps=_mean(sb3, "mean_speed_mps"),
            sb3_train_s=float(np.mean([r["train_s"] for r in sb3])),
        )
        summary["speedup"] = summary["sb3_train_s"] / summary["ours_train_s"]
        checks["return >= sb3"] = summary["ours_return"] >= summary["sb3_return"]
        checks["collision <= sb3"] = summary["ours_collision"] <= summary["sb3_collision"]
        checks["speedup >= 1.5"] = summary["speedup"] >= 1.5
    report["summary"], report["checks"] = summary, checks
    save()
    print(json.dumps(summary, indent=2))
    for name, ok in checks.items():
        print(f"{'PASS' if ok else 'FAIL'}  {name}")
    print(f"report: {args.json}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
