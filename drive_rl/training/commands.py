"""``drive-rl train``, ``drive-rl eval`` and ``drive-rl quickstart``: argparse in, work delegated.

The CLI hands its Namespace here; this module turns flags into settings and prints results. The
work itself is in ``train.py`` (training), ``evaluate.py`` (evaluation) and ``loop.py`` (the loop).
"""

from __future__ import annotations

import argparse
import math
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from drive_rl.errors import UserError

EXIT_INTERRUPTED = 130
QUICKSTART_STEPS = 4_000
"""Decisions the quickstart trains for: about 40 s on 2 cores (training, evaluation, recordings)."""
QUICKSTART_EVAL_EPISODES = 10
QUICKSTART_PRESET = Path(__file__).resolve().parents[1] / "presets" / "dqn-quickstart.toml"
BASELINE_NAMES = ("random", "idle", "slower", "rule")


def _scenario_argument(text: str) -> str:
    """A shipped name stays a name; a path, or the name of one in ./scenarios, becomes an
    absolute path, so a run resumes from anywhere."""
    from drive_rl.traffic.scenario import local_scenario, scenario_paths

    if Path(text).exists():
        return str(Path(text).resolve())
    if text in scenario_paths():
        return text
    local = local_scenario(text)  # ./scenarios/NAME, as `drive-rl scenario new` writes it
    return str(local if local is not None else Path(text).resolve())


# --- train ------------------------------------------------------------------------------------
_TRAIN_OVERRIDES = ("checkpoint_every", "eval_every", "eval_episodes", "record_every")


def train_command(args: argparse.Namespace) -> int:
    from drive_rl.agents.registry import get_agent
    from drive_rl.traffic.scenario import load_scenario
    from drive_rl.training.presets import config_from_dict, resolve_config
    from drive_rl.training.rundir import new_run_dir, truncate_metrics
    from drive_rl.training.train import (
        Interrupted,
        TrainSettings,
        load_run,
        settings_from_checkpoint,
        train,
        unstarted_run,
    )

    overrides = {k: getattr(args, k) for k in _TRAIN_OVERRIDES if getattr(args, k) is not None}
    if args.resume is not None:
        unstarted = unstarted_run(args.resume)
        run_dir, state = unstarted if unstarted is not None else load_run(args.resume)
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
        scenario = load_scenario(settings.scenario)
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
        result = train(settings, config, run_dir, resume=resume, progress=not args.no_progress)
    except Interrupted as stopped:
        print(_stopped_line(stopped, run_dir), file=sys.stderr)
        return EXIT_INTERRUPTED
    if result.final_eval is not None:
        print(format_table({settings.agent: result.final_eval["metrics"]}))
    print(f"run directory: {run_dir}")
    return 0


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
@dataclass
class _Candidate:
    label: str
    source: str
    agent_name: str
    state: dict[str, Any] | None  # a checkpoint, or None for a baseline
    scenario: str | None


def _candidates(args: argparse.Namespace) -> list[_Candidate]:
    from drive_rl.training.checkpoint import load_checkpoint

    found: list[_Candidate] = []
    for target in args.target:
        path = Path(target)
        checkpoint = path / "checkpoints" / "latest.pt" if path.is_dir() else path
        if path.is_dir() and not checkpoint.is_file():
            raise UserError(f"{path}: not a run directory (no checkpoints/latest.pt)")
        state = load_checkpoint(checkpoint)
        name = path.name if path.is_dir() else f"{path.parent.parent.name}/{path.stem}"
        found.append(
            _Candidate(
                f"{state['agent']}:{name}",
                str(checkpoint),
                state["agent"],
                state,
                str(state["scenario"]),
            )
        )
    for policy in args.policy:
        found.append(_Candidate(policy, f"baseline {policy}", policy, None, None))
    if not found:
        raise UserError(
            "nothing to evaluate: give checkpoint files or run directories, "
            "or --policy random|idle|slower|rule"
        )
    labels = [c.label for c in found]
    for c in found:
        if labels.count(c.label) > 1:
            c.label = f"{c.label}#{labels[: found.index(c) + 1].count(c.label)}"
    return found


def _build_policy(candidate: _Candidate, pool_spaces: tuple[Any, Any], seed: int) -> Any:
    from drive_rl.agents.baselines import BASELINES
    from drive_rl.agents.registry import get_agent
    from drive_rl.training.presets import config_from_dict

    observation_space, action_space = pool_spaces
    if candidate.state is None:
        return BASELINES[candidate.agent_name](observation_space, action_space, None, seed)
    config_cls, agent_cls = get_agent(candidate.agent_name)
    config = config_from_dict(config_cls, candidate.state["agent_config"], candidate.source)
    agent = agent_cls(observation_space, action_space, config, seed)
    try:
        agent.load_state_dict(candidate.state["agent_state"])
    except (RuntimeError, KeyError, ValueError) as error:
        first = str(error).strip().splitlines()[0][:160] if str(error).strip() else ""
        raise UserError(
            f"{candidate.source}: does not fit this scenario's observations or this agent ({first})"
        ) from None
    return agent


def _same_scenario(a: str, b: str) -> bool:
    """Whether two scenario arguments (names or paths) name the same scenario file."""
    from drive_rl.traffic.scenario import scenario_file

    try:
        return scenario_file(a).resolve() == scenario_file(b).resolve()
    except UserError:  # one of them no longer exists (a checkpoint from another machine)
        return a == b


def _masked_in_training(scenario_text: str) -> bool:
    """Whether the scenario a checkpoint was trained on had a shield that narrowed the mask."""
    from drive_rl.traffic.scenario import load_scenario

    try:
        safety = load_scenario(scenario_text).safety
    except UserError:  # no longer there (a checkpoint from another machine): nothing to say
        return False
    return safety.intervenes and safety.mask


def _learned_the_shield(state: dict[str, Any] | None) -> bool:
    """Whether a checkpoint's agent learned to keep to its shield (DQN's ``shield_margin``,
    PPO's ``shield_coef``), so that it drives without one as with it."""
    config = (state or {}).get("agent_config") or {}
    return bool(config.get("shield_margin") or config.get("shield_coef"))


def evaluate_policies(
    candidates: list[_Candidate],
    scenario_text: str,
    episodes: int,
    first_seed: int,
    n_envs: int,
    record_dir: Path | None,
    progress: bool = True,
) -> dict[str, Any]:

    from drive_rl.agents.baselines import ego_driver_for
    from drive_rl.env.driving_env import env_spaces
    from drive_rl.traffic.scenario import load_scenario
    from drive_rl.training.evaluate import check_eval_seeds, evaluate_on
    from drive_rl.training.train import _episode_recorder

    check_eval_seeds(first_seed, episodes)
    scenario = load_scenario(scenario_text)
    # the spaces DrivingEnv declares, without starting a simulator in this process
    spaces: tuple[Any, Any] = env_spaces(scenario)
    results: dict[str, Any] = {}
    for candidate in candidates:
        agent = _build_policy(candidate, spaces, first_seed)
        hooks = []
        if record_dir is not None:
            recorder = _episode_recorder(
                record_dir, 1, scenario, prefix=candidate.label.replace(":", "-").replace("/", "-")
            )
            if recorder is None:
                raise UserError(
                    "--record: recordings need drive_rl.viz.EpisodeRecorder, "
                    "which this install lacks"
                )
            hooks.append(recorder)
        t0 = time.perf_counter()
        if progress:
            trained = candidate.scenario
            if trained and _same_scenario(trained, scenario_text):
                trained = None  # evaluated where it was trained: nothing to say
            elsewhere = f" (trained on {trained})" if trained else ""
            print(
                f"evaluating {candidate.label}{elsewhere} on {scenario.name}: "
                f"{episodes} episodes ...",
                file=sys.stderr,
            )
            learned_the_shield = _learned_the_shield(candidate.state)
            if (
                trained
                and _masked_in_training(trained)
                and not scenario.safety.intervenes
                and not learned_the_shield
            ):
                print(
                    f"note: {candidate.label} was trained behind a masking shield, so it never "
                    "learned the maneuvers the shield took away and crashes far more without "
                    "it; to drive without one, train with shield_margin (dqn) or shield_coef "
                    "(ppo) set, or with [safety] mask = false (highway-intervene)",
                    file=sys.stderr,
                )
        try:
            result = evaluate_on(
                agent,
                scenario,
                episodes,
                first_seed=first_seed,
                n_envs=n_envs,
                ego_driver=ego_driver_for(candidate.agent_name)
                if candidate.state is None
                else "policy",
                hooks=hooks,
                name=candidate.label,
            )
        finally:
            for hook in hooks:
                hook.close()
        results[candidate.label] = {
            "source": candidate.source,
            "wall_s": time.perf_counter() - t0,
            **result.as_dict(),
        }
    return {
        "scenario": scenario.name,
        "episodes": episodes,
        "first_seed": first_seed,
        "policies": results,
    }


def eval_command(args: argparse.Namespace) -> int:
    from drive_rl.training.rundir import write_json

    if args.episodes < 1:
        raise UserError(f"--episodes {args.episodes}: must be at least 1")
    if args.envs < 1:
        raise UserError(f"--envs {args.envs}: must be at least 1")
    json_path = Path(args.json) if args.json else None
    if json_path is not None and json_path.exists():
        raise UserError(f"--json {json_path}: already exists; choose another path")
    candidates = _candidates(args)
    scenario = args.scenario or next((c.scenario for c in candidates if c.scenario), "highway")
    report = evaluate_policies(
        candidates,
        scenario,
        args.episodes,
        args.seed,
        args.envs,
        Path(args.record) if args.record else None,
    )
    print(format_table({label: r["metrics"] for label, r in report["policies"].items()}))
    if json_path is None:  # beside the first run directory evaluated, never over a file
        run_dirs = [Path(t) for t in args.target if Path(t).is_dir()]
        if run_dirs:
            stamp = time.strftime("%Y%m%d-%H%M%S")
            json_path = run_dirs[0] / "eval" / f"cli-{stamp}.json"
            suffix = 1
            while json_path.exists():
                suffix += 1
                json_path = run_dirs[0] / "eval" / f"cli-{stamp}-{suffix}.json"
    if json_path is not None:
        write_json(json_path, report)
        print(f"results: {json_path}")
    else:
        print("(pass --json FILE to keep these results)")
    return 0


# --- quickstart -------------------------------------------------------------------------------
def quickstart_command(args: argparse.Namespace) -> int:
    from drive_rl.agents.registry import get_agent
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
        envs=2,  # two worker envs, staggered: 48 s instead of 72 s on 2 cores (37 s since the
        # highway speed-ups)
        eval_every=0,
        checkpoint_every=max(steps // 2, 1),
        eval_episodes=QUICKSTART_EVAL_EPISODES,
        record_every=50,
    )
    settings.check()
    scenario = load_scenario(settings.scenario)
    config_cls, _ = get_agent("dqn")
    config = resolve_config(config_cls, "dqn", scenario.name, str(QUICKSTART_PRESET))
    run_dir = new_run_dir(args.out, scenario.name, "dqn", settings.seed)
    print(
        f"quickstart: training DQN on {scenario.name} for {steps} decisions "
        f"(under a minute on 2 cores); run directory {run_dir}",
        file=sys.stderr,
    )
    try:
        result = train(settings, config, run_dir, progress=not getattr(args, "no_progress", False))
    except Interrupted as stopped:
        print(_stopped_line(stopped, run_dir), file=sys.stderr)
        return EXIT_INTERRUPTED
    assert result.final_eval is not None
    baselines = [_Candidate(name, f"baseline {name}", name, None, None) for name in BASELINE_NAMES]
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


# --- the table --------------------------------------------------------------------------------


_MISSING = {"mean": math.nan, "std": math.nan}  # a metric an older report does not have: "n/a"


def _cell(stats: dict[str, float], fmt: str) -> str:
    mean, std = stats["mean"], stats["std"]
    if mean is None or (isinstance(mean, float) and math.isnan(mean)):
        return "n/a"
    if "%" in fmt:
        return fmt.format(mean)
    return f"{fmt.format(mean)} ± {fmt.format(std)}"


def format_table(metrics_by_policy: dict[str, dict[str, dict[str, float]]]) -> str:
    """Policies side by side: one column each, one row per metric (mean ± std)."""
    from drive_rl.env.metrics import OPTIONAL_ROWS, TABLE_ROWS

    labels = list(metrics_by_policy)
    # Optional rows (the shield's, rare outcomes) only where some policy has them (older reports
    # lack the keys).
    rows = [
        (key, title, fmt)
        for key, title, fmt in TABLE_ROWS
        if key not in OPTIONAL_ROWS
        or any(m.get(key, {}).get("mean", 0.0) for m in metrics_by_policy.values())
    ]
    first = max(len(title) for _, title, _ in rows)
    columns = [
        [_cell(metrics_by_policy[label].get(key, _MISSING), fmt) for key, _, fmt in rows]
        for label in labels
    ]
    widths = [
        max(len(label), *(len(c) for c in column))
        for label, column in zip(labels, columns, strict=True)
    ]
    episodes = {int(m["episodes"]["mean"]) for m in metrics_by_policy.values() if "episodes" in m}
    header = (
        "metric".ljust(first)
        + "  "
        + "  ".join(label.rjust(w) for label, w in zip(labels, widths, strict=True))
    )
    lines = [header, "-" * len(header)]
    for row, (_, title, _) in enumerate(rows):
        lines.append(
            title.ljust(first)
            + "  "
            + "  ".join(column[row].rjust(w) for column, w in zip(columns, widths, strict=True))
        )
    if episodes:
        counts = ", ".join(str(e) for e in sorted(episodes))
        lines.append(f"({counts} episode{'' if episodes == {1} else 's'} per policy)")
    return "\n".join(lines)
