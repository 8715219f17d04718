"""Starting the env workers' forkserver: the signals blocked while it starts, the simulator
imported once in it, so that every worker starts in milliseconds and ignores stop signals from
birth (see ``forkserver_signals``)."""

from __future__ import annotations

import signal

from drive_rl.config import Scenario


def uses_workers(scenario: Scenario, n_envs: int) -> bool:
    """Whether a pool of ``n_envs`` puts its envs in worker processes: several envs, and SUMO
    always (libsumo runs one simulation per process)."""
    return n_envs > 1 or scenario.backend == "sumo"


def start_workers_early(scenario: Scenario, n_envs: int) -> None:
    """Start the forkserver now where a pool of ``n_envs`` will need it: it imports the
    simulator (about a second for highway-env) on another core while the caller builds its
    agent (torch's first optimizer imports for about as long), instead of after."""
    if uses_workers(scenario, n_envs):
        preload_in_forkserver(scenario.backend)


def preload_in_forkserver(backend: str) -> None:
    """What the forkserver imports before it forks any worker (no effect once it runs): first
    ``forkserver_signals``, so that every worker ignores SIGINT and SIGTERM from birth; then the
    env's modules, so that a worker starts in milliseconds instead of importing the simulator
    itself (highway-env: about a second each, and the pool's groups start one after another)."""
    import multiprocessing

    from drive_rl.traffic.factory import worker_preload

    modules = ["drive_rl.training.forkserver_signals"]
    simulator = worker_preload(backend)
    if simulator:
        modules += [
            "__main__",  # a worker that finds the main module loaded does not import it again
            "drive_rl.training.worker_env",
            "drive_rl.env.driving_env",
            *simulator,
        ]
    multiprocessing.get_context("forkserver").set_forkserver_preload(modules)
    _start_forkserver()


def _start_forkserver() -> None:
    """Start the forkserver now (if it is not running) with SIGINT and SIGTERM blocked in it
    from its first instruction until ``forkserver_signals`` ignores them. Here they are blocked
    only for the moment of the spawn: one that arrives then waits and is handled right after."""
    from multiprocessing import forkserver, resource_tracker

    # the forkserver starts the resource tracker first, unblocking both signals when it has:
    # started already, it leaves the mask alone
    resource_tracker.ensure_running()
    stop_signals = {signal.SIGINT, signal.SIGTERM}
    previous = signal.pthread_sigmask(signal.SIG_BLOCK, stop_signals)
    try:
        forkserver.ensure_running()
    finally:
        signal.pthread_sigmask(signal.SIG_SETMASK, previous)
