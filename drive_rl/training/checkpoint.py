"""Checkpoints: one dict of tensors and plain data, written atomically, read with weights_only.

``torch.load(weights_only=True)`` refuses anything but tensors and plain containers, so a file
that holds pickled code cannot run it here; such a file, or any file that is not one of ours, is
refused with one line.
"""

from __future__ import annotations

import io
import os
from pathlib import Path
from typing import Any

from drive_rl.errors import UserError

FORMAT = "drive-rl-checkpoint"
VERSION = 1


def checkpoint_bytes(payload: dict[str, Any]) -> bytes:
    import torch

    buffer = io.BytesIO()
    torch.save({"format": FORMAT, "version": VERSION, **payload}, buffer)
    return buffer.getvalue()


def write_atomic(path: Path, data: bytes) -> None:
    """Temp file beside the target, fsync, ``os.replace``: a reader sees old or new, never half."""
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.tmp-{os.getpid()}")
    with open(tmp, "wb") as f:
        f.write(data)
        f.flush()
        os.fsync(f.fileno())
    os.replace(tmp, path)
    try:  # the rename itself survives a power cut only once the folder is synced too
        fd = os.open(path.parent, os.O_RDONLY)
        try:
            os.fsync(fd)
        finally:
            os.close(fd)
    except OSError:
        pass


def save_checkpoint(paths: list[Path], payload: dict[str, Any]) -> None:
    data = checkpoint_bytes(payload)
    for path in paths:
        write_atomic(path, data)


def load_checkpoint(path: str | Path) -> dict[str, Any]:
    """A checkpoint of ours, or a UserError naming the file; never unpickles code."""
    import torch

    path = Path(path)
    if not path.is_file():
        raise UserError(f"{path}: no such checkpoint file")
    try:
        state = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as error:  # any failure to read it means it is not a checkpoint of ours
        reason = str(error).strip().splitlines()[0] if str(error).strip() else type(error).__name__
        raise UserError(
            f"{path}: not a drive-rl checkpoint (refused to load: {reason[:160]})"
        ) from None
    if not isinstance(state, dict) or state.get("format") != FORMAT:
        raise UserError(f"{path}: not a drive-rl checkpoint")
    if state.get("version") != VERSION:
        raise UserError(
            f"{path}: checkpoint version {state.get('version')!r} is not supported "
            f"(this drive-rl reads version {VERSION})"
        )
    return state
