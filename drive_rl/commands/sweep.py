"""``drive-rl sweep``: a grid of settings times seeds, each an ordinary run directory.

``--set key=v1,v2`` (repeatable) gives each key its values; the grid is their product, and every
setting trains once per seed of ``--seeds`` (``0-4`` or ``0,2,7``) as ``OUT/<setting>/s<seed>``:
a plain ``drive-rl train`` run directory, which ``train --resume`` continues. A sweep run again
skips the finished trials and resumes the unfinished ones from their checkpoints. It ends with
one table, per setting, of the mean and a 95 % bootstrap interval over seeds of the final
evaluation's return, collision rate, success and speed, also written as ``OUT/sweep.json``, and
``OUT/sweep.png``: the learning curves (episode return) with a band over seeds.

Trials run as ``drive-rl train`` processes on this machine (``--jobs`` at a time), or, with
``--ray [ADDRESS]``, as plain Ray tasks, one CPU each, that start the same process on a node
(the output folder must then be on storage every node shares). Plain tasks, not Ray Tune: a
trial is already a complete, resumable run with its own checkpoints and metrics; Tune would
add its own trial folders, checkpoint format and scheduler beside them, and a sweep would
resume twice. The same run directories come out with or without Ray.
"""

from __future__ import annotations

import argparse
import contextlib
import itertools
import json
import subprocess
import sys
import threading
import time
import tomllib
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path
from typing import Any

import numpy as np

from drive_rl.errors import UserError

REPORTED = ("return", "collision", "success", "mean_speed_mps")
BOOTSTRAP_RESAMPLES = 2000
EXIT_STOPPED = 130
"""A trial's exit code when a signal stopped it (``drive-rl train``: checkpoint written)."""
TRIAL_STOP_S = 60.0
"""The longest a stopped sweep waits for its trials to checkpoint and exit [s]."""


def parse_seeds(text: str) -> list[int]:
    """``0-4`` or ``0,2,7`` (or a mix) as a sorted list without repeats."""
    seeds: set[int] = set()
    try:
        for part in text.split(","):
            first, dash, last = part.strip().partition("-")
            span = range(int(first), int(last) + 1) if dash else [int(first)]
            seeds.update(span)
    except ValueError:
        raise UserError(f"--seeds {text}: give seeds as 0-4 or 0,2,7") from None
    if not seeds or min(seeds) < 0:
        raise UserError(f"--seeds {text}: give seeds as 0-4 or 0,2,7 (none negative)")
    return sorted(seeds)


def parse_grid(sets: list[str]) -> list[dict[str, str]]:
    """``key=v1,v2`` entries as the product of their values (each value TOML, as ``train
    --set`` reads it; commas inside brackets stay)."""
    axes: list[list[tuple[str, str]]] = []
    for entry in sets:
        key, equals, values = entry.partition("=")
        if not equals or not key.strip() or not values.strip():
            raise UserError(f"--set {entry}: give key=value1,value2")
        if key.strip() in {axis[0][0] for axis in axes}:  # the product would train each twice
            raise UserError(f"--set {entry}: {key.strip()} is set twice; give its values in one")
        parts = _split_top_level(values)
        seen: dict[str, str] = {}  # each value as TOML reads it, for repeats like 1e-3,0.001
        for value in parts:
            try:
                read = repr(tomllib.loads(f"x = {value}")["x"])
            except tomllib.TOMLDecodeError:
                raise UserError(f"--set {entry}: {value!r} is not a TOML value") from None
            if read in seen:
                raise UserError(f"--set {entry}: {seen[read]} and {value} are the same value")
            seen[read] = value
        axes.append([(key.strip(), value) for value in parts])
    return [dict(combo) for combo in itertools.product(*axes)] if axes else [{}]


def _split_top_level(text: str) -> list[str]:
    parts, depth, current = [], 0, ""
    for char in text:
        depth += char in "[{"
        depth -= char in "]}"
        if char == "," and depth == 0:
            parts.append(current.strip())
            current = ""
        else:
            current += char
    parts.append(current.strip())
    return [p for p in parts if p]


def setting_label(setting: dict[str, str]) -> str:
    """A folder name for a setting: ``lr=0.001_gamma=0.9`` (``default`` for none)."""
    if not setting:
        return "default"
    text = "_".join(f"{k}={v}" for k, v in setting.items())
    return "".join(c if c.isalnum() or c in "=._-" else "-" for c in text)


def trial_command(args: argparse.Namespace, run_dir: Path, setting: dict[str, str], seed: int):
    """The ``drive-rl train`` arguments of one trial: fresh, resumed, or None when finished."""
    from drive_rl.training.checkpoint import newest_checkpoint
    from drive_rl.training.presets import read_toml

    common = ["--no-progress"]
    if (run_dir / "checkpoints").is_dir():
        try:
            _, state = newest_checkpoint(run_dir / "checkpoints")
        except UserError:
            state = None
        if state is not None:
            _check_same_trial(
                args, run_dir, setting, seed, state["settings"], state["agent_config"]
            )
        if state is not None and int(state["loop"]["decisions"]) >= args.steps:
            return None
        if state is not None:
            return ["train", "--resume", str(run_dir), "--steps", str(args.steps), *common]
    if (run_dir / "config.toml").is_file():  # started, no checkpoint yet: from its config
        tables = read_toml(run_dir / "config.toml", "run configuration")
        _check_same_trial(args, run_dir, setting, seed, tables.get("run"), tables.get("agent"))
        return ["train", "--resume", str(run_dir), "--steps", str(args.steps), *common]
    command = ["train", "--scenario", args.scenario, "--agent", args.agent, "--seed", str(seed)]
    command += ["--steps", str(args.steps), "--envs", str(args.envs), "--out", str(run_dir)]
    command += ["--eval-episodes", str(args.eval_episodes), "--eval-every", "0"]
    command += ["--record-every", "0", *common]
    for key, value in setting.items():
        command += ["--set", f"{key}={value}"]
    return command


def _check_same_trial(
    args: argparse.Namespace,
    run_dir: Path,
    setting: dict[str, str],
    seed: int,
    saved: Any,
    agent_config: Any,
) -> None:
    """A run already in a trial's folder is that trial: same scenario, agent, seed, envs and
    --set values; else a UserError (before: a sweep of another agent or scenario into the same
    --out counted the old runs as its own trials, done, and tabulated their results)."""
    from drive_rl.training.rundir import refuse_another_run

    saved, agent_config = saved or {}, agent_config or {}
    wanted: dict[str, Any] = {
        "scenario": args.scenario,
        "agent": args.agent,
        "seed": seed,
        "envs": args.envs,
    }
    differs = [(key, saved.get(key), value) for key, value in wanted.items()]
    for key, text in setting.items():
        value = tomllib.loads(f"x = {text}")["x"]
        differs.append((key, agent_config.get(key), value))
    refuse_another_run(run_dir, differs, "this sweep's trial", "sweep")


class _Trials:
    """The trial processes running now, for the sweep to stop them. ``start`` and ``stop`` share
    a lock: a trial started by its thread just as the sweep stops is stopped too (before, one
    started in that moment was missed and the sweep waited for its whole run)."""

    def __init__(self) -> None:
        self.lock = threading.Lock()
        self.running: set[Any] = set()
        self.stopped = False

    def start(self, command: list[str]) -> Any:
        with self.lock:
            if self.stopped:
                return None
            process = subprocess.Popen(
                [sys.executable, "-m", "drive_rl", *command],
                stdout=subprocess.DEVNULL,
                stderr=subprocess.PIPE,
                text=True,
            )
            self.running.add(process)
            return process

    def done(self, process: Any) -> None:
        with self.lock:
            self.running.discard(process)

    def stop(self) -> None:
        """Ctrl-C or SIGTERM to the sweep: each running trial gets SIGTERM (it checkpoints and
        stops, as ``train`` does), then a bounded wait; the sweep run again resumes them."""
        with self.lock:
            self.stopped = True
            running = list(self.running)
        for process in running:
            with contextlib.suppress(ProcessLookupError):
                process.terminate()
        deadline = time.monotonic() + TRIAL_STOP_S
        for process in running:
            try:
                process.wait(timeout=max(0.1, deadline - time.monotonic()))
            except subprocess.TimeoutExpired:
                process.kill()


def _run_trial(command: list[str], trials: _Trials | None = None) -> tuple[int, str]:
    """One trial as a ``drive-rl train`` process: its exit code and last line of stderr.
    ``trials``: where the process is kept while it runs, for the sweep to stop it."""
    trials = trials or _Trials()
    process = trials.start(command)
    if process is None:
        return EXIT_STOPPED, "stopped before it started"
    try:
        _, err = process.communicate()
    finally:
        trials.done(process)
    lines = err.strip().splitlines()
    return process.returncode, lines[-1] if lines else ""


def final_metrics(run_dir: Path) -> dict[str, float] | None:
    """The means of the run's last evaluation (``eval/step-N.json`` with the largest N)."""
    folder = run_dir / "eval"
    files = sorted(folder.glob("step-*.json"), key=lambda p: int(p.stem.split("-")[1]))
    if not files:
        return None
    metrics = json.loads(files[-1].read_text(encoding="utf-8"))["metrics"]
    return {key: float(metrics[key]["mean"]) for key in REPORTED if key in metrics}


def bootstrap_interval(values: list[float], seed: int = 0) -> tuple[float, float, float]:
    """Mean and 95 % percentile-bootstrap interval of the mean over ``values`` (one per seed):
    ``env/intervals.py``'s bootstrap over seeds, each seed one value."""
    from drive_rl.env.intervals import BootstrapConfig, seed_interval

    config = BootstrapConfig(resamples=BOOTSTRAP_RESAMPLES, seed=seed)
    interval = seed_interval([[value] for value in values], config)
    return float(interval["mean"]), float(interval["seed_low"]), float(interval["seed_high"])  # type: ignore[arg-type]


def sweep_command(args: argparse.Namespace) -> int:
    from drive_rl.agents.registry import get_agent
    from drive_rl.commands.train import scenario_argument
    from drive_rl.traffic.checks import validate_scenario
    from drive_rl.training.presets import resolve_config
    from drive_rl.training.rundir import write_json

    seeds = parse_seeds(args.seeds)
    grid = parse_grid(args.set)
    scenario = validate_scenario(args.scenario)  # every mistake now, not once per trial
    config_cls, _ = get_agent(args.agent)
    for setting in grid:
        sets = [f"{key}={value}" for key, value in setting.items()]
        resolve_config(config_cls, args.agent, scenario.name, None, sets)
    args.scenario = scenario_argument(args.scenario)  # as train keeps it in a run
    out = Path(args.out or f"runs/sweep-{Path(args.scenario).stem}-{args.agent}")
    trials = [
        (setting, seed, out / setting_label(setting) / f"s{seed}")
        for setting in grid
        for seed in seeds
    ]
    commands = [(t, trial_command(args, t[2], t[0], t[1])) for t in trials]
    todo = [(t, c) for t, c in commands if c is not None]
    print(
        f"sweep: {len(grid)} setting(s) x {len(seeds)} seed(s) = {len(trials)} trials in {out} "
        f"({len(trials) - len(todo)} already done)",
        file=sys.stderr,
    )
    out.mkdir(parents=True, exist_ok=True)
    failed, stopped = [], []
    for n, ((setting, seed, run_dir), (code, last)) in enumerate(_run_all(args, todo), 1):
        state = {0: "done", EXIT_STOPPED: "stopped"}.get(code, f"failed ({last})")
        print(f"[{n}/{len(todo)}] {setting_label(setting)} seed {seed}: {state}", file=sys.stderr)
        if code == EXIT_STOPPED:  # a signal to its process group reached the trial too
            stopped.append(run_dir)
        elif code != 0:
            failed.append(run_dir)
    if stopped:
        print("sweep: stopped; run the same command again to continue", file=sys.stderr)
        return EXIT_STOPPED
    report = _report(grid, seeds, out)
    write_json(out / "sweep.json", report)  # atomic: a full disk leaves no torn file
    print(_table(report))
    picture = _plot(grid, seeds, out)
    print(f"results: {out / 'sweep.json'}" + (f", learning curves: {picture}" if picture else ""))
    if failed:
        raise UserError(f"{len(failed)} trial(s) failed, e.g. {failed[0]}; run the sweep again")
    return 0


def _run_all(args: argparse.Namespace, todo: list) -> Any:
    """(trial, (exit code, last line)) as each finishes: Ray tasks or local processes."""
    if not todo:
        return
    if args.ray is not None:
        from drive_rl.training.ray_cluster import connect

        connect(args.ray)
        import ray

        task = ray.remote(num_cpus=1, max_retries=1)(_run_trial)
        refs = {task.remote(command): trial for trial, command in todo}  # type: ignore[attr-defined]
        pending = list(refs)
        try:
            while pending:  # short waits: a signal is acted on within a second
                ready, pending = ray.wait(pending, num_returns=1, timeout=1.0)
                if ready:
                    yield refs[ready[0]], ray.get(ready[0])
        except KeyboardInterrupt:
            for ref in pending:  # (a trial's train process gets SIGTERM: it checkpoints)
                ray.cancel(ref)
            raise
        return
    trials = _Trials()
    executor = ThreadPoolExecutor(max_workers=max(1, args.jobs))
    futures: dict[Any, Any] = {}
    try:
        futures = {executor.submit(_run_trial, c, trials): trial for trial, c in todo}
        from concurrent.futures import as_completed

        for future in as_completed(futures):
            yield futures[future], future.result()
    except KeyboardInterrupt:
        for future in futures:
            future.cancel()  # the trials not started yet
        trials.stop()
        raise
    finally:
        executor.shutdown(wait=True, cancel_futures=True)


def _report(grid: list[dict[str, str]], seeds: list[int], out: Path) -> dict[str, Any]:
    settings = []
    for setting in grid:
        label = setting_label(setting)
        per_seed = {s: final_metrics(out / label / f"s{s}") for s in seeds}
        done = {s: m for s, m in per_seed.items() if m is not None}
        summary = {}
        for key in REPORTED:
            values = [m[key] for m in done.values() if key in m]
            if values:
                mean, low, high = bootstrap_interval(values)
                summary[key] = {"mean": mean, "ci95": [low, high], "seeds": len(values)}
        settings.append({"setting": setting, "label": label, "metrics": summary, "runs": done})
    return {"seeds": seeds, "settings": settings}


def _table(report: dict[str, Any]) -> str:
    names = {"return": "return", "collision": "collision", "success": "success"}
    names["mean_speed_mps"] = "speed [m/s]"
    header = "| setting | " + " | ".join(names[k] for k in REPORTED) + " |"
    lines = [header, "|" + " --- |" * (len(REPORTED) + 1)]
    for entry in report["settings"]:
        cells = []
        for key in REPORTED:
            m = entry["metrics"].get(key)
            cells.append(
                "n/a" if m is None else f"{m['mean']:.3g} [{m['ci95'][0]:.3g}, {m['ci95'][1]:.3g}]"
            )
        lines.append(f"| {entry['label']} | " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n(mean over seeds [95 % bootstrap interval])"


def _plot(grid: list[dict[str, str]], seeds: list[int], out: Path) -> Path | None:
    """Episode return against decisions, per setting: the mean over seeds and its min-max band
    (each seed's running mean interpolated on a common grid of decisions)."""
    import matplotlib

    matplotlib.use("Agg")
    import io

    import matplotlib.pyplot as plt

    from drive_rl.viz.files import write_atomic

    figure, axes = plt.subplots(figsize=(7, 4))
    drawn = False
    for setting in grid:
        label = setting_label(setting)
        curves = []
        for seed in seeds:
            path = out / label / f"s{seed}" / "metrics.jsonl"
            if not path.is_file():
                continue
            points = []
            for line in path.read_text(encoding="utf-8").splitlines():
                try:
                    record = json.loads(line)
                except json.JSONDecodeError:
                    continue
                if record.get("kind") == "episode":
                    points.append((record["step"], record["return"]))
            if points:
                curves.append(np.asarray(points, np.float64))
        if not curves:
            continue
        # each seed's returns (a running mean over 5 episodes) on one grid of decisions
        first = max(c[0, 0] for c in curves)
        last = min(c[-1, 0] for c in curves)
        centres = np.linspace(first, max(first, last), 50)
        data = []
        for c in curves:
            smooth = np.convolve(c[:, 1], np.ones(5) / 5, mode="full")[: len(c)]
            smooth /= np.minimum(np.arange(1, len(c) + 1), 5) / 5  # the first episodes' means
            data.append(np.interp(centres, c[:, 0], smooth))
        stacked = np.asarray(data)
        mean = stacked.mean(axis=0)
        axes.fill_between(centres, stacked.min(axis=0), stacked.max(axis=0), alpha=0.2)
        axes.plot(centres, mean, label=label)
        drawn = True
    if not drawn:
        plt.close(figure)
        return None
    axes.set_xlabel("decisions")
    axes.set_ylabel("episode return")
    axes.legend(fontsize="small")
    axes.set_title(f"sweep over {len(seeds)} seed(s): mean, band min-max")
    buffer = io.BytesIO()
    figure.savefig(buffer, format="png", dpi=100, bbox_inches="tight")
    plt.close(figure)
    picture = out / "sweep.png"
    write_atomic(picture, buffer.getvalue())
    return picture
