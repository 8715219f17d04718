"""The learning-curve picture of a run: return, collision rate and speed against decisions.

Reads the run directory's ``metrics.jsonl`` (the hooks contract): training episodes are drawn as
faint points with a moving average, evaluations as markers (return with its std as error bars).
matplotlib with the Agg backend: no display needed. Written atomically to
``<run_dir>/learning_curve.png``.
"""

from __future__ import annotations

import io
import json
from pathlib import Path
from typing import Any

import numpy as np

from drive_rl.errors import UserError
from drive_rl.viz.files import write_atomic

PANELS = (
    ("return", "return"),
    ("collision", "collision rate"),
    ("mean_speed_mps", "mean speed [m/s]"),
)


def read_metrics(path: Path) -> list[dict[str, Any]]:
    """The records of a ``metrics.jsonl``; a torn last line (killed run) is skipped."""
    records = []
    with open(path, encoding="utf-8") as file:
        for line in file:
            try:
                records.append(json.loads(line))
            except json.JSONDecodeError:
                continue
    return records


def _moving_average(values: np.ndarray, window: int) -> np.ndarray:
    if values.size == 0:
        return values
    window = max(1, min(window, values.size))
    cumulative = np.cumsum(np.insert(values, 0, 0.0))
    head = cumulative[1:window] / np.arange(1, window)  # shorter windows at the start
    tail = (cumulative[window:] - cumulative[:-window]) / window
    return np.concatenate([head, tail])


def plot_learning_curve(run_dir: Path, out: Path | None = None) -> Path:
    """Draw ``run_dir/metrics.jsonl`` into ``out`` (default ``run_dir/learning_curve.png``)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    run_dir = Path(run_dir)
    metrics = run_dir / "metrics.jsonl"
    if not metrics.exists():
        raise UserError(f"{metrics}: not found (is {run_dir} a run directory?)")
    records = read_metrics(metrics)
    episodes = [r for r in records if r.get("kind") == "episode"]
    evals = [r for r in records if r.get("kind") == "eval"]

    figure, axes = plt.subplots(len(PANELS), 1, figsize=(8.0, 7.5), sharex=True, dpi=110)
    for ax, (key, label) in zip(axes, PANELS, strict=True):
        train = [(r["step"], r[key]) for r in episodes if _finite(r.get(key))]
        if train:
            steps, values = (np.asarray(c, dtype=float) for c in zip(*train, strict=True))
            ax.plot(
                steps,
                values,
                ".",
                color="tab:blue",
                alpha=0.25,
                markersize=3,
                label="training episodes",
            )
            window = max(5, len(values) // 20)
            ax.plot(
                steps,
                _moving_average(values, window),
                color="tab:blue",
                linewidth=1.8,
                label=f"training (moving average of {min(window, len(values))})",
            )
        points = [
            (r["step"], r[key], r.get(f"{key}_std", 0.0)) for r in evals if _finite(r.get(key))
        ]
        if points:
            steps, values, stds = (np.asarray(c, dtype=float) for c in zip(*points, strict=True))
            ax.errorbar(
                steps,
                values,
                yerr=np.nan_to_num(stds),
                fmt="o-",
                color="tab:orange",
                capsize=3,
                linewidth=1.2,
                markersize=5,
                label="evaluation",
            )
        ax.set_ylabel(label)
        ax.grid(True, alpha=0.3)
        if train or points:
            ax.legend(loc="best", fontsize=8)
    axes[-1].set_xlabel("decisions")
    axes[0].set_title(
        f"{run_dir.name}: {len(episodes)} training episodes, {len(evals)} evaluations"
    )
    figure.tight_layout()
    buffer = io.BytesIO()
    figure.savefig(buffer, format="png")
    plt.close(figure)
    out = Path(out) if out is not None else run_dir / "learning_curve.png"
    write_atomic(out, buffer.getvalue())
    return out


def _finite(value: Any) -> bool:
    return isinstance(value, int | float) and bool(np.isfinite(value))
