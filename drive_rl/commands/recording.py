"""What a run records, built from ``drive_rl.viz`` and handed to the training layer as hooks
and sinks (``training.hooks.RunOutputs``): training itself imports no viz."""

from __future__ import annotations

from pathlib import Path

from drive_rl.training.hooks import EpisodeHook, MetricsSink, RunOutputs


def episode_recorder(folder: Path, every: int, scenario_name: str, prefix: str) -> EpisodeHook:
    """A hook that records every ``every``-th episode as ``folder/<prefix>-<episode>.rrd``."""
    from drive_rl.viz.recording import EpisodeRecorder

    return EpisodeRecorder(folder, every=every, scenario_name=scenario_name, prefix=prefix)


def run_curves(path: Path) -> MetricsSink:
    """The run-level recording of the training and evaluation curves (``train.rrd``)."""
    from drive_rl.viz.recording import RunRecording

    return RunRecording(path)


def plot_learning_curve(run_dir: Path) -> None:
    from drive_rl.viz.curves import plot_learning_curve as plot

    plot(run_dir)


def warm_up() -> None:
    """Import the recorders and the picture's matplotlib (``RunOutputs.warm_up``)."""
    import matplotlib

    import drive_rl.viz.curves
    import drive_rl.viz.recording  # noqa: F401

    matplotlib.use("Agg")  # as plot_learning_curve does, before pyplot
    import matplotlib.pyplot


def recording_outputs() -> RunOutputs:
    """Episode recordings, ``train.rrd`` and ``learning_curve.png``: what ``drive-rl train``
    writes beside its metrics."""
    return RunOutputs(
        episode_recorder=episode_recorder,
        run_curves=run_curves,
        plot_learning_curve=plot_learning_curve,
        warm_up=warm_up,
    )
