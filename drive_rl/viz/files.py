"""Writing output files so that a reader (or a run killed half-way) never sees a torn one."""

from __future__ import annotations

import os
from pathlib import Path


def write_atomic(path: Path, data: bytes, *, fsync: bool = False) -> None:
    """Write ``data`` to ``path`` so that a reader sees the old file, or the whole new one.

    ``os.replace`` is atomic on POSIX; ``fsync`` also survives a power cut (slower)."""
    tmp = path.with_name(f".{path.name}.tmp-{os.getpid()}")
    try:
        with open(tmp, "wb") as file:
            file.write(data)
            if fsync:
                file.flush()
                os.fsync(file.fileno())
        os.replace(tmp, path)
    except OSError as error:  # a full disk: the one line names the file meant, not the temp
        error.filename = str(path)
        raise
    finally:
        if tmp.exists():
            tmp.unlink()
