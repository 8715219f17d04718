"""The two small interfaces through which the one loop talks to recorders and logs.

The episode loop (``training/loop.py``) calls an :class:`EpisodeHook` for every env of a vector
step; the recording side (``drive_rl.viz``) implements it as ``EpisodeRecorder``, and the command
layer passes it in (:class:`RunOutputs`). Training curves
go to :class:`MetricsSink` objects: the run directory's ``metrics.jsonl`` and the run-level
recording (``viz.RunRecording``). Hooks decide themselves which episodes they keep.

``metrics.jsonl`` holds one JSON object per line, appended and flushed:
``{"kind": "episode", "step": <decisions so far>, "episode": n, <METRIC_KEYS...>}``,
``{"kind": "update", "step": s, "loss": ..., "epsilon": ... or "entropy": ...}``,
``{"kind": "eval", "step": s, "return": mean, "return_std": std, "collision": mean,
"success": mean, "mean_speed_mps": mean}``.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Protocol

import numpy as np

from drive_rl.agents.base import Action
from drive_rl.types import RoadGeometry


class EpisodeHook(Protocol):
    """Called by the ONE episode loop (training/loop.py) for every env of a vector step."""

    def keeps(self, episode: int) -> bool:
        """Whether this hook keeps episode ``episode``'s steps: only then do the step infos the
        loop passes carry the full ``"snapshot"`` (shipping it costs every worker step)."""
        ...

    def episode_start(self, env_index: int, episode: int, road: RoadGeometry, info: dict) -> None:
        """``episode``: global episode counter of this loop; ``road``: that env's static lanes
        (fetched once per env); ``info``: the reset info (has ``"snapshot"``)."""
        ...

    def step(
        self,
        env_index: int,
        action: Action,
        reward: float,
        info: dict,
        extras: dict[str, np.ndarray],
    ) -> None:
        """``info``: the step's info of THAT episode (the final info at an episode's end, not the
        reset one; with ``"snapshot"`` where ``keeps``); ``extras``: that env's row of
        ``ActOutput.extras``, e.g. ``{"q_values": (5,)}`` or ``{"probs": (5,)}``."""
        ...

    def episode_end(self, env_index: int, episode: int, summary: dict[str, float]) -> None:
        """``summary``: ``EpisodeMetrics.summary()`` (keys ``METRIC_KEYS``)."""
        ...

    def close(self) -> None: ...


def any_keeps(hooks: list[EpisodeHook], episode: int) -> bool:
    """Whether some hook keeps ``episode``'s steps (then its infos carry snapshots)."""
    return any(hook.keeps(episode) for hook in hooks)


class MetricsSink(Protocol):
    """Training curves: the run directory's metrics.jsonl and the run-level recording take these."""

    def write(self, kind: str, step: int, values: dict[str, float]) -> None: ...

    def close(self) -> None: ...


EpisodeRecorderFactory = Callable[[Path, int, str, str], EpisodeHook]
"""(folder, every Kth episode, scenario name, file prefix) -> a hook recording those episodes."""


@dataclass(frozen=True)
class RunOutputs:
    """What a training run writes beside its metrics and checkpoints, plugged in by the command
    layer (``commands/recording.py``), so that training imports no viz. None: not written."""

    episode_recorder: EpisodeRecorderFactory | None = None
    """Records training episodes (``record_every``) and every evaluation episode."""
    run_curves: Callable[[Path], MetricsSink] | None = None
    """(file) -> a sink of the training curves (``train.rrd``)."""
    plot_learning_curve: Callable[[Path], None] | None = None
    """(run directory) -> draws its ``metrics.jsonl`` as a picture."""
    warm_up: Callable[[], None] | None = None
    """Imports what the above will need (rerun, matplotlib: most of a second of CPU): a run
    calls it in a thread of its own while it waits for its worker envs to start, when it has
    nothing else to do, instead of when it first records and when it draws."""
