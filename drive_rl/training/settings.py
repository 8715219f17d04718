"""A training run's settings (``drive-rl train``'s flags): what to train, for how long, and
when to evaluate, checkpoint and log."""

from __future__ import annotations

from dataclasses import dataclass

from drive_rl.errors import UserError
from drive_rl.limits import DEFAULT_TRAIN_STEPS, ENVS_MAX, SEED_MAX
from drive_rl.training.evaluate import DEFAULT_EVAL_SEED, check_eval_seeds


@dataclass(frozen=True)
class TrainSettings:
    scenario: str = "highway"
    """Scenario name (shipped) or path to a scenario file or folder."""
    agent: str = "dqn"
    """Agent name (see ``agents/registry.py``)."""
    steps: int = DEFAULT_TRAIN_STEPS
    """Decisions to train for, summed over environments."""
    seed: int = 0
    """Seeds the agent and every training episode."""
    envs: int = 1
    """Environments stepped together (each in its own worker process where more than one)."""
    checkpoint_every: int = 5_000
    """Decisions between periodic checkpoints (one is also written at the end and on a stop)."""
    eval_every: int = 5_000
    """Decisions between evaluations (0: only at the end)."""
    eval_episodes: int = 10
    """Episodes per evaluation, on seeds from ``eval_seed`` (held out from training; 0: none)."""
    eval_seed: int = DEFAULT_EVAL_SEED
    """First evaluation seed."""
    record_every: int = 50
    """Record every Kth training episode as .rrd (0: none); every evaluation episode is recorded."""
    log_every: int = 500
    """Decisions per ``update`` line in metrics.jsonl (means over the window)."""

    def check(self) -> None:
        positive = {
            "steps": self.steps,
            "envs": self.envs,
            "checkpoint_every": self.checkpoint_every,
            "log_every": self.log_every,
        }
        for key, value in positive.items():
            if value < 1:
                raise UserError(f"--{key.replace('_', '-')} {value}: must be at least 1")
        for key, value in {
            "eval_every": self.eval_every,
            "record_every": self.record_every,
            "seed": self.seed,
        }.items():
            if value < 0:
                raise UserError(f"--{key.replace('_', '-')} {value}: must not be negative")
        if self.seed > SEED_MAX:  # numpy's and torch's seeding take 32 bits
            raise UserError(f"--seed {self.seed}: must be at most 2^32-1 ({SEED_MAX})")
        if self.envs > ENVS_MAX:  # each a worker process (the CLI allows fewer per core)
            raise UserError(f"--envs {self.envs}: must be at most {ENVS_MAX}")
        if self.eval_episodes < 0:
            raise UserError(f"--eval-episodes {self.eval_episodes}: must not be negative")
        if self.eval_episodes:
            check_eval_seeds(self.eval_seed, self.eval_episodes)
