"""Stop signals of a training run: SIGTERM and the first Ctrl-C ask for a clean stop.

The run checks the flag after each step, writes a checkpoint and raises :class:`Interrupted`;
a second Ctrl-C aborts at once.
"""

from __future__ import annotations

import contextlib
import signal
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any


class Interrupted(Exception):
    """Training stopped by a signal after writing its checkpoint; ``checkpoint`` None: stopped
    while starting, when there was nothing new to save (a run that never wrote a checkpoint
    starts again from its ``config.toml`` with ``--resume``; see ``train.unstarted_run``)."""

    def __init__(self, signal_name: str, checkpoint: Path | None) -> None:
        super().__init__(f"{signal_name}: stopped; checkpoint {checkpoint}")
        self.signal_name = signal_name
        self.checkpoint = checkpoint


@contextmanager
def stop_on_signals() -> Iterator[list[str]]:
    """SIGTERM and the first Ctrl-C set a flag the run checks after each step."""
    stop: list[str] = []
    previous = {}

    def handler(signum: int, frame: Any) -> None:
        if signum == signal.SIGINT and stop:
            raise KeyboardInterrupt  # a second Ctrl-C: abort without waiting
        stop.append(signal.Signals(signum).name)

    for sig in (signal.SIGINT, signal.SIGTERM):
        # outside the main thread there are no handlers and so no graceful stop
        with contextlib.suppress(ValueError):
            previous[sig] = signal.signal(sig, handler)
    try:
        yield stop
    finally:
        for sig, old in previous.items():
            signal.signal(sig, old)


@contextmanager
def stopped_if_signalled(stop: list[str]) -> Iterator[None]:
    """Starting failed after a stop signal arrived: taken for the signal's doing (one that
    reached a process the pool starts), so a stop, not an error; nothing was trained since the
    last checkpoint, if any. (The pool's own processes ignore the signals from birth, see
    ``forkserver_signals``: this is the net under that.)"""
    try:
        yield
    except Exception:
        if stop:
            raise Interrupted(stop[0], None) from None
        raise
