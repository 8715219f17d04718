"""``drive-rl benchmark [NAME]``: a named, pinned suite trained, evaluated and tabulated.

The suites live in ``drive_rl/benchmarks.toml`` (agents x one scenario x seeds x a budget, and
the rule-based baselines). Each drive-rl training run is an ordinary run directory made by the
train command's own code (:func:`commands.train.train_command`), so an interrupted suite
resumes where it stopped: finished runs are kept, a started one continues from its checkpoint.
Stable-Baselines3's DQN / PPO (``sb3-dqn``, ``sb3-ppo``) train on the same env with the
highway-env documentation's settings where SB3 is installed (SB3 cannot continue a run exactly:
an SB3 run that was interrupted, or whose budget changed, trains again from scratch). Every
policy is evaluated by the one evaluation loop on the same held-out seeds; each evaluation is
kept beside its run, so a rerun only evaluates what is new.

Written to the output folder (default ``benchmarks/NAME``): ``results.md`` (the tables docs/
and README show), ``results.json`` (per setting: the mean over seeds, its 95 % bootstrap
interval with episodes resampled within seeds, and the per-seed values; then every episode),
``learning_curves.png`` (every setting's training curves, mean over seeds with a min-max band)
and ``scores.png`` (score and collision rate with their intervals).
"""

from __future__ import annotations

import argparse
import contextlib
import importlib.util
import json
import math
import os
import sys
import time
import tomllib
from dataclasses import dataclass, field, fields, replace
from pathlib import Path
from typing import Any

from drive_rl.errors import UserError
from drive_rl.limits import EXIT_INTERRUPTED

BENCHMARKS = Path(__file__).resolve().parents[1] / "benchmarks.toml"
PRESETS = Path(__file__).resolve().parents[1] / "presets"
SB3_AGENTS = ("sb3-dqn", "sb3-ppo")
EVAL_ENVS = 2  # evaluation envs (--envs): the two cores of the reference machine

# The small table (README's): (metric key, column title, format)
SUMMARY_COLUMNS = (
    ("score", "driving score", "{:.2f}"),
    ("collision", "collision rate", "{:.0%}"),
    ("mean_speed_mps", "mean speed [m/s]", "{:.1f}"),
    ("return", "return", "{:.1f}"),
)


@dataclass(frozen=True)
class AgentEntry:
    """One agent of a suite, trained once per seed."""

    agent: str
    """A drive-rl agent name, or ``sb3-dqn`` / ``sb3-ppo``."""
    steps: int
    """Decisions to train for."""
    envs: int = 1
    """Parallel envs while training (drive-rl agents)."""
    preset: str | None = None
    """A shipped preset's name (``drive_rl/presets/NAME.toml``) layered on the defaults."""
    set: tuple[str, ...] = ()
    """``key=value`` hyperparameter overrides, as ``drive-rl train --set``."""

    @property
    def is_sb3(self) -> bool:
        return self.agent in SB3_AGENTS


@dataclass(frozen=True)
class Suite:
    """A named benchmark: agents x one scenario x seeds, evaluated beside the baselines."""

    name: str
    description: str
    scenario: str
    seeds: tuple[int, ...]
    eval_episodes: int
    eval_seed: int
    baselines: tuple[str, ...] = ()
    agents: tuple[AgentEntry, ...] = field(default_factory=tuple)
    eval_scenarios: tuple[str, ...] = ()
    """Where the policies are judged (default: the training scenario); a generated family is
    judged on its held-out maps (evaluation seeds never draw a training map)."""
    eval_shield: str | None = None
    """"off": the trained policies are evaluated without the scenario's shield ("on": with
    it); unset: as the scenario says. Baselines are always evaluated as the scenario says (so
    ``random`` there is random maneuvers behind the shield)."""

    @property
    def targets(self) -> tuple[str, ...]:
        return self.eval_scenarios or (self.scenario,)


_SUITE_KEYS = {
    "description",
    "scenario",
    "seeds",
    "eval_episodes",
    "eval_seed",
    "baselines",
    "eval_scenarios",
    "eval_shield",
}
_AGENT_KEYS = {"agent", "steps", "envs", "preset", "set"}


def _typed(value: Any, kind: type, where: str) -> Any:
    if not isinstance(value, kind) or (kind is int and isinstance(value, bool)):
        raise UserError(f"{where}: must be {kind.__name__}, got {value!r}")
    return value


def load_suites(path: Path | None = None) -> dict[str, Suite]:
    """Every suite of a benchmarks file (default: the shipped one); an unknown or mistyped key
    names the file and the key."""
    path = path or BENCHMARKS
    from drive_rl.agents.registry import AGENT_NAMES, BASELINE_NAMES

    try:
        data = tomllib.loads(path.read_text(encoding="utf-8"))
    except (OSError, tomllib.TOMLDecodeError) as error:
        raise UserError(f"{path}: {error}") from None
    suites = {}
    for name, table in data.items():
        where = f"{path}: [{name}]"
        if not isinstance(table, dict):
            raise UserError(f"{where}: must be a table")
        unknown = set(table) - _SUITE_KEYS - {"agents"}
        if unknown:
            raise UserError(f"{where}: unknown key {sorted(unknown)[0]!r}")
        missing = {"scenario", "seeds", "eval_episodes", "eval_seed"} - set(table)
        if missing:
            raise UserError(f"{where}: missing key {sorted(missing)[0]!r}")
        agents = []
        for i, entry in enumerate(_typed(table.get("agents", []), list, f"{where} agents")):
            at = f"{path}: [[{name}.agents]] #{i + 1}"
            unknown = set(_typed(entry, dict, at)) - _AGENT_KEYS
            if unknown:
                raise UserError(f"{at}: unknown key {sorted(unknown)[0]!r}")
            agent = _typed(entry.get("agent"), str, f"{at} agent")
            if agent not in AGENT_NAMES and agent not in SB3_AGENTS:
                known = ", ".join((*AGENT_NAMES, *SB3_AGENTS))
                raise UserError(f"{at} agent: unknown agent {agent!r} (known: {known})")
            preset = entry.get("preset")
            if preset is not None and not (PRESETS / f"{_typed(preset, str, at)}.toml").is_file():
                raise UserError(f"{at} preset: no shipped preset {preset!r}")
            agents.append(
                AgentEntry(
                    agent=agent,
                    steps=_typed(entry.get("steps"), int, f"{at} steps"),
                    envs=_typed(entry.get("envs", 1), int, f"{at} envs"),
                    preset=preset,
                    set=tuple(_typed(s, str, f"{at} set") for s in entry.get("set", [])),
                )
            )
        baselines = tuple(_typed(b, str, f"{where} baselines") for b in table.get("baselines", []))
        for baseline in baselines:
            if baseline not in BASELINE_NAMES:
                raise UserError(f"{where} baselines: unknown baseline {baseline!r}")
        targets = _typed(table.get("eval_scenarios", []), list, f"{where} eval_scenarios")
        shield = table.get("eval_shield")
        if shield is not None and shield not in ("on", "off"):
            raise UserError(f"{where} eval_shield: {shield!r} is not one of on, off")
        suites[name] = Suite(
            name=name,
            description=str(table.get("description", "")),
            scenario=_typed(table["scenario"], str, f"{where} scenario"),
            seeds=tuple(_typed(s, int, f"{where} seeds") for s in table["seeds"]),
            eval_episodes=_typed(table["eval_episodes"], int, f"{where} eval_episodes"),
            eval_seed=_typed(table["eval_seed"], int, f"{where} eval_seed"),
            baselines=baselines,
            agents=tuple(agents),
            eval_scenarios=tuple(_typed(t, str, f"{where} eval_scenarios") for t in targets),
            eval_shield=shield,
        )
    return suites


def sb3_installed() -> bool:
    return importlib.util.find_spec("stable_baselines3") is not None


# --- training ----------------------------------------------------------------------------------
def _train_drive_rl(
    entry: AgentEntry, seed: int, run_dir: Path, scenario: str, ray: str | None = None
) -> int:
    """One run through ``drive-rl train``'s own code: fresh, or resumed where it stopped."""
    from drive_rl.commands.train import train_command
    from drive_rl.training.checkpoint import default_checkpoint_every

    started = run_dir.is_dir() and any(run_dir.iterdir())
    if started:
        _check_suites_run(entry, seed, run_dir, scenario)
    args = argparse.Namespace(
        scenario=None if started else scenario,
        agent=None if started else entry.agent,
        steps=entry.steps,
        seed=None if started else seed,
        envs=None if started else entry.envs,
        out=None if started else str(run_dir),
        resume=str(run_dir) if started else None,
        preset=None if started or entry.preset is None else str(PRESETS / f"{entry.preset}.toml"),
        set=[] if started else list(entry.set),
        checkpoint_every=None if started else default_checkpoint_every(entry.steps),
        eval_every=None if started else 0,
        eval_episodes=None if started else 0,
        record_every=None if started else 0,
        no_progress=True,
        ray=ray,  # where the envs run (not a pinned setting: the same results either way)
    )
    with contextlib.redirect_stdout(sys.stderr):  # its table and lines: progress, not results
        return train_command(args)


def _check_suites_run(entry: AgentEntry, seed: int, run_dir: Path, scenario: str) -> None:
    """A run already in a suite's run folder is the suite's: trained on its scenario with its
    agent, seed, envs and hyperparameters, for no more than its budget; else a UserError
    (before: another suite's run in the same --out, or one trained further, was resumed or kept
    as it was and reported under this suite's budget and preset)."""
    from drive_rl.agents.registry import get_agent
    from drive_rl.commands.train import scenario_argument
    from drive_rl.traffic.scenario import load_scenario
    from drive_rl.training.presets import config_from_dict, read_toml, resolve_config
    from drive_rl.training.rundir import metrics_records, refuse_another_run

    config = run_dir / "config.toml"
    if not config.is_file():
        raise UserError(f"{run_dir}: not a run directory of this suite (no config.toml)")
    tables = read_toml(config, "run configuration")
    saved = tables.get("run") or {}
    preset = None if entry.preset is None else str(PRESETS / f"{entry.preset}.toml")
    config_cls, _ = get_agent(entry.agent)
    name = load_scenario(scenario).name  # the presets' <agent>-<scenario name>.toml, as train
    wanted = resolve_config(config_cls, entry.agent, name, preset, list(entry.set))
    differs = [
        (key, saved.get(key), value)
        for key, value in (
            ("scenario", scenario_argument(scenario)),
            ("agent", entry.agent),
            ("seed", seed),
            ("envs", entry.envs),
        )
    ]
    if saved.get("agent") == entry.agent:  # its hyperparameters, defaults filled in as train does
        held = config_from_dict(config_cls, tables.get("agent") or {}, str(config))
        differs += [(f.name, getattr(held, f.name), getattr(wanted, f.name)) for f in fields(held)]
    refuse_another_run(run_dir, differs, "the suite's run", "benchmark")
    done = max(metrics_records(run_dir / "metrics.jsonl"), default=0)
    if done > entry.steps:
        raise UserError(
            f"{run_dir}: trained {done} decisions, beyond the suite's {entry.steps}; give the "
            "benchmark another --out"
        )


def _episode_logged(env: Any, path: Path, decision_period_s: float) -> Any:
    """``env`` writing each finished episode's metrics to ``metrics.jsonl`` as drive-rl's runs
    do (``kind = "episode"``), so an SB3 run draws the same learning curves; ``.sink`` is the
    file (close it at the end)."""
    import gymnasium as gym

    from drive_rl.env.metrics import EpisodeMetrics
    from drive_rl.training.rundir import JsonlSink

    class EpisodeLog(gym.Wrapper):
        def __init__(self) -> None:
            super().__init__(env)
            path.unlink(missing_ok=True)  # an SB3 run that stopped starts over
            self.sink = JsonlSink(path)
            self.decisions = self.episodes = 0
            self.metrics = EpisodeMetrics(decision_period_s)

        def reset(self, **kwargs: Any) -> Any:
            self.metrics = EpisodeMetrics(decision_period_s)
            return self.env.reset(**kwargs)

        def step(self, action: Any) -> Any:
            obs, reward, terminated, truncated, info = self.env.step(action)
            self.decisions += 1
            self.metrics.add(float(reward), info, terminated=terminated, truncated=truncated)
            if terminated or truncated:
                summary = self.metrics.summary()
                self.sink.write("episode", self.decisions, {"episode": self.episodes, **summary})
                self.episodes += 1
            return obs, reward, terminated, truncated, info

    return EpisodeLog()


def _train_sb3(entry: AgentEntry, seed: int, run_dir: Path, scenario_name: str) -> None:
    """SB3's DQN / PPO with the highway-env documentation's settings; ``model.zip`` at the end."""
    import torch
    from stable_baselines3 import DQN, PPO
    from stable_baselines3.common.logger import Logger

    from drive_rl.env.driving_env import DrivingEnv
    from drive_rl.traffic.scenario import load_scenario

    model_path, budget = run_dir / "model.zip", run_dir / "sb3.json"
    trained = json.loads(budget.read_text())["steps"] if budget.is_file() else None
    if model_path.is_file() and trained == entry.steps:
        return
    for stale in run_dir.glob("eval/*.json") if run_dir.is_dir() else ():
        stale.unlink()  # another budget: its evaluations are of another model
    torch.set_num_threads(1)
    run_dir.mkdir(parents=True, exist_ok=True)
    scenario = load_scenario(scenario_name)
    env = _episode_logged(
        DrivingEnv(scenario), run_dir / "metrics.jsonl", scenario.episode.decision_period_s
    )
    common: dict[str, Any] = {"verbose": 0, "seed": seed, "device": "cpu"}
    if entry.agent == "sb3-dqn":
        from drive_rl.agents.peers import sb3_dqn_kwargs

        model: Any = DQN("MlpPolicy", env, **sb3_dqn_kwargs(), **common)
    else:
        from drive_rl.agents.peers import highway_env_docs_ppo_kwargs

        # highway-env's documented PPO on one env (a rollout of 768 decisions), as before
        model = PPO("MlpPolicy", env, **highway_env_docs_ppo_kwargs(1), **common)
    model.set_logger(Logger(folder=None, output_formats=[]))  # no SB3-* folder left in /tmp
    model.learn(total_timesteps=entry.steps)
    env.sink.close()
    env.close()
    partial = run_dir / "model.partial.zip"
    model.save(partial)
    os.replace(partial, model_path)
    budget.write_text(json.dumps({"agent": entry.agent, "steps": entry.steps, "seed": seed}))


class _SB3Policy:
    """An SB3 model as a drive-rl agent, so the one evaluation loop drives it."""

    def __init__(self, model: Any, name: str) -> None:
        self.model, self.name = model, name

    def act(self, obs: Any, mask: Any, *, explore: bool) -> Any:
        import numpy as np

        from drive_rl.agents.base import ActOutput

        actions, _ = self.model.predict(obs, deterministic=True)
        return ActOutput(actions=np.asarray(actions, np.int64).reshape(-1))

    def observe(self, transition: Any) -> dict[str, float]:
        return {}

    def state_dict(self) -> dict[str, Any]:
        return {}

    def load_state_dict(self, state: dict[str, Any]) -> None:
        pass


# --- evaluation --------------------------------------------------------------------------------
def _cached(path: Path, evaluate: Any) -> list[dict[str, Any]]:
    """The episodes of an evaluation kept at ``path``, or evaluated now and kept there."""
    from drive_rl.training.rundir import write_json

    if path.is_file():
        return list(json.loads(path.read_text(encoding="utf-8"))["episodes"])
    episodes = evaluate()
    partial = path.with_suffix(".partial")
    write_json(partial, {"episodes": episodes})
    os.replace(partial, path)
    return episodes


def _evaluation_key(suite: Suite, target: str, shield: str | None) -> str:
    """The file name an evaluation is kept under: scenario, seeds, episodes (and the shield)."""
    key = f"{target.replace('/', '_')}-s{suite.eval_seed}-n{suite.eval_episodes}"
    return key if shield is None else f"{key}-shield-{shield}"


def _evaluate_run(
    entry: AgentEntry, run_dir: Path, suite: Suite, envs: int, target: str | None = None
) -> list[dict[str, Any]]:
    target = target or suite.scenario
    key = f"benchmark-{_evaluation_key(suite, target, suite.eval_shield)}"

    def evaluate() -> list[dict[str, Any]]:
        if entry.is_sb3:
            from stable_baselines3 import DQN, PPO

            from drive_rl.config import with_safety
            from drive_rl.traffic.scenario import load_scenario
            from drive_rl.training.evaluate import evaluate_on

            cls: Any = DQN if entry.agent == "sb3-dqn" else PPO
            model = cls.load(run_dir / "model.zip", device="cpu")
            agent: Any = _SB3Policy(model, entry.agent)
            scenario = load_scenario(target)
            if suite.eval_shield is not None:
                scenario = with_safety(scenario, shield=suite.eval_shield == "on")
            result = evaluate_on(
                agent,
                scenario,
                suite.eval_episodes,
                first_seed=suite.eval_seed,
                n_envs=envs,
                name=entry.agent,
            )
            return result.episodes
        from drive_rl.commands.evaluate import evaluate_policies, find_candidates

        candidates = find_candidates([str(run_dir)], [])
        report = evaluate_policies(
            candidates,
            target,
            suite.eval_episodes,
            suite.eval_seed,
            envs,
            None,
            progress=False,
            shield=suite.eval_shield,
        )
        return list(report["policies"][candidates[0].label]["episodes"])

    return _cached(run_dir / "eval" / f"{key}.json", evaluate)


def _evaluate_baseline(
    name: str, out: Path, suite: Suite, envs: int, target: str | None = None
) -> list[dict[str, Any]]:
    from drive_rl.commands.evaluate import Candidate, evaluate_policies

    target = target or suite.scenario

    def evaluate() -> list[dict[str, Any]]:
        candidate = Candidate(name, f"baseline {name}", name, None, None)
        report = evaluate_policies(
            [candidate],
            target,
            suite.eval_episodes,
            suite.eval_seed,
            envs,
            None,
            progress=False,
        )
        return list(report["policies"][name]["episodes"])

    return _cached(
        out / "baselines" / f"{name}-{_evaluation_key(suite, target, None)}.json", evaluate
    )


# --- tables ------------------------------------------------------------------------------------
def _cell(stats: dict[str, Any], fmt: str) -> str:
    mean = stats.get("mean")
    if mean is None or (isinstance(mean, float) and math.isnan(mean)):
        return "n/a"
    return f"{fmt.format(mean)} [{fmt.format(stats['low'])}, {fmt.format(stats['high'])}]"


def markdown_table(
    settings: dict[str, dict[str, Any]], columns: Any = SUMMARY_COLUMNS, seed_column: bool = True
) -> str:
    """One row per setting: each metric's mean over seeds [95 % interval, episodes resampled
    within seeds]; then the score's interval with the seeds resampled too."""
    head = ["policy", "budget", "seeds x episodes", *(title for _, title, _ in columns)]
    head += ["score, seeds resampled"] if seed_column else []
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for name, setting in settings.items():
        budget = f"{setting['steps']:,}" if setting.get("steps") else "-"
        size = f"{len(setting['seeds'])} x {setting['episodes_per_seed']}"
        cells = [_cell(setting["metrics"].get(key, {}), fmt) for key, _, fmt in columns]
        if seed_column:
            score = setting["metrics"].get("score", {})
            across = {
                "mean": score.get("mean"),
                "low": score.get("seed_low"),
                "high": score.get("seed_high"),
            }
            cells.append(_cell(across, "{:.2f}"))
        lines.append("| " + " | ".join([name, budget, size, *cells]) + " |")
    return "\n".join(lines)


def full_columns(settings: dict[str, dict[str, Any]]) -> tuple[tuple[str, str, str], ...]:
    """Every row of the eval table; the optional ones only where some setting has them."""
    from drive_rl.env.metrics import OPTIONAL_ROWS, TABLE_ROWS

    def shown(key: str) -> bool:
        means = [s["metrics"].get(key, {}).get("mean") for s in settings.values()]
        return any(m is not None and not math.isnan(m) and m != 0.0 for m in means)

    return tuple(
        (key, title.strip(), fmt)
        for key, title, fmt in TABLE_ROWS
        if key not in OPTIONAL_ROWS or shown(key)
    )


# --- the command -------------------------------------------------------------------------------
def _chosen_suite(args: argparse.Namespace) -> Suite:
    suites = load_suites()
    name = args.name or ("quick" if args.quick else "highway")
    if args.quick and args.name not in (None, "quick"):
        raise UserError(f"--quick runs the suite 'quick'; leave out {args.name!r} or --quick")
    if name not in suites:
        raise UserError(f"unknown benchmark {name!r} (known: {', '.join(suites)})")
    suite = suites[name]
    first = suite.seeds[0] if args.seed is None else args.seed
    count = len(suite.seeds) if args.seeds is None else args.seeds
    if args.seed is not None or args.seeds is not None:
        suite = replace(suite, seeds=tuple(range(first, first + count)))
    if args.eval_seed is not None:
        suite = replace(suite, eval_seed=args.eval_seed)
    return suite


def benchmark_command(args: argparse.Namespace) -> int:
    from drive_rl.env.intervals import metric_intervals
    from drive_rl.env.metrics import METRIC_KEYS
    from drive_rl.traffic.checks import validate_scenario
    from drive_rl.training.checkpoint import write_atomic
    from drive_rl.training.evaluate import check_eval_seeds
    from drive_rl.training.rundir import write_json

    suite = _chosen_suite(args)
    check_eval_seeds(suite.eval_seed, suite.eval_episodes)
    for scenario in dict.fromkeys((suite.scenario, *suite.targets)):
        validate_scenario(scenario)  # every check, before a folder or a worker exists
    out = Path(args.out) if args.out else Path("benchmarks") / suite.name
    out.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    load0 = os.getloadavg()[0]
    have_sb3 = sb3_installed()
    agents = [e for e in suite.agents if have_sb3 or not e.is_sb3]
    for skipped in sorted({e.agent for e in suite.agents if e not in agents}):
        print(f"benchmark: {skipped} skipped (stable-baselines3 is not installed)", file=sys.stderr)
    names = [e.agent for e in agents]
    judged = "" if suite.targets == (suite.scenario,) else f", judged on {', '.join(suite.targets)}"
    print(
        f"benchmark {suite.name}: {', '.join(names + list(suite.baselines))} on {suite.scenario}"
        f"{judged}, seeds {', '.join(map(str, suite.seeds))}, {suite.eval_episodes} evaluation "
        f"episodes from seed {suite.eval_seed}; folder {out}",
        file=sys.stderr,
    )
    # per evaluation scenario: setting -> its episodes by seed, then its metrics
    by_target: dict[str, dict[str, dict[str, Any]]] = {t: {} for t in suite.targets}
    runs_by_setting: dict[str, list[Path]] = {}
    for entry in agents:
        setting = entry.agent if names.count(entry.agent) == 1 else f"{entry.agent}@{entry.steps}"
        runs: list[Path] = []
        episodes: dict[str, list[list[dict[str, Any]]]] = {t: [] for t in suite.targets}
        for seed in suite.seeds:
            run_dir = out / "runs" / f"{setting}-s{seed}"
            print(f"benchmark: {run_dir.name}: training {entry.steps} decisions", file=sys.stderr)
            if entry.is_sb3:
                _train_sb3(entry, seed, run_dir, suite.scenario)
            elif (
                _train_drive_rl(entry, seed, run_dir, suite.scenario, getattr(args, "ray", None))
                == EXIT_INTERRUPTED
            ):
                print("benchmark: stopped; continue with the same command", file=sys.stderr)
                return EXIT_INTERRUPTED
            for target in suite.targets:
                print(f"benchmark: {run_dir.name}: evaluating on {target}", file=sys.stderr)
                episodes[target].append(_evaluate_run(entry, run_dir, suite, args.envs, target))
            runs.append(run_dir)
        runs_by_setting[setting] = runs
        for target in suite.targets:
            by_target[target][setting] = _setting(
                entry.agent, entry.steps, suite.seeds, episodes[target]
            )
    for baseline in suite.baselines:
        for target in suite.targets:
            print(f"benchmark: baseline {baseline}: evaluating on {target}", file=sys.stderr)
            found = _evaluate_baseline(baseline, out, suite, args.envs, target)
            by_target[target][baseline] = _setting(baseline, 0, (suite.eval_seed,), [found])
    for settings in by_target.values():
        for entry_stats in settings.values():
            entry_stats["metrics"] = metric_intervals(
                entry_stats.pop("episodes_by_seed"), METRIC_KEYS
            )

    wall_s = time.perf_counter() - t0
    load = f"load average {load0:.1f} at the start, {os.getloadavg()[0]:.1f} at the end"
    first = suite.targets[0]
    summaries = {target: markdown_table(settings) for target, settings in by_target.items()}
    sections = []
    for target, settings in by_target.items():
        full = markdown_table(settings, full_columns(settings), seed_column=False)
        if len(by_target) == 1:
            sections.append(f"{summaries[target]}\n\n## Every metric\n\n{full}")
        else:
            sections.append(
                f"## On `{target}`{_shield_words(suite)}\n\n{summaries[target]}\n\n"
                f"Every metric:\n\n{full}"
            )
    judged_on = (
        ""
        if suite.targets == (suite.scenario,)
        else f" Trained on `{suite.scenario}` only; judged on {', '.join(suite.targets)}."
    )
    body = "\n\n".join(sections)
    markdown = (
        f"# Benchmark `{suite.name}`: {suite.description}\n\n"
        f"Scenario `{suite.scenario}`; training seeds {', '.join(map(str, suite.seeds))}; "
        f"every policy evaluated greedily on {suite.eval_episodes} episodes from seed "
        f"{suite.eval_seed}.{judged_on} Each cell: the mean over seeds [95 % bootstrap interval, "
        "episodes resampled within seeds]; the last column resamples the seeds too (what another "
        "set of seeds may give). A baseline has one seed (it learns nothing).\n\n"
        f"{body}\n\n"
        f"(This invocation of `drive-rl benchmark {suite.name}`: {wall_s / 60:.1f} min on "
        f"{os.cpu_count()} cores, {load}; runs and evaluations it found done were kept.)\n"
    )
    write_atomic(out / "results.md", markdown.encode("utf-8"))  # a full disk: no torn table
    write_json(
        out / "results.json",
        {
            "suite": suite.name,
            "scenario": suite.scenario,
            "seeds": list(suite.seeds),
            "eval_episodes": suite.eval_episodes,
            "eval_seed": suite.eval_seed,
            "eval_shield": suite.eval_shield,
            "wall_s": wall_s,
            "load_average": [load0, os.getloadavg()[0]],
            "settings": by_target[first],
            "targets": by_target,
        },
    )
    from drive_rl.viz.benchmark import plot_learning_curves, plot_scores

    plot_learning_curves(runs_by_setting, by_target[first], out / "learning_curves.png")
    plot_scores(by_target[first], out / "scores.png")
    for i, target in enumerate(suite.targets[1:], start=2):
        plot_scores(by_target[target], out / f"scores-{i}.png")
    for target, summary in summaries.items():
        if len(summaries) > 1:
            print(f"\non {target}{_shield_words(suite)}:")
        print(summary)
    print(
        f"\nresults: {out / 'results.md'}, {out / 'results.json'}, "
        f"{out / 'learning_curves.png'}, {out / 'scores.png'} ({wall_s / 60:.1f} min, {load})"
    )
    return 0


def _shield_words(suite: Suite) -> str:
    if suite.eval_shield is None:
        return ""
    return f" (policies with the shield {suite.eval_shield}, baselines as the scenario says)"


def _setting(
    agent: str, steps: int, seeds: tuple[int, ...], episodes_by_seed: list[list[dict[str, Any]]]
) -> dict[str, Any]:
    return {
        "agent": agent,
        "steps": steps,
        "seeds": list(seeds),
        "episodes_per_seed": len(episodes_by_seed[0]) if episodes_by_seed else 0,
        "episodes_by_seed": episodes_by_seed,
    }
