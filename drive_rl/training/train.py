"""Training: ``train()`` runs the one episode loop (or A3C's workers) for N decisions.

The run around the stepping (evaluation, checkpoints, logs, stop signals, the curves) is
``run.Run``'s; here the run starts: the settings checked, the scenario loaded once, the stepper
chosen (the one place that hands an asynchronous agent to ``a3c.py``), the envs and the agent
built, a checkpoint's state restored. A checkpoint keeps everything needed to continue as if
never stopped: the agent's state (networks, target, optimizer, replay buffer, schedule
position, its generators), the loop's counters and, per env, the running episode's reset seed
and the actions taken since; resuming replays those actions to rebuild each simulator exactly.
"""

from __future__ import annotations

from collections.abc import Callable
from contextlib import nullcontext
from dataclasses import replace
from pathlib import Path
from typing import Any

from drive_rl.agents.base import AsynchronousAgent
from drive_rl.env.driving_env import env_spaces
from drive_rl.errors import UserError
from drive_rl.traffic.scenario import load_scenario
from drive_rl.training.checkpoint import load_checkpoint
from drive_rl.training.forkserver import start_workers_early, uses_workers
from drive_rl.training.hooks import RunOutputs
from drive_rl.training.local_pool import LocalPoolMaker
from drive_rl.training.loop import EpisodeLoop
from drive_rl.training.plan import SchedulePlan, schedule_plan, schedules_of_checkpoint
from drive_rl.training.pool_interface import PoolMaker
from drive_rl.training.run import Advance, Run, Stepper, TrainResult, run_config_tables
from drive_rl.training.rundir import named_run, truncate_metrics, write_config
from drive_rl.training.seeds import training_seeds
from drive_rl.training.settings import ENVS_MAX, SEED_MAX, TrainSettings
from drive_rl.training.stops import Interrupted, stop_on_signals

__all__ = [  # what the command layer and the tests have always imported from here
    "ENVS_MAX",
    "SEED_MAX",
    "Interrupted",
    "TrainResult",
    "TrainSettings",
    "final_evaluation_pending",
    "load_run",
    "run_config_tables",
    "settings_from_checkpoint",
    "train",
    "unstarted_run",
]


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
    from drive_rl.agents.registry import get_agent

    # the handlers go in before anything starts: a SIGTERM while the workers start up still
    # ends in a checkpoint and a clean exit
    with stop_on_signals() as stop:
        settings.check()
        scenario = load_scenario(settings.scenario)
        _, agent_cls = get_agent(settings.agent)
        start: Callable[[Run], Stepper] = _start_loop
        if resume is not None and int(resume["loop"]["decisions"]) >= settings.steps:
            start = SpentStepper.start  # its final evaluation still to do: nothing to step
        elif isinstance(agent_cls, AsynchronousAgent):  # A3C: its own actor-learner processes
            from drive_rl.training.a3c import start_asynchronous

            start = start_asynchronous
        elif resume is not None:  # before anything is written: the run directory stays as it is
            workers = remote is not None or uses_workers(scenario, settings.envs)
            plan = schedule_plan(agent_cls, settings.envs, workers)
            _refuse_another_schedule(run_dir, resume, plan)
        write_config(run_dir / "config.toml", run_config_tables(settings, agent_config))
        if resume is not None:  # (and an evaluation the checkpoint does not know of: redone)
            counters = resume["train"]["counters"]
            truncate_metrics(
                run_dir / "metrics.jsonl",
                int(resume["loop"]["decisions"]),
                evaluated_to=int(counters.get("last_eval", -1)),
            )
        run = Run(
            settings,
            agent_config,
            scenario,
            run_dir,
            resume=resume,
            progress=progress,
            stop=stop,
            outputs=outputs or RunOutputs(),
            remote=remote,
        )
        return run.drive(start)


class LoopStepper:
    """The one episode loop as a run's stepper (every agent but the asynchronous one)."""

    def __init__(self, loop: EpisodeLoop) -> None:
        self.loop = loop
        self.agent = loop.agent
        self.schedule = loop.schedule.name

    @property
    def decisions(self) -> int:
        return self.loop.decisions

    @property
    def episodes(self) -> int:
        return self.loop.episodes

    def advance(self) -> Advance:
        result = self.loop.step()
        return Advance(
            [(f.decisions, {"episode": f.episode, **f.summary}) for f in result.finished],
            [result.stats] if result.stats else [],
        )

    def finish(self) -> Advance:
        return Advance()

    def paused(self) -> nullcontext[None]:
        return nullcontext()  # the loop is in this process: it is paused between steps

    def checkpoint_state(self) -> tuple[dict[str, Any], dict[str, Any]]:
        return self.agent.state_dict(), self.loop.state_dict()

    def take_restarts(self) -> list[dict[str, Any]]:
        return self.loop.pool.take_restarts()

    def close(self) -> None:
        self.loop.pool.close()


class SpentStepper:
    """A resumed run whose budget its checkpoint had already spent, stopped before its final
    evaluation was done: the checkpoint's agent for that evaluation, and nothing to step (no
    pool, no workers); its checkpoint state is the one it was restored from."""

    def __init__(self, agent: Any, resume: dict[str, Any]) -> None:
        self.agent = agent
        self.resume = resume
        self.schedule = str(resume["schedule"])

    @classmethod
    def start(cls, run: Run) -> Stepper:
        assert run.resume is not None
        return cls(_restored_agent(run)[1], run.resume)

    @property
    def decisions(self) -> int:
        return int(self.resume["loop"]["decisions"])

    @property
    def episodes(self) -> int:
        return int(self.resume["loop"]["episodes"])

    def advance(self) -> Advance:
        raise RuntimeError("a spent run has nothing to step")

    def finish(self) -> Advance:
        return Advance()

    def paused(self) -> nullcontext[None]:
        return nullcontext()

    def checkpoint_state(self) -> tuple[dict[str, Any], dict[str, Any]]:
        return self.resume["agent_state"], self.resume["loop"]

    def take_restarts(self) -> list[dict[str, Any]]:
        return []

    def close(self) -> None:
        pass


def final_evaluation_pending(state: dict[str, Any], settings: TrainSettings) -> bool:
    """The checkpoint ``state`` spent the budget ``settings.steps`` (or more), but the run was
    stopped before its final evaluation was done (the budget's checkpoint is written first)."""
    done = int(state["loop"]["decisions"])
    last_eval = int(state["train"]["counters"].get("last_eval", -1))
    return bool(settings.eval_episodes) and settings.steps <= done and last_eval != done


def _restored_agent(run: Run) -> tuple[Any, Any]:
    """The run's agent class and agent, restored from its checkpoint where it resumes."""
    from drive_rl.agents.registry import get_agent

    _, agent_cls = get_agent(run.settings.agent)
    agent = agent_cls(*env_spaces(run.scenario), run.agent_config, run.settings.seed)
    if run.resume is not None:
        agent.load_state_dict(run.resume["agent_state"])
    return agent_cls, agent


def _start_loop(run: Run) -> Stepper:
    """The training pool and the loop, started fresh or rebuilt from the checkpoint."""
    settings, scenario = run.settings, run.scenario
    start_workers_early(scenario, settings.envs)  # they start while the agent is built
    agent_cls, agent = _restored_agent(run)
    if not isinstance(run.pools, LocalPoolMaker) or uses_workers(scenario, settings.envs):
        run.warm_up_outputs()  # while the workers start (the forkserver imports the simulator)
    pool = run.pools.training_pool(scenario, settings.envs, agent_cls)
    try:
        loop = EpisodeLoop(
            pool,
            agent,
            training_seeds(settings.seed),
            explore=True,
            learn=True,
            hooks=run.training_hooks(),
            max_decisions=settings.steps,
        )
        loop.start(None if run.resume is None else run.resume["loop"])
    except BaseException:
        pool.close()
        raise
    return LoopStepper(loop)


def _refuse_another_schedule(run_dir: Path, checkpoint: dict[str, Any], plan: SchedulePlan) -> None:
    """One line for a checkpoint another schedule wrote (an earlier drive-rl's lockstep for
    rollouts or for an off-policy agent on several envs; envs now remote that were local): it
    evaluates, but it does not resume."""
    saved = schedules_of_checkpoint(checkpoint)
    if plan.name in saved:
        return
    raise UserError(
        f"{run_dir}: the checkpoint was written by another schedule ({'/'.join(saved)}) than "
        f"this run's ({plan.name}): it evaluates, but resumes only under the schedule that "
        "wrote it (the same drive-rl, envs and --ray)"
    )


def unstarted_run(path: str | Path) -> tuple[Path, dict[str, Any]] | None:
    """A run directory that never wrote a checkpoint (stopped or killed before its first) but
    has its ``config.toml``: its saved settings and agent configuration, to train it from
    decision 0. None for anything else."""
    run_dir = named_run(Path(path))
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
