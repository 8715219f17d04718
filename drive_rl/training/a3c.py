"""Training A3C: actor-learner processes over shared parameters, and the run around them.

A3C cannot go through one ``EpisodeLoop`` stepping every env together: its point is that each
worker steps its own env and learns whenever its own rollout is done. So each worker process
runs the one loop itself, over a pool of one in-process env, with an :class:`A3CWorker` agent
(A2C whose optimiser step lands on the shared parameters, see ``agents/a3c.py``). This process
keeps the run: it starts the workers, writes the episodes and update windows they report to
``metrics.jsonl`` (at the run's decision count, summed over workers), evaluates and checkpoints
on the usual schedule (pausing the workers, so an evaluation sees one policy and a checkpoint
one consistent set of parameters and moments), and stops them at the budget or on a signal.

Resume: the checkpoint holds the shared network, Adam's moments, the counters and the training
window; the workers start new episodes (generation g + 1 of their seeds). Not bit-reproducible:
see ``agents/a3c.py``. Training episodes are not recorded (evaluation episodes are).
"""

from __future__ import annotations

import contextlib
import functools
import queue
import signal
import time
from collections.abc import Iterator
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np

from drive_rl.training.checkpoint import save_checkpoint
from drive_rl.training.evaluate import evaluate, summary_line
from drive_rl.training.loop import EnvPool, EpisodeLoop, start_workers_early, train_seed
from drive_rl.training.progress import Progress
from drive_rl.training.rundir import JsonlSink, truncate_metrics, write_config, write_json

PAUSE_TIMEOUT_S = 120.0
"""How long a pause waits for every worker to finish its rollout before it gives up."""
_WORKER_ENV_BASE = 1_000_000
"""Worker w of generation g draws its episode seeds as env ``g * base + w`` of the run's seed."""


@dataclass
class _Channels:
    """What the workers share with this process (multiprocessing objects of one context)."""

    decisions: Any  # Value("q"): decisions taken, summed over workers
    stop: Any  # Event: stop after the current rollout
    paused: Any  # Event: wait between rollouts
    idle: list[Any]  # Event per worker: it is waiting
    ready: list[Any]  # Event per worker: its env and network are built
    go: Any  # Event: every worker is ready, start (so none starts its share alone)
    reports: Any  # Queue of ("episode" | "update", worker, values)


def _worker_seed_plan(run_seed: int, env: int, _index: int, k: int) -> tuple[int, bool]:
    return train_seed(run_seed, env, k), True


def _worker_main(
    worker: int,
    scenario_text: str,
    config: Any,
    run_seed: int,
    generation: int,
    shared_net: Any,
    moments: Any,
    budget: int,
    channels: _Channels,
) -> None:
    """One actor-learner: its env, its network copy, the one loop, until the budget is spent."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # the parent decides when to stop
    signal.signal(signal.SIGTERM, signal.SIG_IGN)
    import torch

    from drive_rl.agents.a3c import A3CWorker
    from drive_rl.env.driving_env import env_spaces
    from drive_rl.traffic.scenario import load_scenario

    torch.set_num_threads(1)
    scenario = load_scenario(scenario_text)
    decisions, stop, paused = channels.decisions, channels.stop, channels.paused
    idle = channels.idle[worker]
    seed = int(train_seed(run_seed, generation * _WORKER_ENV_BASE + worker, 0))  # the agent's
    agent = A3CWorker(
        *env_spaces(scenario), config, seed, shared_net, moments, decisions_total=decisions
    )
    env = generation * _WORKER_ENV_BASE + worker
    pool = EnvPool(scenario, 1, workers=False)
    loop = EpisodeLoop(
        pool,
        agent,
        functools.partial(_worker_seed_plan, run_seed, env),
        explore=True,
        learn=True,
    )
    try:
        loop.start()
        channels.ready[worker].set()
        while not channels.go.wait(0.1) and not stop.is_set():
            pass
        while not stop.is_set() and decisions.value < budget:
            if paused.is_set():
                idle.set()
                while paused.is_set() and not stop.is_set():
                    time.sleep(0.01)
                idle.clear()
                continue
            before = loop.decisions
            result = loop.step()
            with decisions.get_lock():
                decisions.value += loop.decisions - before
            for f in result.finished:
                channels.reports.put(("episode", worker, f.summary))
            if result.stats:
                channels.reports.put(("update", worker, result.stats))
    finally:
        idle.set()
        pool.close()


class _Workers:
    """The actor-learner processes and what they share with this one."""

    def __init__(
        self,
        agent: Any,
        scenario_text: str,
        config: Any,
        run_seed: int,
        generation: int,
        budget: int,
        start_decisions: int,
    ) -> None:
        import torch.multiprocessing as mp

        from drive_rl.agents.a3c import optimizer_moments
        from drive_rl.traffic.scenario import load_scenario

        # forkserver, as the env pools: a worker is forked from a process that imported the
        # simulator already, and inherits none of this one's threads (start_workers_early
        # starts it with the simulator preloaded and stop signals ignored)
        start_workers_early(load_scenario(scenario_text), 2)
        context = mp.get_context("forkserver")
        self.channels = _Channels(
            decisions=context.Value("q", start_decisions),
            stop=context.Event(),
            paused=context.Event(),
            idle=[context.Event() for _ in range(config.workers)],
            ready=[context.Event() for _ in range(config.workers)],
            go=context.Event(),
            reports=context.Queue(),
        )
        moments = optimizer_moments(agent.optimizer, agent.net)
        self.processes = [
            context.Process(
                target=_worker_main,
                args=(
                    w,
                    scenario_text,
                    config,
                    run_seed,
                    generation,
                    agent.net,
                    moments,
                    budget,
                    self.channels,
                ),
                daemon=True,
                name=f"a3c-worker-{w}",
            )
            for w in range(config.workers)
        ]
        for process in self.processes:
            process.start()
        deadline = time.monotonic() + PAUSE_TIMEOUT_S
        for process, ready in zip(self.processes, self.channels.ready, strict=True):
            while not ready.wait(0.1):
                self.check_alive()
                if time.monotonic() > deadline:
                    raise RuntimeError(f"{process.name} did not start in {PAUSE_TIMEOUT_S} s")
        self.channels.go.set()

    @property
    def decisions(self) -> int:
        return int(self.channels.decisions.value)

    def reports(self, wait_s: float) -> list[tuple[str, int, dict[str, float]]]:
        """What the workers reported since the last call (waiting up to ``wait_s`` for one)."""
        out = []
        try:
            out.append(self.channels.reports.get(timeout=wait_s))
            while True:
                out.append(self.channels.reports.get_nowait())
        except queue.Empty:
            pass
        return out

    def check_alive(self) -> None:
        for process in self.processes:
            if not process.is_alive() and process.exitcode not in (0, None):
                raise RuntimeError(f"{process.name} died (exit code {process.exitcode})")

    def all_done(self) -> bool:
        return not any(p.is_alive() for p in self.processes)

    @contextlib.contextmanager
    def paused(self) -> Iterator[None]:
        """Every worker waits between rollouts while the block runs."""
        self.channels.paused.set()
        deadline = time.monotonic() + PAUSE_TIMEOUT_S
        for process, idle in zip(self.processes, self.channels.idle, strict=True):
            while process.is_alive() and not idle.wait(0.05):
                if time.monotonic() > deadline:
                    raise RuntimeError(f"{process.name} did not pause in {PAUSE_TIMEOUT_S} s")
        try:
            yield
        finally:
            self.channels.paused.clear()

    def stop(self) -> None:
        self.channels.stop.set()
        for process in self.processes:
            process.join(timeout=30)
            if process.is_alive():
                process.terminate()
                process.join(timeout=5)


def train_asynchronous(
    settings: Any,
    agent_config: Any,
    run_dir: Path,
    resume: dict[str, Any] | None,
    progress: bool,
    stop: list[str],
    outputs: Any = None,
) -> Any:
    """``train()`` for an asynchronous agent (A3C); the same run directory and results.
    ``outputs``: train's ``RunOutputs`` (evaluation recordings, curves, the picture), or None."""
    from drive_rl.agents.a3c import A3C
    from drive_rl.env.driving_env import env_spaces
    from drive_rl.traffic.scenario import load_scenario
    from drive_rl.training.train import Interrupted, TrainResult, run_config_tables

    recorder_factory = getattr(outputs, "episode_recorder", None)
    run_curves = getattr(outputs, "run_curves", None)
    plot = getattr(outputs, "plot_learning_curve", None)

    settings.check()
    scenario = load_scenario(settings.scenario)
    write_config(run_dir / "config.toml", run_config_tables(settings, agent_config))
    agent = A3C(*env_spaces(scenario), agent_config, settings.seed)
    counters = {
        "next_eval": settings.eval_every or settings.steps,
        "next_checkpoint": settings.checkpoint_every,
        "next_log": settings.log_every,
        "last_eval": -1,
    }
    window: dict[str, list[float]] = {}
    start, episodes, generation = 0, 0, 0
    updates = [0] * agent_config.workers  # rollouts each worker applied, over the whole run
    if resume is not None:
        truncate_metrics(run_dir / "metrics.jsonl", int(resume["loop"]["decisions"]))
        agent.load_state_dict(resume["agent_state"])
        start = int(resume["loop"]["decisions"])
        episodes = int(resume["loop"]["episodes"])
        generation = int(resume["loop"]["generation"]) + 1
        saved = [int(u) for u in resume["loop"]["worker_updates"]]
        updates[: len(saved)] = saved[: len(updates)]
        counters.update({k: int(v) for k, v in resume["train"]["counters"].items()})
        window = {k: [float(x) for x in v] for k, v in resume["train"]["window"].items()}
    agent.share_memory()
    sinks: list[Any] = [JsonlSink(run_dir / "metrics.jsonl")]
    if run_curves is not None:
        sinks.append(run_curves(run_dir / "train.rrd"))  # (a resume's starts from here on)
    eval_pool: EnvPool | None = None
    workers = _Workers(
        agent,
        settings.scenario,
        agent_config,
        settings.seed,
        generation,
        settings.steps,
        start,
    )
    bar = Progress(settings.steps, start=start, enabled=progress)
    final_eval: dict[str, Any] | None = None

    def write(kind: str, step: int, values: dict[str, float]) -> None:
        for s in sinks:
            s.write(kind, step, values)

    def take_reports(wait_s: float) -> None:
        nonlocal episodes
        for kind, worker, values in workers.reports(wait_s):
            if kind == "episode":
                write(
                    "episode", workers.decisions, {"episode": episodes, "worker": worker, **values}
                )
                episodes += 1
                bar.episode(values)
            else:
                updates[worker] += 1
                for key, value in values.items():
                    window.setdefault(key, []).append(value)

    def close_sinks() -> None:
        while sinks:
            sinks.pop().close()

    def draw() -> None:
        if plot is not None:
            try:
                plot(run_dir)
            except Exception as error:  # a picture must never lose a finished run
                print(f"drive-rl: learning curve not drawn: {error}")

    def checkpoint(step_file: bool) -> Path:
        decisions = workers.decisions
        agent.decisions, agent.updates = decisions, sum(updates)
        folder = run_dir / "checkpoints"
        latest = folder / "latest.pt"
        paths = [folder / f"step-{decisions}.pt", latest] if step_file else [latest]
        save_checkpoint(
            paths,
            {
                "agent": settings.agent,
                "agent_config": asdict(agent_config),
                "scenario": settings.scenario,
                "settings": asdict(settings),
                "agent_state": agent.state_dict(),
                "loop": {
                    "decisions": decisions,
                    "episodes": episodes,
                    "generation": generation,
                    "worker_updates": list(updates),
                },
                "train": {"counters": dict(counters), "window": window},
            },
        )
        return latest

    def run_evaluation() -> dict[str, Any]:
        nonlocal eval_pool
        if eval_pool is None:
            eval_pool = EnvPool(scenario, 1)
        decisions = workers.decisions
        hooks = []
        if recorder_factory is not None:
            hooks.append(
                recorder_factory(run_dir / "episodes", 1, scenario.name, f"eval-step-{decisions}")
            )
        try:
            result = evaluate(
                agent, eval_pool, settings.eval_episodes, settings.eval_seed, hooks, name="a3c"
            )
        finally:
            for hook in hooks:
                hook.close()
        data = {
            "step": decisions,
            "scenario": scenario.name,
            "first_seed": settings.eval_seed,
            **result.as_dict(),
        }
        write_json(run_dir / "eval" / f"step-{decisions}.json", data)
        line = summary_line(result.metrics)
        write("eval", decisions, line)
        bar.evaluation(decisions, line["return"], line["collision"])
        counters["last_eval"] = decisions
        return data

    try:
        while workers.decisions < settings.steps and not stop:
            take_reports(0.2)
            workers.check_alive()
            decisions = workers.decisions
            if decisions >= counters["next_log"]:
                if window:
                    write("update", decisions, {k: float(np.mean(v)) for k, v in window.items()})
                window = {}
                while counters["next_log"] <= decisions:
                    counters["next_log"] += settings.log_every
            if (
                settings.eval_every
                and settings.eval_episodes
                and decisions >= counters["next_eval"]
                and decisions < settings.steps
            ):
                with workers.paused():
                    run_evaluation()
                while counters["next_eval"] <= decisions:
                    counters["next_eval"] += settings.eval_every
            if decisions >= counters["next_checkpoint"]:
                while counters["next_checkpoint"] <= decisions:
                    counters["next_checkpoint"] += settings.checkpoint_every
                with workers.paused():
                    checkpoint(step_file=True)
            bar.update(decisions)
        if stop:
            with workers.paused():
                latest = checkpoint(step_file=False)
            workers.stop()
            bar.close(workers.decisions)
            close_sinks()
            draw()
            raise Interrupted(stop[0], latest)
        workers.stop()
        take_reports(0.0)
        if window:
            write("update", workers.decisions, {k: float(np.mean(v)) for k, v in window.items()})
            window = {}
        decisions = workers.decisions
        if settings.eval_episodes and counters["last_eval"] != decisions:
            final_eval = run_evaluation()
        while settings.eval_every and counters["next_eval"] <= decisions:
            counters["next_eval"] += settings.eval_every
        while counters["next_checkpoint"] <= decisions:
            counters["next_checkpoint"] += settings.checkpoint_every
        checkpoint(step_file=True)
        bar.close(decisions)
        close_sinks()
        draw()
        return TrainResult(run_dir, decisions, episodes, final_eval)
    finally:
        workers.stop()
        close_sinks()
        if eval_pool is not None:
            eval_pool.close()
