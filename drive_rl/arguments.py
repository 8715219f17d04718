"""Bounds for the command line's values, checked while parsing, before any work starts.

Every number has a range (a seed fits numpy's and torch's 32-bit seeding, a count is positive,
``--envs`` is at most a few workers per core unless ``--force-envs``), and every output path is
probed for writing: a read-only folder is refused now, not after an hour of evaluation. The type
functions raise ``argparse.ArgumentTypeError``, which the CLI prints as one line naming the flag
and the value (exit code 2). Stdlib only (the probe is ``rundir.unwritable``, stdlib too):
``drive-rl --help`` stays fast.
"""

from __future__ import annotations

import argparse
import os
from pathlib import Path

from drive_rl.limits import ENVS_MAX, SEED_MAX

COUNT_MAX = 10**12
"""Steps, episodes and intervals above this are typing mistakes, not budgets."""
ENVS_PER_CORE = 4
"""``--envs`` is at most this many per core (at least 8) unless ``--force-envs``: each env is a
worker process of about 100 MB (``--envs 1000`` once started 70 of them and 7 GB in 8 s)."""
ENVS_HARD_MAX = ENVS_MAX
"""Even with ``--force-envs``."""


def _integer(text: str) -> int:
    try:
        return int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a whole number") from None


def count(text: str) -> int:
    """A positive whole number (steps, episodes, an interval), at most ``COUNT_MAX``."""
    value = _integer(text)
    if not 1 <= value <= COUNT_MAX:
        raise argparse.ArgumentTypeError(f"{value}: must be from 1 to 10^12")
    return value


def count_or_zero(text: str) -> int:
    """A whole number from 0 (0: never, or none) to ``COUNT_MAX``."""
    value = _integer(text)
    if not 0 <= value <= COUNT_MAX:
        raise argparse.ArgumentTypeError(f"{value}: must be from 0 to 10^12")
    return value


def seed(text: str) -> int:
    value = _integer(text)
    if not 0 <= value <= SEED_MAX:
        raise argparse.ArgumentTypeError(f"{value}: a seed must be from 0 to 2^32-1 ({SEED_MAX})")
    return value


def scenario(text: str) -> str:
    """A scenario name, path or comma-separated mix; an empty one is refused (it would otherwise
    read as "no --scenario" and train on the default)."""
    if not text.strip():
        raise argparse.ArgumentTypeError(f"{text!r}: an empty scenario (a name, a path or a list)")
    return text


def envs(text: str) -> int:
    value = _integer(text)
    if not 1 <= value <= ENVS_HARD_MAX:
        raise argparse.ArgumentTypeError(f"{value}: must be from 1 to {ENVS_HARD_MAX}")
    return value


def cores() -> int:
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # not on Linux
        return os.cpu_count() or 1


def envs_limit() -> int:
    return max(8, ENVS_PER_CORE * cores())


def check_envs(n_envs: int | None, forced: bool) -> None:
    """More envs than a few per core only with ``--force-envs``."""
    limit = envs_limit()
    if n_envs is not None and n_envs > limit and not forced:
        raise argparse.ArgumentTypeError(
            f"{n_envs}: more than {limit} envs ({ENVS_PER_CORE} per core on {cores()} cores, "
            "each a worker process of about 100 MB); add --force-envs to start them anyway"
        )


def _probe_folder(path: Path, shown: str) -> None:
    from drive_rl.training.rundir import unwritable

    reason = unwritable(path)
    if reason is not None:
        raise argparse.ArgumentTypeError(f"{shown}: {reason}")


def output_file(text: str) -> str:
    """A file to be written: not a folder, and its folder writable (or creatable)."""
    if not text:
        raise argparse.ArgumentTypeError("an empty path")
    path = Path(text)
    if path.is_dir():
        raise argparse.ArgumentTypeError(f"{text}: is a folder; give a file name")
    _probe_folder(path.parent if str(path.parent) else Path("."), text)
    return text


def output_dir(text: str) -> str:
    """A folder to be written into: writable if it exists, creatable if not."""
    if not text:
        raise argparse.ArgumentTypeError("an empty path")
    path = Path(text)
    if path.exists() and not path.is_dir():
        raise argparse.ArgumentTypeError(f"{text}: is a file, not a folder")
    _probe_folder(path, text)
    return text


def existing_dir_or_file(text: str) -> str:
    """A run directory (or a checkpoint in one) that training writes into again."""
    path = Path(text)
    if not path.exists():
        raise argparse.ArgumentTypeError(f"{text}: no such run directory or checkpoint")
    _probe_folder(path if path.is_dir() else path.parent, text)
    return text
