"""``drive-rl train`` and ``drive-rl quickstart``: flags in, settings and recorders to the
training layer, results printed.

The work itself is in ``training/train.py`` (training), ``training/evaluate.py`` (evaluation)
and ``training/loop.py`` (the loop); what a run records (``viz``) is plugged in here.
"""

from __future__ import annotations

import argparse
import errno
import sys
from pathlib import Path
from typing import Any

from drive_rl.agents.registry import BASELINE_NAMES
from drive_rl.commands.evaluate import Candidate, evaluate_policies
from drive_rl.commands.recording import recording_outputs
from drive_rl.commands.table import format_table
from drive_rl.errors import UserError

EXIT_INTERRUPTED = 130
QUICKSTART_STEPS = 4_000
"""Decisions the quickstart trains for: about 40 s on 2 cores (training, evaluation, recordings)."""
QUICKSTART_EVAL_EPISODES = 10
QUICKSTART_PRESET = Path(__file__).resolve().parents[1] / "presets" / "dqn-quickstart.toml"


def _scenario_argument(text: str) -> str:
    """A shipped name stays a name; a path, or the name of one in ./scenarios, becomes an
    absolute path, so a run resumes from anywhere."""
    from drive_rl.traffic.scenario import local_scenario, scenario_paths

    if Path(text).exists():
        return str(Path(text).resolve())
    if "," in text:  # a mix of scenarios: each entry as one
        return ",".join(_scenario_argument(entry.strip()) for entry in text.split(","))
    if text in scenario_paths():
        return text
    local = local_scenario(text)  # ./scenarios/NAME, as `drive-rl scenario new` writes it
    return str(local if local is not None else Path(text).resolve())


# --- train ------------------------------------------------------------------------------------
_TRAIN_OVERRIDES = ("checkpoint_every", "eval_every", "eval_episodes", "record_every")


def train_command(args: argparse.Namespace) -> int:
    from drive_rl.agents.registry import get_agent
    from drive_rl.traffic.checks import validate_scenario
    from drive_rl.training.checkpoint import remove_stale_temp_files
    from drive_rl.training.presets import config_from_dict, resolve_config
    from drive_rl.training.rundir import (
        RESUME_FLAGS,
        discard_unstarted,
        new_run_dir,
        run_checkpoint,
        truncate_metrics,
    )
    from drive_rl.training.train import (
        Interrupted,
        TrainSettings,
        settings_from_checkpoint,
        train,
        unstarted_run,
    )

    overrides = {k: getattr(args, k) for k in _TRAIN_OVERRIDES if getattr(args, k) is not None}
    if args.resume is not None:
        unstarted = unstarted_run(args.resume)
        if unstarted is not None:
            run_dir, state = unstarted
        else:  # the newest complete checkpoint; config.toml may differ only where a flag is given
            flagged = [k for k in RESUME_FLAGS if getattr(args, k) is not None]
            run_dir, _, state = run_checkpoint(args.resume, may_differ=flagged)
            remove_stale_temp_files(run_dir / "checkpoints")
        saved = state["settings"]
        for key in ("scenario", "agent", "seed", "envs"):
            given = getattr(args, key)
            if key == "scenario" and given is not None:
                given = _scenario_argument(given)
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
        validate_scenario(settings.scenario)  # it may have changed since the run began
        config_cls, _ = get_agent(settings.agent)
        config = config_from_dict(config_cls, state["agent_config"], str(args.resume))
        resume: dict[str, Any] | None = state
        if unstarted is not None:
            print(
                f"{run_dir}: no checkpoint yet (stopped before its first): training from "
                "decision 0 with its saved configuration",
                file=sys.stderr,
            )
            truncate_metrics(run_dir / "metrics.jsonl", 0)  # lines of the lost attempt
            resume = None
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
            scenario=_scenario_argument(args.scenario or "highway"),
            agent=args.agent or "dqn",
            steps=args.steps if args.steps is not None else TrainSettings.steps,
            seed=args.seed if args.seed is not None else 0,
            envs=args.envs if args.envs is not None else 1,
            **overrides,
        )
        settings.check()
        scenario = validate_scenario(settings.scenario)  # every check, before anything exists
        config_cls, _ = get_agent(settings.agent)
        config = resolve_config(config_cls, settings.agent, scenario.name, args.preset, args.set)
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


def _remote_envs(args: argparse.Namespace, agent: str) -> Any:
    """``--ray [ADDRESS]``: the run's envs on Ray (joined or started here); None without it."""
    if getattr(args, "ray", None) is None:
        return None
    from drive_rl.agents.base import AsynchronousAgent
    from drive_rl.agents.registry import get_agent
    from drive_rl.training.ray_pool import RayEnvs

    if isinstance(get_agent(agent)[1], AsynchronousAgent):
        raise UserError(
            f"--ray: {agent} runs its own actor-learner processes on this machine; "
            "train it without --ray"
        )
    return RayEnvs(args.ray)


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
    from drive_rl.traffic.checks import validate_scenario
    from drive_rl.traffic.scenario import load_scenario
    from drive_rl.training.presets import resolve_config
    from drive_rl.training.rundir import new_run_dir, write_json
    from drive_rl.training.train import Interrupted, TrainSettings, train

    steps = args.steps if args.steps is not None else QUICKSTART_STEPS
    settings = TrainSettings(
        scenario=_scenario_argument(args.scenario),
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
    scenario = validate_scenario(settings.scenario)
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
