"""``drive-rl train`` and ``drive-rl quickstart``: flags in, settings and recorders to the
training layer, results printed.

The work itself is in ``training/train.py`` and ``training/run.py`` (training),
``training/evaluate.py`` (evaluation) and ``training/loop.py`` (the loop); what a run records
(``viz``) is plugged in here.
"""

from __future__ import annotations

import argparse
import errno
import sys
from dataclasses import replace
from pathlib import Path
from typing import Any

from drive_rl.agents.registry import BASELINE_NAMES
from drive_rl.commands.evaluate import Candidate, evaluate_policies
from drive_rl.commands.recording import recording_outputs
from drive_rl.commands.table import format_table
from drive_rl.errors import UserError
from drive_rl.limits import EXIT_INTERRUPTED

QUICKSTART_STEPS = 4_000
"""Decisions the quickstart trains for: about 40 s on 2 cores (training, evaluation, recordings)."""
QUICKSTART_EVAL_EPISODES = 10
QUICKSTART_PRESET = Path(__file__).resolve().parents[1] / "presets" / "dqn-quickstart.toml"


def scenario_argument(text: str) -> str:
    """A shipped name stays a name; a path, or the name of one in ./scenarios, becomes an
    absolute path, so a run resumes from anywhere. Anything else stays as given, so that the
    scenario's loading names it as the user wrote it (an empty entry of a list too: ``Path("")``
    is the current folder)."""
    from drive_rl.traffic.scenario import local_scenario, scenario_paths

    if text and Path(text).exists():
        return str(Path(text).resolve())
    if "," in text:  # a mix of scenarios: each entry as one
        return ",".join(scenario_argument(entry.strip()) for entry in text.split(","))
    if text in scenario_paths():
        return text
    local = local_scenario(text) if text else None  # ./scenarios/NAME (`drive-rl scenario new`)
    return str(local) if local is not None else text


# --- train ------------------------------------------------------------------------------------
_TRAIN_OVERRIDES = ("checkpoint_every", "eval_every", "eval_episodes", "record_every")


def train_command(args: argparse.Namespace) -> int:
    from drive_rl.agents.base import AsynchronousAgent
    from drive_rl.agents.registry import get_agent
    from drive_rl.training.checkpoint import remove_stale_temp_files
    from drive_rl.training.presets import config_from_dict, resolve_config
    from drive_rl.training.rundir import (
        RESUME_FLAGS,
        discard_unstarted,
        metrics_records,
        new_run_dir,
        run_checkpoint,
        truncate_metrics,
    )
    from drive_rl.training.train import (
        Interrupted,
        TrainSettings,
        final_evaluation_pending,
        settings_from_checkpoint,
        train,
        unstarted_run,
    )

    overrides = {k: getattr(args, k) for k in _TRAIN_OVERRIDES if getattr(args, k) is not None}
    if args.resume is not None:
        unstarted = unstarted_run(args.resume)
        if unstarted is not None:
            run_dir, state = unstarted
            _check_saved_settings(run_dir)
            steps = metrics_records(run_dir / "metrics.jsonl")  # every line a record
            planned = settings_from_checkpoint(state)
            first = min(planned.checkpoint_every, planned.steps)
            if steps and max(steps) >= first:  # past the first checkpoint: it was removed
                raise UserError(
                    f"{run_dir}: metrics.jsonl holds {len(steps)} records up to decision "
                    f"{max(steps)} but checkpoints/ has no checkpoint to continue them from; "
                    "restore the checkpoints, or train a new run (--out elsewhere)"
                )
        else:  # the newest complete checkpoint; config.toml may differ only where a flag is given
            flagged = [k for k in RESUME_FLAGS if getattr(args, k) is not None]
            run_dir, checkpoint, state = run_checkpoint(args.resume, may_differ=flagged)
            _check_saved_settings(run_dir)
            metrics_records(run_dir / "metrics.jsonl")  # every line a record
            remove_stale_temp_files(run_dir / "checkpoints")
        saved = state["settings"]
        for key in ("scenario", "agent", "seed", "envs"):
            given = getattr(args, key)
            if key == "scenario" and given is not None:
                given = scenario_argument(given)
            if given is not None and given != saved[key]:
                raise UserError(
                    f"--{key} {given}: the run {run_dir} was trained with "
                    f"{key} = {saved[key]!r}; leave it out when resuming"
                )
        if args.preset is not None or args.set:
            raise UserError(
                "--preset/--set: a resumed run keeps its hyperparameters "
                f"(see {run_dir / 'config.toml'})"
            )
        if args.steps is not None:
            overrides["steps"] = args.steps
        settings = settings_from_checkpoint(state, **overrides)
        settings.check()  # a run's config.toml is a file the user may have edited
        _refuse_moved_scenario(settings.scenario, run_dir)
        # it may have changed since the run began
        scenario = _checked_scenario(settings, remote=getattr(args, "ray", None) is not None)
        config_cls, agent_cls = get_agent(settings.agent)
        config = config_from_dict(config_cls, state["agent_config"], str(args.resume))
        resume: dict[str, Any] | None = state
        if unstarted is None:
            _refuse_changed_observation(scenario, state, checkpoint)
        if unstarted is None and not isinstance(agent_cls, AsynchronousAgent):  # (A3C: its own)
            _check_checkpoint_fits(agent_cls, config, scenario, state, checkpoint)
        if unstarted is not None:
            print(
                f"{run_dir}: no checkpoint yet (stopped before its first): training from "
                "decision 0 with its saved configuration",
                file=sys.stderr,
            )
            truncate_metrics(run_dir / "metrics.jsonl", 0)  # lines of the lost attempt
            resume = None
        elif final_evaluation_pending(state, settings):  # stopped during it: it, and no more
            done = int(state["loop"]["decisions"])
            settings = replace(settings, steps=done)
            print(
                f"{run_dir}: trained {done} decisions; its final evaluation was stopped before "
                "it was done: running it",
                file=sys.stderr,
            )
        else:
            done = int(state["loop"]["decisions"])
            if settings.steps <= done:
                print(
                    f"{run_dir}: already trained {done} decisions; pass --steps above {done} "
                    "to train further"
                )
                return 0
    else:
        settings = TrainSettings(
            scenario=scenario_argument(args.scenario or "highway"),
            agent=args.agent or "dqn",
            steps=args.steps if args.steps is not None else TrainSettings.steps,
            seed=args.seed if args.seed is not None else 0,
            envs=args.envs if args.envs is not None else 1,
            **overrides,
        )
        settings.check()
        # every check, before anything exists
        scenario = _checked_scenario(settings, remote=getattr(args, "ray", None) is not None)
        config_cls, _ = get_agent(settings.agent)
        config = resolve_config(config_cls, settings.agent, scenario.name, args.preset, args.set)
        check_network_memory(config, scenario)  # before torch tries (and the run dir exists)
        run_dir = new_run_dir(args.out, scenario.name, settings.agent, settings.seed)
        resume = None
    print(
        f"training {settings.agent} on {settings.scenario} for {settings.steps} decisions "
        f"(seed {settings.seed}, {settings.envs} env{'s' if settings.envs > 1 else ''}); "
        f"run directory {run_dir}",
        file=sys.stderr,
    )
    try:
        result = train(
            settings,
            config,
            run_dir,
            resume=resume,
            progress=not args.no_progress,
            outputs=recording_outputs(),
            remote=_remote_envs(args, settings.agent),
        )
    except Interrupted as stopped:
        print(_stopped_line(stopped, run_dir), file=sys.stderr)
        return EXIT_INTERRUPTED
    except UserError:  # refused while starting (a worker's one line): leave nothing behind
        if args.resume is None:
            discard_unstarted(run_dir)
        raise
    except OSError as error:
        if error.errno not in (errno.ENOSPC, errno.EDQUOT):
            raise
        raise UserError(  # every write is atomic or a whole line: the run resumes as it was
            f"{error.filename or run_dir}: no space left on device; what the run wrote before "
            f"is whole: free space, then continue with drive-rl train --resume {run_dir}"
        ) from None
    if result.final_eval is not None:
        print(format_table({settings.agent: result.final_eval["metrics"]}))
    print(f"run directory: {run_dir}")
    return 0


def _refuse_moved_scenario(scenario: str, run_dir: Path) -> None:
    """A run keeps its scenario's absolute path: one moved or deleted since is named as the
    run's (before: only "no such scenario file", as if the user had mistyped a --scenario)."""
    for entry in scenario.split(","):
        path = Path(entry)
        if path.is_absolute() and not path.exists():
            raise UserError(
                f"{run_dir / 'config.toml'}: run.scenario: {path} is gone (moved or deleted "
                "since the run began); put it back there to resume the run (drive-rl eval RUN "
                "--scenario ... evaluates its checkpoints elsewhere)"
            )


def _checked_scenario(settings: Any, *, remote: bool) -> Any:
    """The run's scenario, checked (``validate_scenario``). Where the run will put its envs in
    local worker processes (not ``remote``: Ray's), their forkserver starts first, so that it
    imports the simulator (about a second for highway-env) on the other core while this process
    checks the scenario (highway-env's defaults: as long) and imports torch, instead of after
    both; it is the one the run's pools then use (``forkserver.start_workers_early``)."""
    from drive_rl.traffic.checks import validate_scenario
    from drive_rl.traffic.scenario import load_scenario
    from drive_rl.training.forkserver import start_workers_early

    scenario = load_scenario(settings.scenario)  # the file read; a bad one refused here as before
    if not remote:
        start_workers_early(scenario, settings.envs)
    return validate_scenario(scenario)


NETWORK_COPIES = 8
"""Float32 copies of a layer a run holds at most: two networks (DQN's online and target, or a
policy and a value net), each with its gradients and Adam's two moments."""


def check_network_memory(config: Any, scenario: Any) -> None:
    """Each hidden-layer tuple of the agent's config (``hidden``, ``actor_hidden``, ...) as an
    MLP from the observation to the maneuvers: refused in one line, as DQN's replay buffer is,
    when its parameters times ``NETWORK_COPIES`` would not fit in 80 % of the free memory
    (``hidden = [100000, 100000]`` asks torch for 40 GB per copy)."""
    import dataclasses
    import itertools

    import numpy as np

    from drive_rl.agents.dqn import available_memory_bytes
    from drive_rl.env.driving_env import env_spaces

    observation, actions = env_spaces(scenario)
    # out: one per maneuver, or the command's components (a continuous action's Box)
    widths_out = int(np.prod(actions.shape)) if actions.shape else int(actions.n)  # type: ignore[attr-defined]
    widths_in = int(np.prod(observation.shape or (1,)))
    parameters = 0
    named = []
    for field in dataclasses.fields(config):
        value = getattr(config, field.name)
        if field.name.endswith("hidden") and isinstance(value, tuple):
            layers = [widths_in, *(int(h) for h in value), widths_out]
            parameters += sum((a + 1) * b for a, b in itertools.pairwise(layers))
            named.append(f"{field.name} = {list(value)}")
    need = parameters * 4 * NETWORK_COPIES
    available = available_memory_bytes()
    if named and available is not None and need > 0.8 * available:
        raise UserError(
            f"{', '.join(named)}: the networks need about {need / 2**30:.1f} GiB of memory "
            f"({parameters:,} parameters, with gradients and optimizer state), only "
            f"{available / 2**30:.1f} GiB available; choose smaller hidden layers"
        )


def _check_checkpoint_fits(
    agent_cls: type, config: Any, scenario: Any, state: dict[str, Any], checkpoint: Path
) -> None:
    """Before the run directory is touched: the checkpoint's tensors fit the agent its
    configuration builds on this scenario (a UserError naming the first that does not)."""
    from drive_rl.env.driving_env import env_spaces
    from drive_rl.training.checkpoint import check_fits

    agent = agent_cls(*env_spaces(scenario), config, 0)
    check_fits(agent, state["agent_state"], checkpoint)


def _refuse_changed_observation(scenario: Any, state: dict[str, Any], checkpoint: Path) -> None:
    """Before the run directory is touched: one line when the scenario file, edited since the
    run began, observes the road otherwise than the checkpoint records (a tensor shape may still
    fit, but the policy's inputs would mean something else, e.g. another ``max_speed_mps``), or
    decides otherwise (another decision period or action)."""
    from drive_rl.config import decision_mismatch, observation_mismatch
    from drive_rl.training.checkpoint import recorded_decision, recorded_observation

    trained = recorded_observation(state)  # None: a checkpoint older than the record
    differs = (
        None
        if trained is None
        else observation_mismatch(trained, scenario.observation, "the checkpoint")
    )
    decided = recorded_decision(state)
    if differs is None and decided is not None:
        differs = decision_mismatch(
            *decided, scenario.episode.decision_period_s, scenario.action, "the checkpoint"
        )
    if differs is not None:
        raise UserError(
            f"{checkpoint}: {scenario.path}: the scenario changed since the run began: "
            f"{differs}; put the setting back to resume, or train a new run"
        )


def _check_saved_settings(run_dir: Path) -> None:
    """``config.toml``'s [run] values are a file a user may edit, even those a flag replaces on
    this resume: each one in range, or a UserError naming the file and the key."""
    import re

    from drive_rl.training.presets import read_toml
    from drive_rl.training.train import settings_from_checkpoint

    config = run_dir / "config.toml"
    if not config.is_file():
        return  # (a checkpoint file given without its run's config.toml: the checkpoint decides)
    saved = read_toml(config, "run configuration").get("run")
    if not isinstance(saved, dict):
        return  # (check_run_config says what is missing)
    try:
        settings_from_checkpoint({"settings": saved}).check()
    except (UserError, TypeError) as error:
        text = re.sub(r"^--([a-z-]+) ", lambda m: f"run.{m[1].replace('-', '_')} = ", str(error))
        raise UserError(f"{config}: {text}; put back the value the run was trained with") from None


def _remote_envs(args: argparse.Namespace, agent: str) -> Any:
    """``--ray [ADDRESS]``: the run's envs on Ray (joined or started here); None without it."""
    if getattr(args, "ray", None) is None:
        return None
    from drive_rl.agents.base import AsynchronousAgent
    from drive_rl.agents.registry import get_agent
    from drive_rl.training.ray_pool import RayPoolMaker

    if isinstance(get_agent(agent)[1], AsynchronousAgent):
        raise UserError(
            f"--ray: {agent} runs its own actor-learner processes on this machine; "
            "train it without --ray"
        )
    return RayPoolMaker(args.ray)


def _stopped_line(stopped: Any, run_dir: Path) -> str:
    """What a stopped ``train`` or ``quickstart`` says: where it stands and how to go on."""
    again = f"drive-rl train --resume {run_dir}"
    if stopped.checkpoint is None:
        return (
            f"drive-rl: {stopped.signal_name}: stopped while starting, before the first "
            f"decision (nothing new to save); continue with: {again}"
        )
    return (
        f"drive-rl: {stopped.signal_name}: stopped at a clean point; checkpoint "
        f"{stopped.checkpoint}; continue with: {again}"
    )


# --- eval -------------------------------------------------------------------------------------


def quickstart_command(args: argparse.Namespace) -> int:
    from drive_rl.agents.registry import get_agent
    from drive_rl.traffic.scenario import load_scenario
    from drive_rl.training.presets import resolve_config
    from drive_rl.training.rundir import new_run_dir, write_json
    from drive_rl.training.train import Interrupted, TrainSettings, train

    steps = args.steps if args.steps is not None else QUICKSTART_STEPS
    settings = TrainSettings(
        scenario=scenario_argument(args.scenario),
        agent="dqn",
        steps=steps,
        seed=args.seed,
        envs=2,  # two worker envs, staggered: the simulators and the learner overlap
        eval_every=0,
        checkpoint_every=max(steps // 2, 1),
        eval_episodes=QUICKSTART_EVAL_EPISODES,
        record_every=50,
    )
    settings.check()
    scenario = _checked_scenario(settings, remote=False)
    config_cls, _ = get_agent("dqn")
    config = resolve_config(config_cls, "dqn", scenario.name, str(QUICKSTART_PRESET))
    run_dir = new_run_dir(args.out, scenario.name, "dqn", settings.seed)
    print(
        f"quickstart: training DQN on {scenario.name} for {steps} decisions "
        f"(under a minute on 2 cores); run directory {run_dir}",
        file=sys.stderr,
    )
    try:
        result = train(
            settings,
            config,
            run_dir,
            progress=not getattr(args, "no_progress", False),
            outputs=recording_outputs(),
        )
    except Interrupted as stopped:
        print(_stopped_line(stopped, run_dir), file=sys.stderr)
        return EXIT_INTERRUPTED
    assert result.final_eval is not None
    baselines = [Candidate(name, f"baseline {name}", name, None, None) for name in BASELINE_NAMES]
    report = evaluate_policies(
        baselines, settings.scenario, settings.eval_episodes, settings.eval_seed, 1, None
    )
    policies = {
        "dqn": {
            "source": str(run_dir / "checkpoints" / "latest.pt"),
            **{k: result.final_eval[k] for k in ("metrics", "episodes")},
        },
        **report["policies"],
    }
    report["policies"] = policies
    write_json(run_dir / "eval" / "quickstart.json", report)
    print(format_table({label: r["metrics"] for label, r in policies.items()}))
    print(f"\nrun directory:  {run_dir}")
    print(f"results (JSON): {run_dir / 'eval' / 'quickstart.json'}")
    recordings = (
        sorted((run_dir / "episodes").glob("*.rrd")) if (run_dir / "episodes").is_dir() else []
    )
    if recordings:
        print(
            f"recordings:     {run_dir / 'episodes'} ({len(recordings)} .rrd files); "
            f"watch one with: drive-rl replay {run_dir}"
        )
    curve = run_dir / "learning_curve.png"
    if curve.is_file():
        print(f"learning curve: {curve}")
    print(f"evaluate again: drive-rl eval {run_dir} --policy slower --episodes 20")
    if not load_scenario(settings.scenario).safety.intervenes:
        print(
            f"with the safety shield: drive-rl eval {run_dir} --scenario highway-shielded, "
            "or train there: drive-rl train --scenario highway-shielded --agent dqn"
        )
    return 0
