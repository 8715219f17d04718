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
from collections.abc import Iterator
from pathlib import Path
from typing import Any

from drive_rl.errors import UserError

_head: str | None = None
"""HOST:PORT of the head's GCS as :func:`connect` reached it."""


def connect(address: str | None) -> None:
    """Join a Ray cluster (``auto``, ``HOST:PORT`` or ``ray://HOST:PORT``), or, with no address
    (``local``), start one on this machine bound to 127.0.0.1. Once per process."""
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
    global _head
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


def check_head(timeout_s: float = 2.0) -> None:
    """Stop the run in one line when the cluster's head (its GCS) cannot be reached. Ray itself
    waits 60 s for a lost head, then ends the whole process with a C++ log line and exit code
    1; a pool that asks this when an actor fails stops first, with its checkpoints intact."""
    import socket

    if _head is None:
        return
    address = _head
    host, _, port = address.rpartition(":")
    try:
        with socket.create_connection((host, int(port)), timeout=timeout_s):
            return
    except (OSError, ValueError):
        raise UserError(
            f"--ray: the Ray head {address} does not answer (stopped, or its machine lost); "
            "stopping (resume from the last checkpoint with drive-rl train --resume)"
        ) from None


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
