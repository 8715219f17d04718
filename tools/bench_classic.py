"""The classic-task check (issue 30): our agents on gymnasium's classic control tasks, beside
rl-baselines3-zoo's published mean and Stable-Baselines3's run of the same budget here.

A correctness check, not a feature: on the driving tasks there is no published score to hold our
agents against; on CartPole-v1, Pendulum-v1 and LunarLander-v3 (box2d, in the ``dev`` extra)
there is. Our agents train through the one loop (``EpisodeLoop`` and its schedules, what
``drive-rl train`` runs, without checkpoints and logs) on a thin :class:`ClassicPool`: gymnasium
envs in-process behind the ``Pool`` interface, each in a ``WorkerEnv`` whose infos carry what the
loop reads (an all-true action mask for a discrete task, none for a continuous one; zero driving
metrics). Hyperparameters are the zoo's for the task (``ROWS`` below, from its
``hyperparams/*.yml``), mapped onto our config fields; SB3 trains with the same ones. Both are
then evaluated greedily through the same loop on the same held-out seeds (``EVAL_SEED``..).

    nice -n 10 .venv/bin/python tools/bench_classic.py                 # every row, one seed
    nice -n 10 .venv/bin/python tools/bench_classic.py --only cartpole-dqn pendulum-td3
    .venv/bin/python tools/bench_classic.py --only pendulum-td3 --steps 2000 --no-sb3   # tiny

Each row runs in this process, one after another; ``--out FILE`` appends one JSON line per row.
"""

from __future__ import annotations

import argparse
import json
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np

from drive_rl.agents.base import Action, ActOutput, mask_width
from drive_rl.agents.registry import get_agent
from drive_rl.config import Scenario
from drive_rl.training.local_pool import env_info
from drive_rl.training.loop import EpisodeLoop, run_episodes
from drive_rl.training.pool_interface import StepData
from drive_rl.training.seeds import evaluation_seeds, training_seeds
from drive_rl.training.worker_env import WorkerEnv

EVAL_SEED = 1_000
"""Held-out evaluation episodes reset with seeds EVAL_SEED.. (training seeds lie above 2^31)."""
EVAL_EPISODES = 20


class ClassicInfo(gym.Wrapper):
    """A gymnasium task with the info keys the loop reads: the availability mask (all true for a
    discrete task, none for a continuous one) and zero driving metrics."""

    def __init__(self, env: gym.Env) -> None:
        super().__init__(env)
        self.mask = np.ones(mask_width(env.action_space), bool)

    def _info(self, info: dict[str, Any]) -> dict[str, Any]:
        return {
            **info,
            "action_mask": self.mask.copy(),
            "speed_mps": 0.0,
            "acceleration_mps2": 0.0,
            "time_to_collision_s": float("inf"),
            "lane_changed": False,
            "distance_m": 0.0,
            "crashed": False,
            "rewards": {},
        }

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None) -> Any:
        obs, info = self.env.reset(seed=seed)  # the loop's options are for DrivingEnv
        return np.asarray(obs, np.float32), self._info(info)

    def step(self, action: Any) -> Any:
        if isinstance(self.env.action_space, gym.spaces.Discrete):
            action = int(action)
        else:
            action = np.asarray(action, np.float32)
        obs, reward, terminated, truncated, info = self.env.step(action)
        return np.asarray(obs, np.float32), float(reward), terminated, truncated, self._info(info)

    def road(self) -> Any:  # WorkerEnv.road_geometry's: a classic task has no road
        return None


class ClassicPool:
    """N in-process envs of one gymnasium task behind the loop's ``Pool`` interface (one group,
    autoreset off: the loop resets them with the seeds it chooses)."""

    def __init__(self, env_id: str, n_envs: int) -> None:
        self.scenario = Scenario(name=env_id, backend="gymnasium", path=Path(env_id))
        self.n_envs = n_envs
        self.workers = False
        self.group_envs = [list(range(n_envs))]
        fns = [lambda i=i: WorkerEnv(ClassicInfo(gym.make(env_id)), i) for i in range(n_envs)]
        mode = gym.vector.AutoresetMode.DISABLED
        self.vector = gym.vector.SyncVectorEnv(fns, autoreset_mode=mode)
        self.observation_space = self.vector.single_observation_space
        self.action_space = self.vector.single_action_space
        self._actions: np.ndarray | None = None
        self._call: tuple[str, tuple] | None = None

    def reset(
        self, seeds: dict[int, int], snapshots: dict[int, bool] | None = None
    ) -> tuple[np.ndarray, list[dict[str, Any] | None]]:
        mask = np.array([i in seeds for i in range(self.n_envs)], bool)
        seed_list = [seeds.get(i) for i in range(self.n_envs)]
        obs, infos = self.vector.reset(seed=seed_list, options={"reset_mask": mask})
        out: list[dict[str, Any] | None] = [
            env_info(infos, i) if mask[i] else None for i in range(self.n_envs)
        ]
        return np.asarray(obs, np.float32).reshape(self.n_envs, -1), out

    def step_async(self, actions: np.ndarray, group: int | None = None) -> None:
        self._actions = actions

    def step_wait(self, group: int | None = None) -> StepData:
        obs, rewards, terminated, truncated, infos = self.vector.step(self._actions)
        rows = [env_info(infos, i) for i in range(self.n_envs)]
        return (
            np.asarray(obs, np.float32).reshape(self.n_envs, -1),
            np.asarray(rewards, np.float32),
            np.asarray(terminated, bool),
            np.asarray(truncated, bool),
            rows,
        )

    def call_async(self, group: int, name: str, *args: Any) -> None:
        self._call = (name, args)

    def call_wait(self, group: int) -> list[Any]:
        assert self._call is not None
        name, args = self._call
        self._call = None
        return list(self.vector.call(name, *args))

    @property
    def calling(self) -> bool:
        return self._call is not None

    def replay(self, plans: dict[int, tuple[int, list[Action]]]) -> list[tuple[Any, dict] | None]:
        return list(self.vector.call("replay_episode", plans))

    def roads(self) -> list[Any]:
        return [None] * self.n_envs

    def take_restarts(self) -> list[dict[str, Any]]:
        return []

    def close(self) -> None:
        self.vector.close()


@dataclass(frozen=True)
class Row:
    """One check: our agent on a task within a budget, the zoo's figure and its settings."""

    task: str
    agent: str
    steps: int
    target: float
    zoo_mean: float | None
    envs: int = 1
    ours: dict[str, Any] = field(default_factory=dict)
    """Our config fields, mapped from the zoo's hyperparameters."""
    sb3: dict[str, Any] = field(default_factory=dict)
    """SB3's constructor arguments: the zoo's hyperparameters."""


# zoo td3.yml / ddpg.yml, Pendulum-v1, but for the width and the batch: (256, 256) and 100
# (the TD3 paper's batch) instead of (400, 300) and SB3's 256, about 5x cheaper per gradient
# step, for ours and SB3's alike, because this shared 2-core machine ran a step of the zoo's
# size in about 180 ms (load 12)
PENDULUM_OFF_POLICY = {
    "hidden": (256, 256),
    "batch_size": 100,
    "gamma": 0.98,
    "buffer_size": 200_000,
    "learning_starts": 10_000,
    "noise": "gaussian",
    "noise_std": 0.1,
    "actor_lr": 1e-3,
    "critic_lr": 1e-3,
    # train_freq [1, "episode"], gradient_steps -1: after each 200-step episode, 200 steps
    "train_every": 200,
    "gradient_steps": 200,
}
PENDULUM_SB3 = {
    "gamma": 0.98,
    "buffer_size": 200_000,
    "learning_starts": 10_000,
    "learning_rate": 1e-3,
    "train_freq": (1, "episode"),
    "gradient_steps": -1,
    "batch_size": 100,
    "policy_kwargs": {"net_arch": [256, 256]},
}

# zoo dqn.yml, in SB3's names; LunarLander is its LunarLander-v2 row (v3 mends bugs of v2)
# fmt: off
CARTPOLE_DQN = {
    "learning_rate": 2.3e-3, "batch_size": 64, "buffer_size": 100_000, "learning_starts": 1_000,
    "gamma": 0.99, "target_update_interval": 10, "train_freq": 256, "gradient_steps": 128,
    "exploration_fraction": 0.16, "exploration_final_eps": 0.04,
    "policy_kwargs": {"net_arch": [256, 256]},
}
LUNARLANDER_DQN = {
    "learning_rate": 6.3e-4, "batch_size": 128, "buffer_size": 50_000, "learning_starts": 0,
    "gamma": 0.99, "target_update_interval": 250, "train_freq": 4, "gradient_steps": -1,
    "exploration_fraction": 0.12, "exploration_final_eps": 0.1,
    "policy_kwargs": {"net_arch": [256, 256]},
}
# fmt: on


def dqn_fields(sb3: dict[str, Any], steps: int) -> dict[str, Any]:
    """Our DQN config fields for SB3's DQN arguments over a budget of ``steps`` (one env)."""
    gradient_steps = sb3["gradient_steps"]
    return {
        "hidden": tuple(sb3["policy_kwargs"]["net_arch"]),
        "lr": sb3["learning_rate"],
        "batch_size": sb3["batch_size"],
        "buffer_size": sb3["buffer_size"],
        "learning_starts": sb3["learning_starts"],
        "gamma": sb3["gamma"],
        "target_update_every": sb3["target_update_interval"],
        "train_every": sb3["train_freq"],
        # -1: as many gradient steps as decisions since the last round
        "gradient_steps": sb3["train_freq"] if gradient_steps == -1 else gradient_steps,
        "epsilon_start": 1.0,
        "epsilon_end": sb3["exploration_final_eps"],
        "epsilon_decay_steps": int(sb3["exploration_fraction"] * steps),
        "double": False,  # SB3's DQN is not double DQN
    }


ROWS = {
    "cartpole-dqn": Row(
        "CartPole-v1",
        "dqn",
        50_000,
        475.0,
        500.0,
        ours=dqn_fields(CARTPOLE_DQN, 50_000),
        sb3=CARTPOLE_DQN,
    ),
    "cartpole-ppo": Row(
        "CartPole-v1",
        "ppo",
        100_000,
        475.0,
        500.0,
        envs=8,
        ours={  # zoo ppo.yml CartPole-v1
            "hidden": (64, 64),
            "n_steps": 32,
            "minibatch_size": 256,
            "gae_lambda": 0.8,
            "gamma": 0.98,
            "n_epochs": 20,
            "entropy_coef": 0.0,
            "lr": 1e-3,
            "lr_decay_decisions": 100_000,  # lin_0.001
            "clip_range": 0.2,
        },
        sb3={
            "n_steps": 32,
            "batch_size": 256,
            "gae_lambda": 0.8,
            "gamma": 0.98,
            "n_epochs": 20,
            "ent_coef": 0.0,
            "learning_rate": 1e-3,
            "clip_range": 0.2,
        },
    ),
    "cartpole-a2c": Row(
        "CartPole-v1",
        "a2c",
        100_000,
        475.0,
        500.0,
        envs=8,
        ours={"hidden": (64, 64), "gamma": 0.99, "entropy_coef": 0.0},  # zoo a2c.yml
        sb3={"ent_coef": 0.0},
    ),
    "cartpole-reinforce": Row(
        "CartPole-v1",
        "reinforce",
        100_000,
        475.0,
        None,  # the zoo has no REINFORCE
        ours={"hidden": (64, 64), "gamma": 0.99, "entropy_coef": 0.0},
    ),
    "lunarlander-dqn": Row(
        "LunarLander-v3",
        "dqn",
        100_000,
        154.0,  # reported as measured: the zoo's own mean is the reference, not a target
        154.0,
        ours=dqn_fields(LUNARLANDER_DQN, 100_000),
        sb3=LUNARLANDER_DQN,
    ),
    "lunarlander-ppo": Row(
        "LunarLander-v3",
        "ppo",
        1_000_000,
        242.0,
        242.0,
        envs=16,
        ours={  # zoo ppo.yml LunarLander; the rest SB3's defaults (lr 3e-4, clip 0.2, 64 x 64)
            "hidden": (64, 64),
            "n_steps": 1024,
            "minibatch_size": 64,
            "gae_lambda": 0.98,
            "gamma": 0.999,
            "n_epochs": 4,
            "entropy_coef": 0.01,
            "lr": 3e-4,
            "clip_range": 0.2,
        },
        sb3={
            "n_steps": 1024,
            "batch_size": 64,
            "gae_lambda": 0.98,
            "gamma": 0.999,
            "n_epochs": 4,
            "ent_coef": 0.01,
        },
    ),
    "pendulum-ddpg": Row(
        "Pendulum-v1", "ddpg", 20_000, -200.0, -152.0, ours=PENDULUM_OFF_POLICY, sb3=PENDULUM_SB3
    ),
    "pendulum-td3": Row(
        "Pendulum-v1", "td3", 20_000, -200.0, -152.0, ours=PENDULUM_OFF_POLICY, sb3=PENDULUM_SB3
    ),
}


def _scaled(row: Row, steps: int) -> dict[str, Any]:
    """Our settings for a shorter budget (the tiny test's): warm-ups and decays shrink with it."""
    ours = dict(row.ours)
    fraction = steps / row.steps
    for key in ("learning_starts", "epsilon_decay_steps", "lr_decay_decisions"):
        if key in ours and fraction < 1:
            ours[key] = max(1, int(ours[key] * fraction))
    return ours


def train_ours(
    row: Row, steps: int, seed: int, time_limit_s: float | None = None
) -> tuple[Any, float, int]:
    """Our agent trained for ``steps`` decisions through the one loop, or until ``time_limit_s``
    of training have passed; the seconds it took and the decisions it made."""
    config_cls, agent_cls = get_agent(row.agent)
    started = time.perf_counter()
    pool = ClassicPool(row.task, row.envs)
    agent = agent_cls(
        pool.observation_space, pool.action_space, config_cls(**_scaled(row, steps)), seed
    )
    loop = EpisodeLoop(pool, agent, training_seeds(seed), explore=True, learn=True)
    loop.start()
    limit = float("inf") if time_limit_s is None else time_limit_s
    while loop.decisions < steps and time.perf_counter() - started < limit:
        loop.step()
    pool.close()
    return agent, time.perf_counter() - started, loop.decisions


def evaluate_policy(agent: Any, task: str, episodes: int = EVAL_EPISODES) -> list[float]:
    """Greedy returns on the held-out seeds, through the same loop for ours and SB3's."""
    pool = ClassicPool(task, 1)
    seeds = evaluation_seeds(EVAL_SEED, episodes, 1)
    loop = EpisodeLoop(pool, agent, seeds, explore=False, learn=False)
    loop.start()
    done = run_episodes(loop, episodes)
    pool.close()
    return [f.summary["return"] for f in done]


class SB3Policy:
    """An SB3 model as an agent of ours, so the one evaluation loop drives it."""

    name = "sb3"

    def __init__(self, model: Any, discrete: bool) -> None:
        self.model, self.discrete = model, discrete

    def act(self, obs: np.ndarray, mask: np.ndarray, *, explore: bool) -> ActOutput:
        actions, _ = self.model.predict(obs, deterministic=True)
        if self.discrete:
            return ActOutput(actions=np.asarray(actions, np.int64).reshape(-1))
        return ActOutput(actions=np.asarray(actions, np.float32).reshape(len(obs), -1))

    def observe(self, transition: Any) -> dict[str, float]:
        return {}

    def state_dict(self) -> dict[str, Any]:
        return {}

    def load_state_dict(self, state: dict[str, Any]) -> None:
        pass


def train_sb3(
    row: Row, steps: int, seed: int, time_limit_s: float | None = None
) -> tuple[SB3Policy, float, int]:
    """SB3's run of the row, cut as ours is by ``time_limit_s``."""
    import stable_baselines3 as sb3
    import torch
    from stable_baselines3.common.callbacks import BaseCallback
    from stable_baselines3.common.env_util import make_vec_env
    from stable_baselines3.common.logger import Logger
    from stable_baselines3.common.noise import NormalActionNoise

    torch.set_num_threads(1)
    started = time.perf_counter()
    env = make_vec_env(row.task, n_envs=row.envs, seed=seed)
    kwargs = dict(row.sb3)
    if row.agent in ("ddpg", "td3"):
        k = int(np.prod(env.action_space.shape or (1,)))
        kwargs["action_noise"] = NormalActionNoise(np.zeros(k), 0.1 * np.ones(k))
        if steps < row.steps:
            kwargs["learning_starts"] = max(1, int(kwargs["learning_starts"] * steps / row.steps))
    cls = {"dqn": sb3.DQN, "ppo": sb3.PPO, "a2c": sb3.A2C, "ddpg": sb3.DDPG, "td3": sb3.TD3}
    model = cls[row.agent]("MlpPolicy", env, seed=seed, verbose=0, **kwargs)
    model.set_logger(Logger(folder=None, output_formats=[]))  # no SB3-* folder left in /tmp
    limit = float("inf") if time_limit_s is None else time_limit_s

    class TimeLimit(BaseCallback):
        def _on_step(self) -> bool:  # False ends learn() at once
            return time.perf_counter() - started < limit

    model.learn(total_timesteps=steps, callback=TimeLimit())
    env.close()
    discrete = isinstance(env.action_space, gym.spaces.Discrete)
    return SB3Policy(model, discrete), time.perf_counter() - started, int(model.num_timesteps)


def check(
    name: str,
    steps: int | None,
    seed: int,
    ours: bool,
    with_sb3: bool,
    time_limit_s: float | None = None,
) -> dict[str, Any]:
    row = ROWS[name]
    budget = steps or row.steps
    result: dict[str, Any] = {
        "check": name,
        "task": row.task,
        "agent": row.agent,
        "steps": budget,
        "seed": seed,
        "target": row.target,
        "zoo": row.zoo_mean,
    }
    trainers = {"ours": train_ours if ours else None, "sb3": train_sb3 if with_sb3 else None}
    for who, trainer in trainers.items():
        if trainer is None or (who == "sb3" and not row.sb3):
            continue
        policy, seconds, trained = trainer(row, budget, seed, time_limit_s)
        returns = evaluate_policy(policy, row.task)
        result[who] = float(np.mean(returns))
        result[f"{who}_std"] = float(np.std(returns))
        result[f"{who}_train_s"] = round(seconds, 1)
        result[f"{who}_steps"] = trained  # below the budget where the time limit cut it
    return result


def table(results: list[dict[str, Any]]) -> str:
    lines = [
        "| task | agent | steps | ours | SB3 here | zoo | target | met | ours s | SB3 s |",
        "| --- | --- | ---: | ---: | ---: | ---: | ---: | --- | ---: | ---: |",
    ]
    for r in results:
        if "ours" not in r:
            r = {**r, "ours": float("nan"), "ours_std": float("nan"), "ours_train_s": float("nan")}
        sb3 = f"{r['sb3']:.1f} ± {r['sb3_std']:.1f}" if "sb3" in r else "-"
        zoo = "-" if r["zoo"] is None else f"{r['zoo']:.0f}"
        met = "yes" if r["ours"] >= r["target"] else "no"
        steps = f"{r['steps']:,}"
        for who, name in (("ours", "ours"), ("sb3", "SB3")):  # what a time limit left of it
            if r.get(f"{who}_steps", r["steps"]) < r["steps"]:
                steps += f", {name} cut at {r[f'{who}_steps']:,}"
        lines.append(
            f"| {r['task']} | {r['agent']} | {steps} | {r['ours']:.1f} ± "
            f"{r['ours_std']:.1f} | {sb3} | {zoo} | >= {r['target']:.0f} | {met} | "
            f"{r['ours_train_s']:.0f} | {r.get('sb3_train_s', '-')} |"
        )
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--only", nargs="+", choices=list(ROWS), default=list(ROWS))
    parser.add_argument("--steps", type=int, default=None, help="budget (default: the row's)")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--no-sb3", action="store_true", help="skip SB3's run")
    parser.add_argument("--sb3-only", action="store_true", help="only SB3's run")
    parser.add_argument("--out", type=Path, default=None, help="append one JSON line per row")
    parser.add_argument(
        "--time-limit-s",
        type=float,
        default=None,
        help="end each training run after this many seconds (its steps are then reported)",
    )
    args = parser.parse_args(argv)
    results = []
    for name in args.only:
        result = check(
            name, args.steps, args.seed, not args.sb3_only, not args.no_sb3, args.time_limit_s
        )
        results.append(result)
        print(json.dumps(result), flush=True)
        if args.out is not None:
            with args.out.open("a") as f:
                f.write(json.dumps(result) + "\n")
    print(table(results))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
