"""Reading a file the user names (a scenario, a preset, a run's ``config.toml``) with a bound.

A path can name anything: a FIFO (an ``open`` that waits forever for a writer), ``/dev/zero``
(a read that grows memory without end), a directory, a file of gigabytes. A user's small text
file is a regular file of a few kilobytes; anything else is one line naming it, at once.
"""

from __future__ import annotations

import os
import stat
from pathlib import Path

from drive_rl.errors import UserError

TEXT_LIMIT_BYTES = 1 << 20
"""The largest scenario, preset or ``config.toml`` file read [bytes] (shipped ones: < 4 KiB)."""

_KINDS = {
    stat.S_IFIFO: "a FIFO",
    stat.S_IFCHR: "a character device",
    stat.S_IFBLK: "a block device",
    stat.S_IFSOCK: "a socket",
    stat.S_IFDIR: "a directory",
}


def read_user_text(
    path: Path, kind: str, limit_bytes: int = TEXT_LIMIT_BYTES, error: type = UserError
) -> str:
    """The UTF-8 text of ``path`` (without a leading byte-order mark), a regular file of at most
    ``limit_bytes``; otherwise an ``error`` (a ``UserError``) naming the file and what is wrong
    with it. Never blocks: the file is opened non-blocking and checked before a byte is read."""
    try:
        fd = os.open(path, os.O_RDONLY | os.O_NONBLOCK | getattr(os, "O_CLOEXEC", 0))
    except FileNotFoundError:
        raise error(f"{path}: no such {kind}") from None
    except OSError as failure:
        raise error(f"{path}: cannot read: {failure.strerror or failure}") from None
    try:
        mode = os.fstat(fd).st_mode
        if not stat.S_ISREG(mode):
            what = _KINDS.get(stat.S_IFMT(mode), "not a regular file")
            raise error(f"{path}: {what}, not a regular file; give a {kind}")
        with os.fdopen(os.dup(fd), "rb") as stream:
            data = stream.read(limit_bytes + 1)  # one byte more: a file that grew is seen too
    except OSError as failure:
        raise error(f"{path}: cannot read: {failure.strerror or failure}") from None
    finally:
        os.close(fd)
    if len(data) > limit_bytes:
        raise error(f"{path}: larger than {limit_bytes // 1024} KiB, too large for a {kind}")
    try:
        text = data.decode("utf-8")
    except UnicodeDecodeError as failure:
        raise error(
            f"{path}: cannot read: not UTF-8 text ({failure.reason} at byte {failure.start})"
        ) from None
    # a byte-order mark, as Windows editors write one: tomllib reads it as "Invalid statement
    # (at line 1, column 1)"; SUMO's XML readers skip it, so the TOML files do too
    return text.removeprefix("\ufeff")


def check_regular(path: Path, kind: str) -> None:
    """``path`` exists and is a regular file (a FIFO or a device is refused before any read)."""
    try:
        mode = os.stat(path).st_mode
    except FileNotFoundError:
        raise UserError(f"{path}: no such {kind}") from None
    except OSError as failure:
        raise UserError(f"{path}: cannot read: {failure.strerror or failure}") from None
    if not stat.S_ISREG(mode):
        what = _KINDS.get(stat.S_IFMT(mode), "not a regular file")
        raise UserError(f"{path}: {what}, not a regular file; give a {kind}")
