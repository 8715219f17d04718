"""The benchmark's pictures: learning curves with seed bands, and scores with their intervals.

Learning curves come from each run's ``metrics.jsonl`` (training episodes): per seed the mean of
the episodes in each of ``BINS`` equal windows of decisions, then the mean over seeds with the
band from the lowest to the highest seed. Baselines learn nothing: their evaluation score is a
dashed level. matplotlib with the Agg backend; files written atomically.
"""

from __future__ import annotations

import io
from pathlib import Path
from typing import Any

import numpy as np

from drive_rl.viz.curves import read_metrics
from drive_rl.viz.files import write_atomic

BINS = 20
CURVE_PANELS = (("score", "driving score"), ("return", "return"), ("collision", "collision rate"))


def _binned(records: list[dict[str, Any]], key: str, edges: np.ndarray) -> np.ndarray:
    """(BINS,) the mean of ``key`` over the training episodes that ended in each window."""
    steps = np.array([r["step"] for r in records], dtype=float)
    values = np.array([np.nan if r.get(key) is None else r[key] for r in records], dtype=float)
    out = np.full(edges.size - 1, np.nan)
    which = np.clip(np.searchsorted(edges, steps, side="right") - 1, 0, edges.size - 2)
    for b in range(out.size):
        chosen = values[(which == b) & np.isfinite(values)]
        if chosen.size:
            out[b] = chosen.mean()
    return out


def _save(figure: Any, out: Path) -> Path:
    import matplotlib.pyplot as plt

    buffer = io.BytesIO()
    figure.savefig(buffer, format="png")
    plt.close(figure)
    write_atomic(out, buffer.getvalue())
    return out


def plot_learning_curves(
    runs_by_setting: dict[str, list[Path]], settings: dict[str, dict[str, Any]], out: Path
) -> Path:
    """Every trained setting's curves (mean over seeds, min-max band); baselines as levels."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    figure, axes = plt.subplots(len(CURVE_PANELS), 1, figsize=(8.0, 8.0), sharex=True, dpi=110)
    colours = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    longest = max((settings[s]["steps"] for s in runs_by_setting), default=1)
    for n, (setting, runs) in enumerate(runs_by_setting.items()):
        colour = colours[n % len(colours)]
        edges = np.linspace(0.0, float(settings[setting]["steps"]), BINS + 1)
        centres = (edges[:-1] + edges[1:]) / 2.0
        per_seed = [
            [r for r in read_metrics(run / "metrics.jsonl") if r.get("kind") == "episode"]
            for run in runs
            if (run / "metrics.jsonl").is_file()
        ]
        for ax, (key, _) in zip(axes, CURVE_PANELS, strict=True):
            curves = np.array([_binned(records, key, edges) for records in per_seed if records])
            if not curves.size:
                continue
            with np.errstate(all="ignore"):
                import warnings

                with warnings.catch_warnings():
                    warnings.simplefilter("ignore", RuntimeWarning)  # a window no seed reached
                    mean = np.nanmean(curves, axis=0)
                    low, high = np.nanmin(curves, axis=0), np.nanmax(curves, axis=0)
            label = f"{setting} ({len(curves)} seeds)"
            ax.plot(centres, mean, color=colour, linewidth=1.8, label=label)
            ax.fill_between(centres, low, high, color=colour, alpha=0.2, linewidth=0)
    baselines = [s for s in settings if s not in runs_by_setting]
    for n, name in enumerate(baselines):
        colour = colours[(len(runs_by_setting) + n) % len(colours)]
        for ax, (key, _) in zip(axes, CURVE_PANELS, strict=True):
            level = settings[name]["metrics"].get(key, {}).get("mean")
            if level is not None and np.isfinite(level):
                ax.axhline(level, color=colour, linestyle="--", linewidth=1.0, label=name)
    for ax, (_, title) in zip(axes, CURVE_PANELS, strict=True):
        ax.set_ylabel(title)
        ax.grid(True, alpha=0.3)
        ax.set_xlim(0, longest)
    axes[0].legend(loc="best", fontsize=7, ncol=2)
    axes[-1].set_xlabel("decisions (training episodes; baselines: their evaluation)")
    axes[0].set_title("learning curves: mean over seeds, band from the lowest to the highest seed")
    figure.tight_layout()
    return _save(figure, out)


def plot_scores(settings: dict[str, dict[str, Any]], out: Path) -> Path:
    """Driving score and collision rate per setting, with their 95 % intervals."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    names = list(settings)
    figure, axes = plt.subplots(1, 2, figsize=(10.0, 4.0), dpi=110)
    for ax, (key, title) in zip(
        axes, (("score", "driving score"), ("collision", "collision rate")), strict=True
    ):
        stats = [settings[n]["metrics"].get(key, {}) for n in names]
        mean = np.array([s.get("mean", np.nan) for s in stats], dtype=float)
        low = np.array([s.get("low", np.nan) for s in stats], dtype=float)
        high = np.array([s.get("high", np.nan) for s in stats], dtype=float)
        errors = np.nan_to_num(np.vstack([mean - low, high - mean]))
        ax.bar(names, np.nan_to_num(mean), yerr=errors, capsize=4, color="tab:blue", alpha=0.8)
        ax.set_title(f"{title} (95 % interval)")
        ax.set_ylim(0.0, max(1.0, float(np.nanmax(high)) if np.isfinite(high).any() else 1.0))
        ax.grid(True, axis="y", alpha=0.3)
        ax.tick_params(axis="x", rotation=30)
    figure.tight_layout()
    return _save(figure, out)
