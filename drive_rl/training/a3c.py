"""Training A3C: actor-learner processes over shared parameters, as a run's stepper.

A3C cannot go through one ``EpisodeLoop`` stepping every env together: its point is that each
worker steps its own env and learns whenever its own rollout is done. So each worker process
runs the one loop itself, over a pool of one in-process env, with an :class:`A3CWorker` agent
(A2C whose optimiser step lands on the shared parameters, see ``agents/a3c.py``). This process
starts the workers and hands what they report (episodes, update statistics; at the run's
decision count, summed over workers) to the run (``run.Run``), which evaluates, checkpoints,
logs and stops as for every agent; it pauses the workers for an evaluation (one policy) and a
checkpoint (one consistent set of parameters and moments).

Resume: the checkpoint holds the shared network, Adam's moments, the counters and the training
window; the workers start new episodes (generation g + 1 of their seeds). Not bit-reproducible:
see ``agents/a3c.py``. Training episodes are not recorded (evaluation episodes are).

``train.train`` is where an asynchronous agent is handed to :func:`start_asynchronous`.
"""

from __future__ import annotations

import contextlib
import functools
import queue
import signal
import time
from collections.abc import Iterator
from dataclasses import dataclass
from typing import Any

from drive_rl.config import Scenario
from drive_rl.training.forkserver import start_workers_early
from drive_rl.training.local_pool import LocalPool
from drive_rl.training.loop import EpisodeLoop
from drive_rl.training.run import Advance, Run
from drive_rl.training.seeds import train_seed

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
    scenario: Scenario,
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

    torch.set_num_threads(1)
    decisions, stop, paused = channels.decisions, channels.stop, channels.paused
    idle = channels.idle[worker]
    seed = int(train_seed(run_seed, generation * _WORKER_ENV_BASE + worker, 0))  # the agent's
    agent = A3CWorker(
        *env_spaces(scenario), config, seed, shared_net, moments, decisions_total=decisions
    )
    env = generation * _WORKER_ENV_BASE + worker
    pool = LocalPool(scenario, 1, workers=False)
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
        scenario: Scenario,
        config: Any,
        run_seed: int,
        generation: int,
        budget: int,
        start_decisions: int,
    ) -> None:
        import torch.multiprocessing as mp

        from drive_rl.agents.a3c import optimizer_moments

        # forkserver, as the env pools: a worker is forked from a process that imported the
        # simulator already, and inherits none of this one's threads (start_workers_early
        # starts it with the simulator preloaded and stop signals ignored)
        start_workers_early(scenario, 2)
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
                    scenario,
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


class A3CStepper:
    """The actor-learners as a run's stepper (``run.Stepper``): the workers' reports are its
    steps; its state the shared network and moments, the counters and each worker's updates."""

    schedule = "asynchronous"

    def __init__(
        self, agent: Any, workers: _Workers, episodes: int, generation: int, updates: list[int]
    ) -> None:
        self.agent = agent
        self.workers = workers
        self.episodes = episodes
        self.generation = generation
        self.updates = updates  # rollouts each worker applied, over the whole run

    @property
    def decisions(self) -> int:
        return self.workers.decisions

    def advance(self) -> Advance:
        reports = self.workers.reports(0.2)
        self.workers.check_alive()
        return self._advance(reports)

    def finish(self) -> Advance:
        self.workers.stop()
        return self._advance(self.workers.reports(0.0))

    def _advance(self, reports: list[tuple[str, int, dict[str, float]]]) -> Advance:
        out = Advance()
        for kind, worker, values in reports:
            if kind == "episode":
                line = {"episode": self.episodes, "worker": worker, **values}
                out.episodes.append((self.workers.decisions, line))
                self.episodes += 1
            else:
                self.updates[worker] += 1
                out.stats.append(values)
        return out

    def paused(self) -> contextlib.AbstractContextManager[None]:
        return self.workers.paused()

    def checkpoint_state(self) -> tuple[dict[str, Any], dict[str, Any]]:
        decisions = self.workers.decisions
        self.agent.decisions, self.agent.updates = decisions, sum(self.updates)
        loop = {
            "decisions": decisions,
            "episodes": self.episodes,
            "generation": self.generation,
            "worker_updates": list(self.updates),
        }
        return self.agent.state_dict(), loop

    def take_restarts(self) -> list[dict[str, Any]]:
        return []  # a worker that dies ends the run (check_alive)

    def close(self) -> None:
        self.workers.stop()


def start_asynchronous(run: Run) -> A3CStepper:
    """The shared agent (restored from the checkpoint, if any) and its actor-learners."""
    from drive_rl.agents.a3c import A3C
    from drive_rl.env.driving_env import env_spaces

    settings, config, resume = run.settings, run.agent_config, run.resume
    agent = A3C(*env_spaces(run.scenario), config, settings.seed)
    start, episodes, generation = 0, 0, 0
    updates = [0] * config.workers
    if resume is not None:
        agent.load_state_dict(resume["agent_state"])
        start = int(resume["loop"]["decisions"])
        episodes = int(resume["loop"]["episodes"])
        generation = int(resume["loop"]["generation"]) + 1
        saved = [int(u) for u in resume["loop"]["worker_updates"]]
        updates[: len(saved)] = saved[: len(updates)]
    agent.share_memory()
    workers = _Workers(
        agent, run.scenario, config, settings.seed, generation, settings.steps, start
    )
    return A3CStepper(agent, workers, episodes, generation, updates)
