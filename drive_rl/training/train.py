"""Training: the one loop driven for N decisions, with evaluation, checkpoints, logs and recordings.

A checkpoint keeps everything needed to continue as if never stopped: the agent's state (networks,
target, optimizer, replay buffer, schedule position, its generators), the loop's counters and, per
env, the running episode's reset seed and the actions taken since; resuming replays those actions
to rebuild each simulator exactly. Ctrl-C and SIGTERM finish the current vector step, write a
checkpoint and stop cleanly (a second Ctrl-C aborts at once).
"""

from __future__ import annotations

import contextlib
import json
import signal
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import asdict, dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np

from drive_rl.agents.base import AsynchronousAgent, OffPolicyAgent
from drive_rl.config import Scenario
from drive_rl.env.driving_env import env_spaces
from drive_rl.errors import UserError
from drive_rl.traffic.scenario import load_scenario
from drive_rl.training.checkpoint import WallClockDue, load_checkpoint, save_checkpoint
from drive_rl.training.evaluate import DEFAULT_EVAL_SEED, check_eval_seeds, evaluate, summary_line
from drive_rl.training.forkserver import start_workers_early
from drive_rl.training.hooks import EpisodeHook, MetricsSink, RunOutputs
from drive_rl.training.loop import EpisodeLoop, plays_rollouts
from drive_rl.training.pool_interface import LocalEnvs, Pool, PoolMaker
from drive_rl.training.progress import Progress
from drive_rl.training.rundir import JsonlSink, truncate_metrics, write_config, write_json
from drive_rl.training.seeds import training_seeds

SEED_MAX = 2**32 - 1
ENVS_MAX = 512


@dataclass(frozen=True)
class TrainSettings:
    scenario: str = "highway"
    """Scenario name (shipped) or path to a scenario file or folder."""
    agent: str = "dqn"
    """Agent name (see ``agents/registry.py``)."""
    steps: int = 20_000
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


def _episode_recorder(
    outputs: RunOutputs, out_dir: Path, every: int, scenario: Scenario, prefix: str
) -> EpisodeHook | None:
    """The recorder ``outputs`` provides for every ``every``-th episode; None for none."""
    if outputs.episode_recorder is None or every <= 0:
        return None
    return outputs.episode_recorder(out_dir, every, scenario.name, prefix)


@contextmanager
def _stop_on_signals() -> Iterator[list[str]]:
    """SIGTERM and the first Ctrl-C set a flag the loop checks after each step."""
    stop: list[str] = []
    previous = {}

    def handler(signum: int, frame: Any) -> None:
        if signum == signal.SIGINT and stop:
            raise KeyboardInterrupt  # a second Ctrl-C: abort without waiting
        stop.append(signal.Signals(signum).name)

    for sig in (signal.SIGINT, signal.SIGTERM):
        # outside the main thread there are no handlers and so no graceful stop
        with contextlib.suppress(ValueError):
            previous[sig] = signal.signal(sig, handler)
    try:
        yield stop
    finally:
        for sig, old in previous.items():
            signal.signal(sig, old)


class Interrupted(Exception):
    """Training stopped by a signal after writing its checkpoint; ``checkpoint`` None: stopped
    while starting, when there was nothing new to save (a run that never wrote a checkpoint
    starts again from its ``config.toml`` with ``--resume``; see :func:`unstarted_run`)."""

    def __init__(self, signal_name: str, checkpoint: Path | None) -> None:
        super().__init__(f"{signal_name}: stopped; checkpoint {checkpoint}")
        self.signal_name = signal_name
        self.checkpoint = checkpoint


@dataclass
class TrainResult:
    run_dir: Path
    decisions: int
    episodes: int
    final_eval: dict[str, Any] | None


def run_config_tables(settings: TrainSettings, agent_config: Any) -> dict[str, dict[str, Any]]:
    return {"run": asdict(settings), "agent": asdict(agent_config)}


def train(
    settings: TrainSettings,
    agent_config: Any,
    run_dir: Path,
    *,
    resume: dict[str, Any] | None = None,
    progress: bool = True,
    outputs: RunOutputs | None = None,
    remote: PoolMaker | None = None,
) -> TrainResult:
    """Train into ``run_dir`` (fresh, or continued from the checkpoint ``resume``), writing
    what ``outputs`` provides beside the metrics (recordings, curves, a picture; the command
    layer's ``recording_outputs()``; none by default); ``remote``: the envs on other machines
    (``ray_pool``) instead of local workers."""
    # the handlers go in before anything starts: a SIGTERM while the workers start up still
    # ends in a checkpoint and a clean exit
    with _stop_on_signals() as stop:
        return _train(
            settings, agent_config, run_dir, resume, progress, stop, outputs or RunOutputs(), remote
        )


def _train(
    settings: TrainSettings,
    agent_config: Any,
    run_dir: Path,
    resume: dict[str, Any] | None,
    progress: bool,
    stop: list[str],
    outputs: RunOutputs,
    remote: PoolMaker | None = None,
) -> TrainResult:
    from drive_rl.agents.registry import get_agent

    settings.check()
    scenario = load_scenario(settings.scenario)
    _, agent_cls = get_agent(settings.agent)
    if isinstance(agent_cls, AsynchronousAgent):  # A3C: its own actor-learner processes
        from drive_rl.training.a3c import train_asynchronous

        return train_asynchronous(settings, agent_config, run_dir, resume, progress, stop, outputs)
    if resume is not None:  # before anything is written: the run directory stays as it is
        _refuse_another_schedule(run_dir, resume["loop"], agent_cls, settings.envs)
    write_config(run_dir / "config.toml", run_config_tables(settings, agent_config))
    if resume is not None:
        truncate_metrics(run_dir / "metrics.jsonl", int(resume["loop"]["decisions"]))
    with _stopped_if_signalled(stop):
        start_workers_early(scenario, settings.envs)  # they start while the agent is built
    agent = agent_cls(*env_spaces(scenario), agent_config, settings.seed)
    if resume is not None:
        agent.load_state_dict(resume["agent_state"])
    with _stopped_if_signalled(stop):
        pool = (remote or LocalEnvs()).training_pool(scenario, settings.envs, agent_cls)
    eval_pool: Pool | None = None
    hooks: list[EpisodeHook] = []
    sinks: list[MetricsSink] = []
    try:
        recorder = _episode_recorder(
            outputs, run_dir / "episodes", settings.record_every, scenario, prefix="train"
        )
        if recorder is not None:
            hooks.append(recorder)
        metrics = JsonlSink(run_dir / "metrics.jsonl")
        sinks.append(metrics)
        if outputs.run_curves is not None:
            curves = outputs.run_curves(run_dir / "train.rrd")
            if resume is not None:  # it rewrites its file: give it the curves so far first
                _replay_metrics(run_dir / "metrics.jsonl", curves)
            sinks.append(curves)
        loop = EpisodeLoop(
            pool,
            agent,
            training_seeds(settings.seed),
            explore=True,
            learn=True,
            hooks=hooks,
            max_decisions=settings.steps,
        )
        with _stopped_if_signalled(stop):
            loop.start(None if resume is None else resume["loop"])
        counters = {
            "next_eval": settings.eval_every or settings.steps,
            "next_checkpoint": settings.checkpoint_every,
            "next_log": settings.log_every,
            "last_eval": -1,
        }
        window: dict[str, list[float]] = {}
        if resume is not None:
            counters.update({k: int(v) for k, v in resume["train"]["counters"].items()})
            window = {k: [float(x) for x in v] for k, v in resume["train"]["window"].items()}
        bar = Progress(settings.steps, start=loop.decisions, enabled=progress)
        final_eval: dict[str, Any] | None = None

        def write(kind: str, step: int, values: dict[str, float]) -> None:
            for sink in sinks:
                sink.write(kind, step, values)

        wall_clock = WallClockDue()  # a slow run checkpoints every few minutes too

        def checkpoint(step_file: bool) -> Path:
            folder = run_dir / "checkpoints"
            latest = folder / "latest.pt"
            paths = [folder / f"step-{loop.decisions}.pt", latest] if step_file else [latest]
            save_checkpoint(
                paths,
                {
                    "agent": settings.agent,
                    "agent_config": asdict(agent_config),
                    "scenario": settings.scenario,
                    "settings": asdict(settings),
                    "agent_state": agent.state_dict(),
                    "loop": loop.state_dict(),
                    "train": {"counters": dict(counters), "window": window},
                },
            )
            wall_clock.written()
            return latest

        def run_evaluation() -> dict[str, Any]:
            nonlocal eval_pool
            if eval_pool is None:  # its own workers: a SUMO eval needs its own process too
                n_eval = max(1, min(settings.envs, settings.eval_episodes))
                eval_pool = (remote or LocalEnvs()).pool(scenario, n_eval)
            eval_hooks: list[EpisodeHook] = []
            eval_recorder = _episode_recorder(
                outputs, run_dir / "episodes", 1, scenario, prefix=f"eval-step-{loop.decisions}"
            )
            if eval_recorder is not None:
                eval_hooks.append(eval_recorder)
            try:
                result = evaluate(
                    agent,
                    eval_pool,
                    settings.eval_episodes,
                    settings.eval_seed,
                    eval_hooks,
                    name=settings.agent,
                )
            finally:
                for hook in eval_hooks:
                    hook.close()
                for restart in eval_pool.take_restarts():
                    metrics.write("worker_restart", loop.decisions, {"eval": True, **restart})
            data = {
                "step": loop.decisions,
                "scenario": scenario.name,
                "first_seed": settings.eval_seed,
                **result.as_dict(),
            }
            write_json(run_dir / "eval" / f"step-{loop.decisions}.json", data)
            line = summary_line(result.metrics)
            write("eval", loop.decisions, line)
            bar.evaluation(loop.decisions, line["return"], line["collision"])
            counters["last_eval"] = loop.decisions
            return data

        while loop.decisions < settings.steps and not stop:
            result = loop.step()
            for restart in pool.take_restarts():  # a worker replaced, its episode replayed
                metrics.write("worker_restart", loop.decisions, restart)
            for f in result.finished:
                write("episode", f.decisions, {"episode": f.episode, **f.summary})
                bar.episode(f.summary)
            for key, value in result.stats.items():
                window.setdefault(key, []).append(value)
            if loop.decisions >= counters["next_log"]:
                if window:
                    write(
                        "update",
                        loop.decisions,
                        {k: float(np.mean(v)) for k, v in window.items()},
                    )
                window = {}
                while counters["next_log"] <= loop.decisions:
                    counters["next_log"] += settings.log_every
            if (
                settings.eval_every
                and settings.eval_episodes
                and loop.decisions >= counters["next_eval"]
                and loop.decisions < settings.steps
            ):
                run_evaluation()
                counters["next_eval"] += settings.eval_every
            if loop.decisions >= counters["next_checkpoint"] or wall_clock.due():
                if loop.decisions >= counters["next_checkpoint"]:
                    counters["next_checkpoint"] += settings.checkpoint_every
                checkpoint(step_file=True)
            bar.update(loop.decisions)
        if stop:
            latest = checkpoint(step_file=False)
            bar.close(loop.decisions)
            _close_all(hooks, sinks)
            _plot(outputs, run_dir)
            raise Interrupted(stop[0], latest)
        if window:  # the last, partial update window
            write("update", loop.decisions, {k: float(np.mean(v)) for k, v in window.items()})
            window = {}
        if settings.eval_episodes and counters["last_eval"] != loop.decisions:
            final_eval = run_evaluation()
        # a later --resume with more steps goes on with the schedule, not a catch-up
        while settings.eval_every and counters["next_eval"] <= loop.decisions:
            counters["next_eval"] += settings.eval_every
        while counters["next_checkpoint"] <= loop.decisions:
            counters["next_checkpoint"] += settings.checkpoint_every
        checkpoint(step_file=True)
        bar.close(loop.decisions)
        _close_all(hooks, sinks)
        _plot(outputs, run_dir)
        return TrainResult(run_dir, loop.decisions, loop.episodes, final_eval)
    finally:
        try:  # a sink that cannot close (a full disk) must not leave the workers running
            _close_all(hooks, sinks)
        finally:
            pool.close()
            if eval_pool is not None:
                eval_pool.close()


def _refuse_another_schedule(
    run_dir: Path, loop_state: dict[str, Any], agent_cls: type, n_envs: int
) -> None:
    """One line for a checkpoint whose loop state another schedule wrote (an earlier drive-rl's
    lockstep for rollouts, or for an off-policy agent on several envs): it evaluates, but it
    does not resume."""
    if plays_rollouts(agent_cls) and "rollout" not in loop_state:
        kind = "rollouts"
    elif isinstance(agent_cls, OffPolicyAgent) and n_envs > 1 and "in_flight" not in loop_state:
        kind = "staggered envs"
    else:
        return
    raise UserError(
        f"{run_dir}: the checkpoint was written with another schedule of {kind} (an "
        "earlier drive-rl): it evaluates, but resumes only with the drive-rl that wrote it"
    )


@contextmanager
def _stopped_if_signalled(stop: list[str]) -> Iterator[None]:
    """Starting failed after a stop signal arrived: taken for the signal's doing (one that
    reached a process the pool starts), so a stop, not an error; nothing was trained since the
    last checkpoint, if any. (The pool's own processes ignore the signals from birth, see
    ``forkserver_signals``: this is the net under that.)"""
    try:
        yield
    except Exception:
        if stop:
            raise Interrupted(stop[0], None) from None
        raise


def unstarted_run(path: str | Path) -> tuple[Path, dict[str, Any]] | None:
    """A run directory that never wrote a checkpoint (stopped or killed before its first) but
    has its ``config.toml``: its saved settings and agent configuration, to train it from
    decision 0. None for anything else."""
    run_dir = Path(path)
    config = run_dir / "config.toml"
    if not run_dir.is_dir() or any((run_dir / "checkpoints").glob("*.pt")):
        return None  # a step-N.pt without latest.pt: a full disk between the two writes
    if not config.is_file():
        return None
    from drive_rl.training.presets import read_toml

    tables = read_toml(config, "run configuration")
    if not isinstance(tables.get("run"), dict) or not isinstance(tables.get("agent"), dict):
        raise UserError(f"{config}: needs the [run] and [agent] tables drive-rl train writes")
    return run_dir, {"settings": tables["run"], "agent_config": tables["agent"]}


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


def _close_all(hooks: list[EpisodeHook], sinks: list[MetricsSink]) -> None:
    """Close hooks and sinks once (a recording is complete only once closed)."""
    while hooks:
        hooks.pop().close()
    while sinks:
        sinks.pop().close()


def _plot(outputs: RunOutputs, run_dir: Path) -> None:
    plot = outputs.plot_learning_curve
    if plot is not None and (run_dir / "metrics.jsonl").is_file():
        try:
            plot(run_dir)
        except Exception as error:  # a picture must never lose a finished run
            print(f"drive-rl: learning curve not drawn: {error}")


def load_run(run_or_checkpoint: str | Path) -> tuple[Path, dict[str, Any]]:
    """A run directory (its ``checkpoints/latest.pt``) or a checkpoint file inside one."""
    path = Path(run_or_checkpoint)
    if path.is_dir():
        checkpoint = path / "checkpoints" / "latest.pt"
        if not checkpoint.is_file():
            raise UserError(
                f"{path}: not a run directory with a checkpoint (no checkpoints/latest.pt)"
            )
        return path, load_checkpoint(checkpoint)
    state = load_checkpoint(path)
    return path.parent.parent, state


def settings_from_checkpoint(state: dict[str, Any], **overrides: Any) -> TrainSettings:
    saved = dict(state["settings"])
    known = set(TrainSettings.__dataclass_fields__)
    unknown = set(saved) - known
    if unknown:
        raise UserError(f"checkpoint settings have unknown keys: {', '.join(sorted(unknown))}")
    return replace(TrainSettings(**saved), **overrides)
