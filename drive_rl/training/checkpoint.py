"""Checkpoints: one dict of tensors and plain data, written atomically, read with weights_only.

``torch.load(weights_only=True)`` refuses anything but tensors and plain containers, so a file
that holds pickled code cannot run it here; such a file, or any file that is not one of ours, is
refused with one line.

A run's checkpoints are ``step-<N>.pt`` and ``latest.pt`` in one folder. A kill can stop a write
between the temp file and the rename: the old file stays whole, the temp file is removed on the
next write (or resume), and a ``step-<N>.pt`` written just before the kill is newer than
``latest.pt``. :func:`newest_checkpoint` therefore picks by decision count and verifies by
loading, falling back to the previous one when the newest does not load.
"""

from __future__ import annotations

import io
import os
import re
import sys
import time
import warnings
from pathlib import Path
from typing import Any

from drive_rl.errors import UserError

FORMAT = "drive-rl-checkpoint"
VERSION = 1
LATEST = "latest.pt"
CHECKPOINT_EVERY_MAX = 5_000
"""The default interval's ceiling [decisions]; a short run's default is a tenth of its budget."""
CHECKPOINT_WALL_S = 300.0
"""A checkpoint is also written once this much wall time passed since the last one [s]: a
killed slow run (SUMO, many vehicles) keeps all but a few minutes of its work."""
_STEP_FILE = re.compile(r"step-(\d+)\.pt")
_TEMP_FILE = re.compile(r"\..+\.tmp-\d+")


def default_checkpoint_every(steps: int) -> int:
    """The interval when none is given: at most 5000 decisions and a tenth of the budget."""
    return max(1, min(CHECKPOINT_EVERY_MAX, steps // 10))


class WallClockDue:
    """Whether ``CHECKPOINT_WALL_S`` passed since the last checkpoint (the loop asks per step)."""

    def __init__(self, every_s: float | None = None) -> None:
        self.every_s = CHECKPOINT_WALL_S if every_s is None else every_s
        self.last = time.monotonic()

    def due(self) -> bool:
        return time.monotonic() - self.last >= self.every_s

    def written(self) -> None:
        self.last = time.monotonic()


def remove_stale_temp_files(folder: Path) -> list[Path]:
    """Remove temp files that a killed write left in ``folder`` (``.NAME.tmp-PID``)."""
    removed = []
    if folder.is_dir():
        for entry in folder.iterdir():
            if _TEMP_FILE.fullmatch(entry.name) and entry.is_file():
                try:
                    entry.unlink()
                    removed.append(entry)
                except FileNotFoundError:
                    pass
    return removed


def checkpoint_bytes(payload: dict[str, Any]) -> bytes:
    import torch

    buffer = io.BytesIO()
    torch.save({"format": FORMAT, "version": VERSION, **payload}, buffer)
    return buffer.getvalue()


def write_atomic(path: Path, data: bytes) -> None:
    """Temp file beside the target, fsync, ``os.replace``: a reader sees old or new, never half."""
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.tmp-{os.getpid()}")
    try:
        with open(tmp, "wb") as f:
            f.write(data)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException as error:  # a full disk: no half-written temp file left to fill it
        tmp.unlink(missing_ok=True)
        if isinstance(error, OSError):
            error.filename = str(path)  # the caller's one line names the file, not the temp
        raise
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
        remove_stale_temp_files(path.parent)  # of a killed write: a full disk keeps them
        write_atomic(path, data)


def load_checkpoint(path: str | Path) -> dict[str, Any]:
    """A checkpoint of ours, or a UserError naming the file; never unpickles code."""
    import torch

    path = Path(path)
    if not path.is_file():
        raise UserError(f"{path}: no such checkpoint file")
    try:
        with warnings.catch_warnings():  # a foreign pickle's protocol warning: refused anyway
            warnings.simplefilter("ignore")
            state = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as error:  # any failure to read it means it is not a checkpoint of ours
        reason = str(error).strip().splitlines()[0] if str(error).strip() else type(error).__name__
        if reason.startswith("Weights only load failed"):  # torch's paragraph, in short
            detail = str(error).partition("WeightsUnpickler error:")[2].strip().splitlines()
            reason = "weights_only refuses anything but tensors and plain data" + (
                f": {detail[0][:100]}" if detail else ""
            )
        if "zip archive" in reason or isinstance(error, EOFError):  # cut short (a copy, a disk)
            reason = reason.partition(". This is an internal miniz error")[0]  # torch's advice
            raise UserError(
                f"{path}: not a drive-rl checkpoint: truncated or damaged ({reason[:120]})"
            ) from None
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


def _decisions(state: dict[str, Any]) -> int:
    loop = state.get("loop")
    return int(loop.get("decisions", -1)) if isinstance(loop, dict) else -1


def newest_checkpoint(folder: Path) -> tuple[Path, dict[str, Any]]:
    """The newest checkpoint in ``folder`` that loads: ``latest.pt`` unless a ``step-<N>.pt`` is
    further on (a kill between the two writes), else the previous complete one. A newer file that
    does not load is named on stderr; none at all is a UserError naming the first refusal."""
    steps = sorted(
        (
            (int(m.group(1)), p)
            for p in folder.glob("step-*.pt")
            if (m := _STEP_FILE.fullmatch(p.name))
        ),
        reverse=True,
    )
    latest = folder / LATEST
    refused: list[tuple[Path, str]] = []
    latest_state: dict[str, Any] | None = None
    if latest.is_file():
        try:
            latest_state = load_checkpoint(latest)
        except UserError as error:
            refused.append((latest, str(error)))
    done = _decisions(latest_state) if latest_state is not None else -1
    found: tuple[Path, dict[str, Any]] | None = None
    for n, path in steps:
        if n <= done:
            break
        try:
            found = path, load_checkpoint(path)
            break
        except UserError as error:
            refused.append((path, str(error)))
    if found is None and latest_state is not None:
        found = latest, latest_state
    if found is None:
        if refused:
            raise UserError(refused[0][1])
        raise UserError(f"{folder}: no checkpoint ({LATEST} or step-<N>.pt)")
    for path, _reason in refused:
        print(
            f"drive-rl: note: {path} is not a complete checkpoint (it does not load); "
            f"using {found[0].name}, the newest that does",
            file=sys.stderr,
        )
    return found


def first_mismatch(expected: Any, given: Any, where: str = "") -> str | None:
    """The first tensor of ``expected`` (a fresh agent's ``state_dict()``) that ``given`` (a
    checkpoint's) lacks or holds in another shape, as ``q.body.2.weight is (16, 16) in the
    checkpoint, (256, 256) in the agent``; None when every one fits. Tensors with no elements
    (an empty replay buffer, which any filled one fits) are not compared."""
    import torch

    if isinstance(expected, torch.Tensor):
        if expected.numel() == 0:
            return None
        if not isinstance(given, torch.Tensor):
            return f"{where} is not a tensor in the checkpoint"
        if tuple(given.shape) != tuple(expected.shape):
            return (
                f"{where} is {tuple(given.shape)} in the checkpoint, "
                f"{tuple(expected.shape)} in the agent"
            )
        return None
    if isinstance(expected, dict):
        for key, value in expected.items():
            inner = f"{where}.{key}" if where else str(key)
            if not isinstance(given, dict) or key not in given:
                if _holds_tensors(value):
                    return f"{inner} is missing from the checkpoint"
                continue
            found = first_mismatch(value, given[key], inner)
            if found is not None:
                return found
    return None


def _holds_tensors(value: Any) -> bool:
    import torch

    if isinstance(value, torch.Tensor):
        return value.numel() > 0
    return isinstance(value, dict) and any(_holds_tensors(v) for v in value.values())


def check_fits(agent: Any, state: dict[str, Any], source: str | Path) -> None:
    """A UserError naming the first mismatched tensor when the checkpoint's agent state does not
    fit ``agent`` (built from the checkpoint's configuration for this scenario)."""
    found = first_mismatch(agent.state_dict(), state)
    if found is not None:
        raise UserError(f"{source}: does not fit the agent built from its configuration: {found}")


def recorded_observation(state: dict[str, Any]) -> Any:
    """The ``ObservationConfig`` a checkpoint records its policy was trained with (``run.py``
    writes it), or None for one written before checkpoints did."""
    import dataclasses

    from drive_rl.config import ObservationConfig

    recorded = state.get("observation")
    if not isinstance(recorded, dict):
        return None
    known = {f.name for f in dataclasses.fields(ObservationConfig)}
    values: dict[str, Any] = dict(OBSERVED_BEFORE_RECORDED)
    values.update(
        (k, tuple(v) if isinstance(v, list) else v) for k, v in recorded.items() if k in known
    )
    return ObservationConfig(**values)


OBSERVED_BEFORE_RECORDED = {"signal_countdown": "next_switch"}
"""Observation keys whose default changed after checkpoints began recording their settings: the
value a checkpoint that does not record the key was trained with (not today's default, or an
old SUMO checkpoint would be evaluated silently on inputs that mean something else)."""


def recorded_decision(state: dict[str, Any]) -> tuple[float, Any] | None:
    """(decision period [s], ``ActionConfig``) a checkpoint records its policy was trained
    with (``run.py`` writes them), or None for one written before checkpoints did."""
    import dataclasses

    from drive_rl.config import ActionConfig

    recorded = state.get("decision")
    if not isinstance(recorded, dict) or not isinstance(recorded.get("action"), dict):
        return None
    known = {f.name for f in dataclasses.fields(ActionConfig)}
    action = ActionConfig(**{k: v for k, v in recorded["action"].items() if k in known})
    return float(recorded["decision_period_s"]), action
