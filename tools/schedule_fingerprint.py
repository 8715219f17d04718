"""Fingerprint every training schedule: metrics.jsonl and checkpoint contents of small runs.

For a fixed seed and a small budget, trains one run per schedule (DQN on 1 env: overlapped on
SUMO / lockstep on highway; DQN on 2 envs: staggered; PPO and A2C on 2 envs: rollouts played in
the workers; REINFORCE: lockstep; Q-learning: lockstep; A3C; DQN on a SUMO scenario, which is
overlapped since SUMO lives in a worker), each with a resume half-way, and writes one JSON of
SHA-256 digests per run: every episode / update / eval line of metrics.jsonl, every checkpoint
key (tensors by their bytes), the evaluation JSON. Run it before a refactor and after it, then
``compare``: a refactor that keeps behaviour gives the same digests (A3C is not
bit-reproducible, see agents/a3c.py: it only has to run). A checkpoint key one side lacks is
listed apart.

    python tools/schedule_fingerprint.py record OUT.json [--only NAME ...]
    python tools/schedule_fingerprint.py compare BEFORE.json AFTER.json
"""

from __future__ import annotations

import argparse
import hashlib
import json
import os
import shutil
import sys
import tempfile
from pathlib import Path
from typing import Any

os.environ.setdefault("OMP_NUM_THREADS", "1")
os.environ.setdefault("SDL_VIDEODRIVER", "dummy")

SHORT_SCENARIO = """
name = "short-highway"
backend = "highway"
description = "5-decision episodes"

[episode]
decision_period_s = 1.0
duration_s = 5.0

[highway]
env_id = "highway-fast-v0"

[highway.config]
lanes_count = 3
vehicles_count = 10
"""

TTC_OBSERVATION = """
[observation]
kind = "ttc_grid"
ttc_horizon_s = 8.0
ttc_bins = 4
ttc_speeds_mps = [20.0, 25.0, 30.0]
"""
"""Tabular agents need the finite time-to-collision grid."""

NONDETERMINISTIC = {"a3c"}


def _runs() -> dict[str, tuple[str, str, int, int, Any]]:
    """name -> (agent, scenario ("short" or a shipped name), envs, steps, agent config)."""
    from drive_rl.agents.a3c import A3CConfig
    from drive_rl.agents.actor_critic import A2CConfig, PPOConfig, ReinforceConfig
    from drive_rl.agents.dqn import DQNConfig
    from drive_rl.agents.tabular import QLearningConfig

    dqn = DQNConfig(
        hidden=(16,),
        buffer_size=200,
        batch_size=8,
        learning_starts=10,
        target_update_every=7,
        epsilon_decay_steps=40,
    )
    return {
        "dqn-1env-lockstep": ("dqn", "short", 1, 60, dqn),
        "dqn-2env-staggered": ("dqn", "short", 2, 60, dqn),
        "ppo-2env-rollouts": (
            "ppo",
            "short",
            2,
            64,
            PPOConfig(hidden=(16,), n_steps=8, n_epochs=2, minibatch_size=8),
        ),
        "a2c-2env-rollouts": ("a2c", "short", 2, 60, A2CConfig(hidden=(16,), n_steps=5)),
        "reinforce-1env-lockstep": (
            "reinforce",
            "short",
            1,
            60,
            ReinforceConfig(hidden=(16,), episodes_per_update=2),
        ),
        "qlearning-1env-lockstep": ("q-learning", "short", 1, 60, QLearningConfig()),
        "a3c-2workers": ("a3c", "short", 1, 64, A3CConfig(hidden=(16,), n_steps=8, workers=2)),
        "dqn-sumo-overlapped": ("dqn", "sumo-highway", 1, 30, dqn),
    }


def _digest(value: Any, folder: Path | None = None) -> str:
    """A short SHA-256 of ``value``; ``folder`` written as ``<folder>`` in strings (the scenario's
    path is part of a checkpoint's settings: runs in two temporary folders compare equal)."""
    import numpy as np
    import torch

    h = hashlib.sha256()

    def feed(x: Any) -> None:
        if isinstance(x, dict):
            for k in sorted(x, key=str):
                h.update(f"<{k}>".encode())
                feed(x[k])
        elif isinstance(x, list | tuple):
            h.update(b"[")
            for v in x:
                feed(v)
            h.update(b"]")
        elif isinstance(x, torch.Tensor):
            h.update(f"T{x.dtype}{tuple(x.shape)}".encode())
            h.update(x.detach().contiguous().cpu().numpy().tobytes())
        elif isinstance(x, np.ndarray):
            h.update(f"A{x.dtype}{x.shape}".encode())
            h.update(np.ascontiguousarray(x).tobytes())
        elif isinstance(x, str) and folder is not None:
            h.update(repr(x.replace(str(folder), "<folder>")).encode())
        else:
            h.update(repr(x).encode())

    feed(value)
    return h.hexdigest()[:16]


def _record_one(name: str, folder: Path) -> dict[str, Any]:
    from drive_rl.training.checkpoint import load_checkpoint
    from drive_rl.training.train import TrainSettings, train

    agent, scenario, envs, steps, config = _runs()[name]
    if scenario == "short":
        path = folder / "short.toml"
        tabular = agent in ("q-learning", "sarsa", "value-iteration", "policy-iteration")
        path.write_text(SHORT_SCENARIO + (TTC_OBSERVATION if tabular else ""))
        scenario = str(path)
    half = steps // 2

    def settings(n: int) -> TrainSettings:
        return TrainSettings(
            scenario=scenario,
            agent=agent,
            steps=n,
            seed=5,
            envs=envs,
            checkpoint_every=steps // 3,
            eval_every=half,
            eval_episodes=2,
            record_every=0,
            log_every=10,
        )

    run = folder / name
    run.mkdir()
    train(settings(half), config, run, progress=False)
    middle = load_checkpoint(run / "checkpoints" / "latest.pt")
    train(settings(steps), config, run, resume=middle, progress=False)
    lines = [json.loads(x) for x in (run / "metrics.jsonl").read_text().splitlines()]
    out: dict[str, Any] = {"metrics": [_digest(line, folder) for line in lines]}
    out["metric_kinds"] = [line["kind"] for line in lines]
    for pt in sorted((run / "checkpoints").glob("*.pt")):
        state = load_checkpoint(pt)
        out[f"checkpoints/{pt.name}"] = {
            key: _digest(value, folder) for key, value in state.items()
        }
    for js in sorted((run / "eval").glob("*.json")):
        out[f"eval/{js.name}"] = _digest(json.loads(js.read_text()), folder)
    return out


def record(out: Path, only: list[str] | None) -> None:
    import torch

    torch.set_num_threads(1)
    results = {}
    for name in _runs():
        if only and name not in only:
            continue
        folder = Path(tempfile.mkdtemp(prefix="schedule-fingerprint-"))
        try:
            results[name] = _record_one(name, folder)
        finally:
            shutil.rmtree(folder, ignore_errors=True)
        print(f"{name}: {len(results[name]['metrics'])} metric lines", file=sys.stderr)
    out.write_text(json.dumps(results, indent=1, sort_keys=True))


def _differences(x: dict[str, Any], y: dict[str, Any]) -> tuple[list[str], list[str]]:
    """Entries that differ, and entries only one side has (a checkpoint key added is not a
    change of behaviour: it is reported apart)."""
    differ, one_side = [], []
    for key in sorted(set(x) | set(y)):
        if key not in x or key not in y:
            one_side.append(f"{key} only {'after' if key not in x else 'before'}")
        elif isinstance(x[key], dict) and isinstance(y[key], dict):
            inner, extra = _differences(x[key], y[key])
            differ += [f"{key}:{k}" for k in inner]
            one_side += [f"{key}:{k}" for k in extra]
        elif x[key] != y[key]:
            differ.append(key)
    return differ, one_side


def compare(before: Path, after: Path) -> int:
    a, b = json.loads(before.read_text()), json.loads(after.read_text())
    bad = 0
    for name in sorted(set(a) | set(b)):
        if name not in a or name not in b:
            print(f"{name}: only in {'after' if name not in a else 'before'}")
            bad += 1
            continue
        if name.split("-")[0] in NONDETERMINISTIC:
            print(f"{name}: not compared (not bit-reproducible); it ran")
            continue
        differ, one_side = _differences(a[name], b[name])
        print(f"{name}: {'DIFFERENT in ' + ', '.join(differ) if differ else 'same'}")
        if one_side:
            print(f"  (added or removed: {', '.join(one_side)})")
        bad += bool(differ)
    return 1 if bad else 0


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    sub = parser.add_subparsers(dest="command", required=True)
    rec = sub.add_parser("record")
    rec.add_argument("out", type=Path)
    rec.add_argument("--only", nargs="*")
    cmp = sub.add_parser("compare")
    cmp.add_argument("before", type=Path)
    cmp.add_argument("after", type=Path)
    args = parser.parse_args()
    if args.command == "record":
        record(args.out, args.only)
        return 0
    return compare(args.before, args.after)


if __name__ == "__main__":
    sys.exit(main())
