"""Joining a Ray cluster, or starting a private one on this machine, for ``--ray``; and the
signals that end a long wait on it.

Ray is an optional dependency (``pip install drive-rl[ray]``), imported only here and in
``ray_pool.py``, when used.
"""

from __future__ import annotations

import contextlib
import logging
import os
import signal
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

from drive_rl.errors import UserError

_head: str | None = None
"""HOST:PORT of the head's GCS as :func:`connect` reached it."""


def connect(address: str | None) -> None:
    """Join a Ray cluster (``auto``, ``HOST:PORT`` or ``ray://HOST:PORT``), or, with no address
    (``local``), start one on this machine bound to 127.0.0.1. Once per process.

    Told ``_node_ip_address="127.0.0.1"``, Ray 2.60 still names its node by the machine's own
    address and its servers listen on every interface, unless ``RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER``
    is 0 (as on macOS: one node, every Ray process on loopback). A private cluster is one node,
    so it is set (a value the user set stays) before Ray is imported; a Ray this process imported
    before keeps its own setting."""
    if address in (None, "", "local"):
        os.environ.setdefault("RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER", "0")
    try:
        import ray
    except ImportError:
        raise UserError("--ray: Ray is not installed; pip install 'drive-rl[ray]'") from None
    if ray.is_initialized():
        return
    quiet = {"log_to_driver": False, "logging_level": logging.WARNING}
    try:
        if address in (None, "", "local"):
            # its "token authentication is enabled" warning: the private cluster's own business
            logging.getLogger("ray._private.authentication").setLevel(logging.ERROR)
            ray.init(
                address="local",
                include_dashboard=False,
                _node_ip_address="127.0.0.1",
                _temp_dir=_private_ray_folder(),
                **quiet,  # type: ignore[arg-type]
            )
        else:
            ray.init(address=address, **quiet)  # type: ignore[arg-type]
        _remember_head(address)
    except (ConnectionError, RuntimeError, ValueError) as error:
        first = str(error).strip().splitlines()[0] if str(error).strip() else type(error).__name__
        hint = ""
        if "token" in str(error).lower():
            hint = " (copy the head's token file, see docs/cluster.md, and set RAY_AUTH_MODE=token)"
        raise UserError(f"--ray {address}: cannot join the Ray cluster: {first}{hint}") from None


def _remember_head(address: str | None) -> None:
    """The head as this process reached it, for :func:`check_head`: Ray names its node by the
    machine's address even when told 127.0.0.1, and a private cluster's GCS listens on
    loopback too. Through Ray Client (``ray://``) no GCS address is known: nothing is checked."""
    global _head, _lost
    _lost = None
    if address is not None and "://" in address:
        return
    import ray

    gcs = ray.get_runtime_context().gcs_address
    if address in (None, "", "local"):
        _head = f"127.0.0.1:{gcs.rpartition(':')[2]}"
    elif address == "auto":
        _head = gcs
    else:
        _head = address
    start_head_watch(_head)


def start_head_watch(address: str, connected: Callable[[], bool] | None = None) -> None:
    """Watch the head at ``address`` from a daemon thread (:func:`_watch_head`) while
    ``connected()`` (by default: while this process is still joined to Ray, and to no other
    head since)."""
    import threading

    global _watches
    _watches += 1
    if connected is None:
        import ray

        connected = ray.is_initialized
    threading.Thread(
        target=_watch_head, args=(address, _watches, connected), name="drive-rl ray head watch",
        daemon=True,
    ).start()  # fmt: skip


HEAD_WATCH_S = 1.0
"""How often the head's watch connects to its GCS port [s]."""
HEAD_MISSES = 2
"""Connections refused (or timed out) in a row after which the head counts as lost."""
HEAD_STOP_WITHIN_S = 15.0
"""After the head is lost, how long the main thread has to stop the run in its one line before
the watch ends the process itself, with that line and exit code 2 [s]."""

_lost: str | None = None
"""The one line of a lost head, once it was seen lost (by :func:`check_head` or the watch)."""
_watches = 0  # the watches started: an older one ends itself


def check_head(timeout_s: float = 2.0) -> None:
    """Stop the run in one line when the cluster's head (its GCS) cannot be reached. Ray itself
    waits 60 s for a lost head, then ends the whole process with a C++ log line and exit code
    1; a pool that asks this when an actor fails stops first, with its checkpoints intact."""
    if _head is None:
        return
    if _lost is None and not _answers(_head, timeout_s):
        _mark_lost(_head)
    raise_if_head_lost()


def raise_if_head_lost() -> None:
    """The lost head's one line (a :class:`UserError`) once the head was seen lost; free."""
    if _lost is not None:
        raise UserError(_lost)


def _answers(address: str, timeout_s: float) -> bool:
    import socket

    host, _, port = address.rpartition(":")
    try:
        with socket.create_connection((host, int(port)), timeout=timeout_s):
            return True
    except (OSError, ValueError):
        return False


def _mark_lost(address: str) -> None:
    global _lost
    _lost = (
        f"--ray: the Ray head {address} does not answer (stopped, or its machine lost); "
        "stopping (resume from the last checkpoint with drive-rl train --resume)"
    )


def _watch_head(address: str, watch: int, connected: Callable[[], bool]) -> None:
    """A daemon thread's loop: connect to the head every ``HEAD_WATCH_S``; once it is lost,
    give the main thread ``HEAD_STOP_WITHIN_S`` to stop the run in its line, or end the process.

    The pool's own checks (:func:`raise_if_head_lost` in every wait, :func:`check_head` at an
    actor's failure) stop a run within seconds where it waits on Ray. This covers the rest:
    a main thread held up anywhere else would otherwise be ended by Ray's core worker 60 s
    after the loss, with a C++ line and exit code 1 (seen once in CI, where is not known).
    Nothing written is lost by the hard exit: metrics.jsonl is flushed line by line and
    checkpoints are written whole (a file renamed into place), so the last one resumes.
    """
    import sys

    from drive_rl.errors import ONE_LINE_PRINTED
    from drive_rl.limits import EXIT_USER_ERROR

    misses = 0
    while _lost is None:
        time.sleep(HEAD_WATCH_S)
        if watch != _watches or not connected():
            return  # this process left that cluster (ray.shutdown, another head joined)
        misses = 0 if _answers(address, HEAD_WATCH_S) else misses + 1
        if misses >= HEAD_MISSES and _lost is None:
            _mark_lost(address)
    if ONE_LINE_PRINTED.wait(HEAD_STOP_WITHIN_S):
        return  # the main thread stopped the run in its line: its exit is under way
    print(f"drive-rl: error: {_lost}", file=sys.stderr, flush=True)
    os._exit(EXIT_USER_ERROR)


def _private_ray_folder() -> str:
    """A private Ray's own temporary folder, with the token of its token authentication in it,
    removed when this process exits.

    Ray 2.60 starts a local cluster with token authentication and, when no token exists, writes
    one into ``~/.ray/auth_token`` without saying so; a private cluster needs no token that
    outlives it, and a user's home is not ours to write. Its sessions and logs go here too,
    not under the machine's shared ``/tmp/ray``. (A short path: Ray's sockets live under it.)
    """
    import atexit
    import secrets
    import tempfile

    folder = Path(tempfile.mkdtemp(prefix="drive-rl-ray-"))
    token = folder / "auth_token"
    token.touch(mode=0o600)
    token.write_text(secrets.token_hex(32), encoding="ascii")
    # (RAY_AUTH_MODE stays as it is: unset, ray.init turns token mode on itself, in this
    # process's cached config too, which an environment variable set now would not reach)
    os.environ["RAY_AUTH_TOKEN_PATH"] = str(token)
    os.environ.pop("RAY_AUTH_TOKEN", None)  # (it would win over the file)
    atexit.register(_remove_private_ray, folder)
    return str(folder)


def _remove_private_ray(folder: Path) -> None:
    """At exit: stop the private Ray, then remove its folder (its last processes may still
    write a moment after ``shutdown``: removed again until it stays gone, at most 5 s)."""
    import shutil

    import ray

    ray.shutdown()
    deadline = time.monotonic() + 5.0
    while folder.exists() and time.monotonic() < deadline:
        shutil.rmtree(folder, ignore_errors=True)
        time.sleep(0.2)


class WaitEnded(Exception):
    """SIGTERM or Ctrl-C while the pool waits for its actors to be placed."""


@contextlib.contextmanager
def signals_end_the_wait() -> Iterator[list[int]]:
    """For a wait of minutes (actors not placed yet): SIGTERM and SIGINT first run the handler
    that was there (train's, which marks the run as stopping), then are noted in the list this
    yields, for the waiting loop to end within its next second. (Raising in the handler would
    land inside Ray's wait, which turns it into a SystemError.) Outside the main thread there
    are no handlers: nothing is noted."""
    previous: dict[int, Any] = {}
    noted: list[int] = []

    def handler(signum: int, frame: Any) -> None:
        before = previous.get(signum)
        if callable(before):
            before(signum, frame)
        noted.append(signum)

    try:
        for sig in (signal.SIGTERM, signal.SIGINT):
            previous[sig] = signal.signal(sig, handler)
    except ValueError:
        pass
    try:
        yield noted
    finally:
        for number, old in previous.items():
            signal.signal(number, old)


def first_line(error: BaseException) -> str:
    """An error's first line, at most 120 characters (Ray's errors run to pages)."""
    text = str(error).strip()
    return text.splitlines()[0][:120] if text else type(error).__name__
