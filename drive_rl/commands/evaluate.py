"""``drive-rl eval``: checkpoints and baselines evaluated side by side on held-out seeds.

The command layer: it builds each policy, gives the one evaluation loop (``training/evaluate``)
the recorders the user asked for (``viz``), and prints the table.
"""

from __future__ import annotations

import argparse
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from drive_rl.agents.registry import BASELINE_NAMES
from drive_rl.commands.recording import episode_recorder
from drive_rl.commands.table import format_interval_table, format_table
from drive_rl.config import SafetyConfig, with_safety
from drive_rl.errors import UserError


@dataclass
class Candidate:
    label: str
    source: str
    agent_name: str
    state: dict[str, Any] | None  # a checkpoint, or None for a baseline
    scenario: str | None


def find_candidates(targets: list[str], policies: list[str]) -> list[Candidate]:
    """The policies to evaluate: checkpoint files or run directories, then baselines by name."""
    from drive_rl.training.rundir import NOT_FOR_EVAL, run_checkpoint

    found: list[Candidate] = []
    for target in targets:
        path = Path(target)
        # a run directory's newest complete checkpoint, its config.toml checked against it
        _, checkpoint, state = run_checkpoint(path, may_differ=NOT_FOR_EVAL)
        name = path.name if path.is_dir() else f"{path.parent.parent.name}/{path.stem}"
        found.append(
            Candidate(
                f"{state['agent']}:{name}",
                str(checkpoint),
                state["agent"],
                state,
                str(state["scenario"]),
            )
        )
    for policy in policies:
        found.append(Candidate(policy, f"baseline {policy}", policy, None, None))
    if not found:
        raise UserError(
            "nothing to evaluate: give checkpoint files or run directories, "
            f"or --policy {'|'.join(BASELINE_NAMES)}"
        )
    labels = [c.label for c in found]
    for c in found:
        if labels.count(c.label) > 1:
            c.label = f"{c.label}#{labels[: found.index(c) + 1].count(c.label)}"
    return found


def build_policy(candidate: Candidate, pool_spaces: tuple[Any, Any], seed: int) -> Any:
    from drive_rl.agents.registry import get_agent, get_baseline
    from drive_rl.training.checkpoint import check_fits
    from drive_rl.training.presets import config_from_dict

    observation_space, action_space = pool_spaces
    if candidate.state is None:
        return get_baseline(candidate.agent_name)(observation_space, action_space, None, seed)
    config_cls, agent_cls = get_agent(candidate.agent_name)
    config = config_from_dict(config_cls, candidate.state["agent_config"], candidate.source)
    agent = agent_cls(observation_space, action_space, config, seed)
    check_fits(agent, candidate.state["agent_state"], candidate.source)  # names the tensor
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
    """Whether the scenario a checkpoint was trained on had a shield that narrowed the mask
    (to the end: a teacher that fades out, ``teacher_fade``, did not)."""
    from drive_rl.traffic.scenario import load_scenario

    try:
        safety = load_scenario(scenario_text).safety
    except UserError:  # no longer there (a checkpoint from another machine): nothing to say
        return False
    return safety.intervenes and safety.mask and not safety.fades


def refuse_other_observation(candidate: Candidate, scenario: Any) -> None:
    """Refuse, in one line naming the key, a checkpoint whose training scenario observed the
    road otherwise than ``scenario`` does (normalisation, slots, road fields: its inputs would
    mean something else), or decided otherwise (the decision period, the action: its outputs
    would). The checkpoint's own record of its settings is judged; an older checkpoint without
    one by its training scenario, if that is still found."""
    from drive_rl.config import decision_mismatch, observation_mismatch
    from drive_rl.traffic.scenario import load_scenario
    from drive_rl.training.checkpoint import recorded_decision, recorded_observation

    if candidate.state is None:
        return
    trained, decided = recorded_observation(candidate.state), recorded_decision(candidate.state)
    where = candidate.scenario or candidate.source
    if (trained is None or decided is None) and candidate.scenario:
        try:
            loaded = load_scenario(candidate.scenario)
        except UserError:  # no longer there (a checkpoint from another machine): nothing to say
            loaded = None
        if loaded is not None:
            if trained is None:
                trained, where = loaded.observation, loaded.name
            if decided is None:
                decided = (loaded.episode.decision_period_s, loaded.action)
    differs = trained and observation_mismatch(trained, scenario.observation, where)
    if differs is not None:
        raise UserError(
            f"{candidate.source}: trained with another observation than {scenario.name}'s: "
            f"{differs} (the policy's inputs would mean something else)"
        )
    if decided is not None:
        period_s, action = decided
        differs = decision_mismatch(
            period_s, action, scenario.episode.decision_period_s, scenario.action, where
        )
        if differs is not None:
            raise UserError(
                f"{candidate.source}: trained to decide otherwise than {scenario.name} asks: "
                f"{differs} (the policy's decisions would mean something else)"
            )


def _learned_the_shield(state: dict[str, Any] | None) -> bool:
    """Whether a checkpoint's agent learned to keep to its shield (DQN's ``shield_margin``,
    PPO's ``shield_coef``), so that it drives without one as with it."""
    config = (state or {}).get("agent_config") or {}
    return bool(config.get("shield_margin") or config.get("shield_coef"))


def evaluate_policies(
    candidates: list[Candidate],
    scenario_text: str,
    episodes: int,
    first_seed: int,
    n_envs: int,
    record_dir: Path | None,
    progress: bool = True,
    shield: str | None = None,
) -> dict[str, Any]:
    """``shield``: "off" evaluates without the scenario's shield, "on" with it (its settings,
    or the defaults where it has none); None: as the scenario says."""

    from drive_rl.agents.registry import ego_driver_for
    from drive_rl.env.driving_env import env_spaces
    from drive_rl.traffic.checks import validate_scenario
    from drive_rl.training.evaluate import check_eval_seeds, evaluate_on

    check_eval_seeds(first_seed, episodes)
    scenario = validate_scenario(scenario_text)  # every check, before a worker exists
    if shield is not None:
        scenario = with_safety(scenario, shield=shield == "on")  # a mix's members too
    # the spaces DrivingEnv declares, without starting a simulator in this process
    spaces: tuple[Any, Any] = env_spaces(scenario)
    for candidate in candidates:
        refuse_other_observation(candidate, scenario)
    results: dict[str, Any] = {}
    for candidate in candidates:
        agent = build_policy(candidate, spaces, first_seed)
        hooks = []
        if record_dir is not None:
            prefix = candidate.label.replace(":", "-").replace("/", "-")
            hooks.append(episode_recorder(record_dir, 1, scenario.name, prefix))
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
        "shield": _shield_state(scenario.safety),
        "episodes": episodes,
        "first_seed": first_seed,
        "policies": results,
    }


def _shield_state(safety: SafetyConfig) -> str:
    if not safety.shield:
        return "off"
    return "on" if safety.intervenes else "judging only"


def over_seeds(candidates: list[Candidate], report: dict[str, Any]) -> dict[str, Any]:
    """Checkpoints of one setting (agent, scenario, hyperparameters, decisions trained) but
    different seeds, two or more: each metric's mean over seeds, its 95 % bootstrap interval
    with episodes resampled within seeds, and the per-seed values (``env/intervals.py``)."""
    import json

    from drive_rl.env.intervals import metric_intervals
    from drive_rl.env.metrics import METRIC_KEYS

    groups: dict[str, list[Candidate]] = {}
    for c in candidates:
        if c.state is not None:
            setting = [c.state["agent"], c.scenario, c.state["agent_config"]]
            setting.append(c.state.get("loop", {}).get("decisions"))
            groups.setdefault(json.dumps(setting, sort_keys=True, default=str), []).append(c)
    settings: dict[str, Any] = {}
    for group in groups.values():
        by_seed = {c.state["settings"]["seed"]: c for c in reversed(group) if c.state}
        members = [c for c in group if by_seed.get((c.state or {})["settings"]["seed"]) is c]
        if len(members) < 2:  # one seed (the same run given twice counts once)
            continue
        name = f"{members[0].agent_name} ({len(members)} seeds)"
        name += f"#{sum(n.startswith(name) for n in settings) + 1}" if name in settings else ""
        episodes = [report["policies"][c.label]["episodes"] for c in members]
        settings[name] = {
            "members": [c.label for c in members],
            "seeds": [(c.state or {})["settings"]["seed"] for c in members],
            "metrics": metric_intervals(episodes, METRIC_KEYS),
        }
    return settings


def eval_command(args: argparse.Namespace) -> int:
    from drive_rl.training.rundir import check_writable, write_json

    if args.episodes < 1:
        raise UserError(f"--episodes {args.episodes}: must be at least 1")
    if args.envs < 1:
        raise UserError(f"--envs {args.envs}: must be at least 1")
    json_path = Path(args.json) if args.json else None
    if json_path is not None and json_path.exists():
        raise UserError(f"--json {json_path}: already exists; choose another path")
    run_dirs = [Path(t) for t in args.target if Path(t).is_dir()]
    if json_path is None and run_dirs:  # the default place of the results, before the work
        check_writable(run_dirs[0] / "eval", "eval results (or give --json FILE)")
    candidates = find_candidates(args.target, args.policy)
    scenario = args.scenario or next((c.scenario for c in candidates if c.scenario), "highway")
    report = evaluate_policies(
        candidates,
        scenario,
        args.episodes,
        args.seed,
        args.envs,
        Path(args.record) if args.record else None,
        shield=getattr(args, "shield", None),
    )
    report["settings"] = over_seeds(candidates, report)
    if json_path is None and run_dirs:  # beside the first run directory, never over a file
        stamp = time.strftime("%Y%m%d-%H%M%S")
        json_path = run_dirs[0] / "eval" / f"cli-{stamp}.json"
        suffix = 1
        while json_path.exists():
            suffix += 1
            json_path = run_dirs[0] / "eval" / f"cli-{stamp}-{suffix}.json"
    if json_path is not None:  # before the tables: an output cut short (`| head`) loses nothing
        write_json(json_path, report)
    print(format_table({label: r["metrics"] for label, r in report["policies"].items()}))
    print(f"(shield {report['shield']}, on {report['scenario']})")
    if report["settings"]:
        print(
            "\n" + format_interval_table({k: v["metrics"] for k, v in report["settings"].items()})
        )
    if json_path is not None:
        print(f"results: {json_path}")
    else:
        print("(pass --json FILE to keep these results)")
    return 0
