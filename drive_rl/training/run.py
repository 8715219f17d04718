"""The run around the stepping: what every training run does, whatever steps its envs.

:class:`Run` owns the counters, the update windows, the sinks (``metrics.jsonl``, the curves),
evaluation, checkpoints (every ``checkpoint_every`` decisions and every few minutes of wall
time), the stop signals, the progress bar and the learning-curve picture. What steps the envs
is a :class:`Stepper`: the one episode loop (``train.LoopStepper``) or A3C's actor-learner
processes (``a3c.A3CStepper``); it supplies only its stepping and its state. Which one a run
gets is chosen once, in ``train.train``.

Ctrl-C and SIGTERM (``stops.py``) set a flag checked after each step (each batch of A3C's
reports) and before each step of an evaluation: the run writes a checkpoint and stops cleanly
(a second Ctrl-C aborts at once); an evaluation a stop cut short writes nothing, and the resume
runs it. The budget's checkpoint is written before the final evaluation, so that a stop, or a
scheduler's SIGKILL after its SIGTERM, during that evaluation loses no training; ``--resume``
of such a run evaluates and trains nothing more (``train.SpentStepper``).
"""

from __future__ import annotations

import contextlib
import json
import threading
from collections.abc import Callable
from contextlib import AbstractContextManager
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any, Protocol

import numpy as np

from drive_rl.agents.base import config_dict
from drive_rl.config import Scenario
from drive_rl.training.checkpoint import WallClockDue, save_checkpoint
from drive_rl.training.evaluate import EvaluationStopped, evaluate, summary_line
from drive_rl.training.hooks import EpisodeHook, MetricsSink, RunOutputs
from drive_rl.training.local_pool import LocalPoolMaker
from drive_rl.training.pool_interface import Pool, PoolMaker
from drive_rl.training.progress import Progress
from drive_rl.training.rundir import JsonlSink, write_json
from drive_rl.training.settings import TrainSettings
from drive_rl.training.stops import Interrupted, stopped_if_signalled


@dataclass
class TrainResult:
    run_dir: Path
    decisions: int
    episodes: int
    final_eval: dict[str, Any] | None


@dataclass
class Advance:
    """What a stepper did since it was last asked."""

    episodes: list[tuple[int, dict[str, float]]] = field(default_factory=list)
    """(decisions when it ended, its ``episode`` line: number, summary, ...) per finished one."""
    stats: list[dict[str, float]] = field(default_factory=list)
    """The agent's learning statistics, one dict per update, for the update windows."""


class Stepper(Protocol):
    """What steps a run's envs: the one episode loop, or A3C's workers."""

    agent: Any
    """The policy evaluation runs and checkpoints keep."""
    schedule: str
    """The schedule's name, kept in checkpoints (``plan.py``; A3C's: ``asynchronous``)."""

    @property
    def decisions(self) -> int: ...

    @property
    def episodes(self) -> int: ...

    def advance(self) -> Advance:
        """One step of the loop (A3C: the reports that arrived)."""
        ...

    def finish(self) -> Advance:
        """The budget is spent: stop stepping; what is still to be reported."""
        ...

    def paused(self) -> AbstractContextManager[None]:
        """One consistent policy and state while the block runs (an evaluation, a checkpoint)."""
        ...

    def checkpoint_state(self) -> tuple[dict[str, Any], dict[str, Any]]:
        """(the agent's state, the loop's state) for a checkpoint."""
        ...

    def take_restarts(self) -> list[dict[str, Any]]:
        """Worker restarts since the last call (one ``worker_restart`` record each)."""
        ...

    def close(self) -> None: ...


def run_config_tables(settings: TrainSettings, agent_config: Any) -> dict[str, dict[str, Any]]:
    return {"run": asdict(settings), "agent": config_dict(agent_config)}


class Run:
    """One training run into ``run_dir``: fresh, or continued from the checkpoint ``resume``."""

    def __init__(
        self,
        settings: TrainSettings,
        agent_config: Any,
        scenario: Scenario,
        run_dir: Path,
        *,
        resume: dict[str, Any] | None,
        progress: bool,
        stop: list[str],
        outputs: RunOutputs,
        remote: PoolMaker | None,
    ) -> None:
        self.settings = settings
        self.agent_config = agent_config
        self.scenario = scenario
        self.run_dir = run_dir
        self.resume = resume
        self.progress = progress
        self.stop = stop
        self.outputs = outputs
        self.pools: PoolMaker = remote or LocalPoolMaker()
        self.counters = {
            "next_eval": settings.eval_every or settings.steps,
            "next_checkpoint": settings.checkpoint_every,
            "next_log": settings.log_every,
            "last_eval": -1,
        }
        self.window: dict[str, list[float]] = {}
        if resume is not None:
            self.counters.update({k: int(v) for k, v in resume["train"]["counters"].items()})
            self.window = {k: [float(x) for x in v] for k, v in resume["train"]["window"].items()}
        self.hooks: list[EpisodeHook] = []
        self.sinks: list[MetricsSink] = []
        self.eval_pool: Pool | None = None

    def recorder(self, every: int, prefix: str) -> EpisodeHook | None:
        """The recorder ``outputs`` provides for every ``every``-th episode; None for none."""
        if self.outputs.episode_recorder is None or every <= 0:
            return None
        folder = self.run_dir / "episodes"
        return self.outputs.episode_recorder(folder, every, self.scenario.name, prefix)

    def warm_up_outputs(self) -> None:
        """Start the outputs' imports (``RunOutputs.warm_up``) in a thread of their own: for
        while this process waits for its worker envs to start. A failure there is left to the
        output's own import to report."""
        warm_up = self.outputs.warm_up
        if warm_up is None:
            return

        def quietly() -> None:
            with contextlib.suppress(Exception):
                warm_up()

        threading.Thread(target=quietly, name="drive-rl outputs warm-up", daemon=True).start()

    def training_hooks(self) -> list[EpisodeHook]:
        """The hooks of the training episodes (closed by the run)."""
        recorder = self.recorder(self.settings.record_every, prefix="train")
        if recorder is not None:
            self.hooks.append(recorder)
        return list(self.hooks)

    # --- the run ------------------------------------------------------------------------------
    def drive(self, start: Callable[[Run], Stepper]) -> TrainResult:
        """Start the stepper and run it to the budget or a stop signal."""
        stepper: Stepper | None = None
        try:
            with stopped_if_signalled(self.stop):
                stepper = start(self)
            return self._drive(stepper)
        finally:
            try:  # a sink that cannot close (a full disk) must not leave the workers running
                self._close_outputs()
            finally:
                if stepper is not None:
                    stepper.close()
                if self.eval_pool is not None:
                    self.eval_pool.close()

    def _drive(self, stepper: Stepper) -> TrainResult:
        settings, counters = self.settings, self.counters
        self.metrics = JsonlSink(self.run_dir / "metrics.jsonl")
        self.sinks.append(self.metrics)
        if self.outputs.run_curves is not None:
            curves = self.outputs.run_curves(self.run_dir / "train.rrd")
            if self.resume is not None:  # it rewrites its file: give it the curves so far first
                _replay_metrics(self.run_dir / "metrics.jsonl", curves)
            self.sinks.append(curves)
        self.bar = Progress(settings.steps, start=stepper.decisions, enabled=self.progress)
        self.wall_clock = WallClockDue()  # a slow run checkpoints every few minutes too
        # a resume of a run stopped during a periodic evaluation: that evaluation, first
        evaluated = not self._evaluation_due(stepper.decisions) or self._evaluate_paused(stepper)
        while evaluated and stepper.decisions < settings.steps and not self.stop:
            self._take(stepper, stepper.advance())
            decisions = stepper.decisions
            if decisions >= counters["next_log"]:
                self._write_window(decisions)
                while counters["next_log"] <= decisions:
                    counters["next_log"] += settings.log_every
            if self._evaluation_due(decisions) and not self._evaluate_paused(stepper):
                break  # stopped during it: the checkpoint below, the evaluation left to come
            if decisions >= counters["next_checkpoint"] or self.wall_clock.due():
                self._catch_up("next_checkpoint", settings.checkpoint_every, decisions)
                with stepper.paused():
                    self._checkpoint(stepper, step_file=True)
            self.bar.update(decisions)
        if self.stop:
            # (a periodic checkpoint due where a stop ended the evaluation before it: this one)
            due = stepper.decisions >= counters["next_checkpoint"]
            self._catch_up("next_checkpoint", settings.checkpoint_every, stepper.decisions)
            with stepper.paused():
                latest = self._checkpoint(stepper, step_file=due)
            self._finish_outputs(stepper.decisions)
            raise Interrupted(self.stop[0], latest)
        self._take(stepper, stepper.finish())
        decisions = stepper.decisions
        self._write_window(decisions)  # the last, partial update window
        # a later --resume with more steps goes on with the schedule, not a catch-up
        if settings.eval_every:
            self._catch_up("next_eval", settings.eval_every, decisions)
        self._catch_up("next_checkpoint", settings.checkpoint_every, decisions)
        # the budget's checkpoint before the final evaluation: a stop (or a kill) during that
        # loses no training; --resume then runs the evaluation alone (``last_eval`` says so)
        latest = self._checkpoint(stepper, step_file=True)
        final_eval = None
        if settings.eval_episodes and counters["last_eval"] != decisions:
            final_eval = self._evaluate(stepper)
            if final_eval is None:
                self._finish_outputs(decisions)
                raise Interrupted(self.stop[0], latest)
            self._checkpoint(stepper, step_file=False)  # the same, with its evaluation done
        self._finish_outputs(decisions)
        return TrainResult(self.run_dir, decisions, stepper.episodes, final_eval)

    def _evaluation_due(self, decisions: int) -> bool:
        """A periodic evaluation is due at ``decisions`` (the final one is not periodic)."""
        settings = self.settings
        return bool(
            settings.eval_every
            and settings.eval_episodes
            and decisions >= self.counters["next_eval"]
            and decisions < settings.steps
            and decisions != self.counters["last_eval"]
        )

    def _evaluate_paused(self, stepper: Stepper) -> bool:
        """The periodic evaluation, the stepper paused; False where a stop signal ended it
        first (nothing of it written, the schedule not moved on: a resume runs it)."""
        with stepper.paused():
            if self._evaluate(stepper) is None:
                return False
        self._catch_up("next_eval", self.settings.eval_every, stepper.decisions)
        return True

    def _take(self, stepper: Stepper, advance: Advance) -> None:
        """Restarts, episodes and learning statistics of one advance, to the sinks and window."""
        for restart in stepper.take_restarts():  # a worker replaced, its episode replayed
            self.metrics.write("worker_restart", stepper.decisions, restart)
        for step, line in advance.episodes:
            self._write("episode", step, line)
            self.bar.episode(line)
        for stats in advance.stats:
            for key, value in stats.items():
                self.window.setdefault(key, []).append(value)

    def _catch_up(self, counter: str, every: int, decisions: int) -> None:
        while self.counters[counter] <= decisions:
            self.counters[counter] += every

    def _write(self, kind: str, step: int, values: dict[str, float]) -> None:
        for sink in self.sinks:
            sink.write(kind, step, values)

    def _write_window(self, decisions: int) -> None:
        if self.window:
            means = {k: float(np.mean(v)) for k, v in self.window.items()}
            self._write("update", decisions, means)
        self.window = {}

    def _checkpoint(self, stepper: Stepper, step_file: bool) -> Path:
        decisions = stepper.decisions
        folder = self.run_dir / "checkpoints"
        latest = folder / "latest.pt"
        paths = [folder / f"step-{decisions}.pt", latest] if step_file else [latest]
        agent_state, loop_state = stepper.checkpoint_state()
        save_checkpoint(
            paths,
            {
                "agent": self.settings.agent,
                "schedule": stepper.schedule,
                "agent_config": config_dict(self.agent_config),
                "scenario": self.settings.scenario,
                # what the policy's inputs mean, so that eval on another scenario (or on another
                # machine, where the training scenario's file is not) can refuse a mismatch
                "observation": asdict(self.scenario.observation),
                # and what its decisions mean: how long one is held, what it may ask for
                "decision": {
                    "decision_period_s": self.scenario.episode.decision_period_s,
                    "action": asdict(self.scenario.action),
                },
                "settings": asdict(self.settings),
                "agent_state": agent_state,
                "loop": loop_state,
                "train": {"counters": dict(self.counters), "window": self.window},
            },
        )
        self.wall_clock.written()
        return latest

    def _evaluate(self, stepper: Stepper) -> dict[str, Any] | None:
        """An evaluation at the stepper's decisions, written to the sinks and ``eval/``; None
        where a stop signal came first (asked before each of its steps): nothing written."""
        settings, decisions = self.settings, stepper.decisions
        if self.eval_pool is None:  # its own workers: a SUMO eval needs its own process too
            n_eval = max(1, min(settings.envs, settings.eval_episodes))
            self.eval_pool = self.pools.pool(self.scenario, n_eval)
        recorder = self.recorder(1, prefix=f"eval-step-{decisions}")
        hooks = [recorder] if recorder is not None else []
        try:
            result = evaluate(
                stepper.agent,
                self.eval_pool,
                settings.eval_episodes,
                settings.eval_seed,
                hooks,
                name=settings.agent,
                stopped=lambda: bool(self.stop),
            )
        except EvaluationStopped:
            return None
        finally:
            for hook in hooks:
                hook.close()
            for restart in self.eval_pool.take_restarts():
                self.metrics.write("worker_restart", decisions, {"eval": True, **restart})
        data = {
            "step": decisions,
            "scenario": self.scenario.name,
            "first_seed": settings.eval_seed,
            **result.as_dict(),
        }
        write_json(self.run_dir / "eval" / f"step-{decisions}.json", data)
        line = summary_line(result.metrics)
        self._write("eval", decisions, line)
        self.bar.evaluation(decisions, line["return"], line["collision"])
        self.counters["last_eval"] = decisions
        return data

    def _finish_outputs(self, decisions: int) -> None:
        self.bar.close(decisions)
        self._close_outputs()
        plot = self.outputs.plot_learning_curve
        if plot is not None and (self.run_dir / "metrics.jsonl").is_file():
            try:
                plot(self.run_dir)
            except Exception as error:  # a picture must never lose a finished run
                print(f"drive-rl: learning curve not drawn: {error}")

    def _close_outputs(self) -> None:
        """Close hooks and sinks once (a recording is complete only once closed)."""
        while self.hooks:
            self.hooks.pop().close()
        while self.sinks:
            self.sinks.pop().close()


def _replay_metrics(path: Path, sink: MetricsSink) -> None:
    if not path.is_file():
        return
    for line in path.read_text(encoding="utf-8").splitlines():
        try:
            record = json.loads(line)
        except json.JSONDecodeError:
            continue
        kind, step = record.pop("kind", None), record.pop("step", None)
        if isinstance(kind, str) and isinstance(step, int):
            sink.write(kind, step, {k: v for k, v in record.items() if v is not None})
