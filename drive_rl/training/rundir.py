"""The run directory: resolved config, metrics.jsonl, checkpoints, evaluation JSON, recordings.

``runs/<scenario>-<agent>-s<seed>-<YYYYmmdd-HHMMSS>/`` holds ``config.toml``, ``metrics.jsonl``
(one JSON object per line, appended and flushed), ``checkpoints/step-<N>.pt`` and ``latest.pt``,
``eval/step-<N>.json``, ``episodes/*.rrd``, ``train.rrd`` and ``learning_curve.png``.

``config.toml`` is what a user reads and may edit; the checkpoint holds the configuration that
training actually continues with. On ``--resume`` and ``eval`` the two must agree: an edit, a
broken or a missing file is refused in one line naming the key (:func:`check_run_config`), and
drive-rl never rewrites the user's file to make them agree.
"""

from __future__ import annotations

import json
import math
import tempfile
import time
import tomllib
from collections.abc import Collection
from pathlib import Path
from typing import Any

from drive_rl.errors import UserError

CONFIG = "config.toml"
RESUME_FLAGS = ("steps", "checkpoint_every", "eval_every", "eval_episodes", "record_every")
"""[run] keys that ``--resume`` may change with a flag (``--steps`` ...)."""
NOT_FOR_EVAL = (*RESUME_FLAGS, "log_every")
"""[run] keys that do not change what ``eval`` runs: they may differ from the checkpoint's."""


def unwritable(path: Path) -> str | None:
    """Why nothing can be written at ``path`` (a folder, made later if missing), or None: a
    file is created and removed in its nearest existing folder, the only test that also
    sees read-only file systems and permissions as they are."""
    folder = path
    while not folder.exists() and folder.parent != folder:
        folder = folder.parent
    if not folder.is_dir():
        return f"{folder} is not a folder"
    try:
        with tempfile.TemporaryFile(dir=folder):
            pass
    except OSError as error:
        return f"cannot write in {folder} ({error.strerror or error})"
    return None


def check_writable(path: Path, what: str) -> None:
    """A UserError now where ``what`` could not be written at ``path`` later."""
    reason = unwritable(path)
    if reason is not None:
        raise UserError(f"{what}: {reason}")


def new_run_dir(out: str | None, scenario: str, agent: str, seed: int) -> Path:
    """A fresh run directory; an existing non-empty one is refused (never overwrite output)."""
    if out is None:
        stamp = time.strftime("%Y%m%d-%H%M%S")
        path = Path("runs") / f"{scenario}-{agent}-s{seed}-{stamp}"
        suffix = 1
        while path.exists():
            suffix += 1
            path = Path("runs") / f"{scenario}-{agent}-s{seed}-{stamp}-{suffix}"
    else:
        path = Path(out)
        if path.exists() and (not path.is_dir() or any(path.iterdir())):
            raise UserError(
                f"{path}: already exists and is not empty (continue it with "
                "--resume, or choose another --out)"
            )
    try:
        path.mkdir(parents=True, exist_ok=True)
    except OSError as error:
        raise UserError(f"{path}: cannot create the run directory ({error.strerror})") from None
    return path


_WRITTEN_AT_THE_START = ("config.toml", "metrics.jsonl", "train.rrd", "learning_curve.png")


def discard_unstarted(run_dir: Path) -> bool:
    """Remove a fresh run directory whose start was refused before its first decision (what
    drive-rl wrote into it, then the folder, and ``runs/`` if that is left empty), so that a
    mistake leaves nothing behind. Once anything was trained or recorded (a metrics line, an
    episode, a checkpoint) or the folder holds anything else, it is kept. Whether it went."""
    if not run_dir.is_dir() or (run_dir / "checkpoints").exists():
        return False
    metrics = run_dir / "metrics.jsonl"
    episodes = run_dir / "episodes"
    if (metrics.is_file() and metrics.stat().st_size > 0) or (
        episodes.exists() and (not episodes.is_dir() or any(episodes.iterdir()))
    ):
        return False
    names = {entry.name for entry in run_dir.iterdir()} - {"episodes"}
    if not names <= set(_WRITTEN_AT_THE_START):
        return False
    for name in names:
        (run_dir / name).unlink()
    if episodes.exists():
        episodes.rmdir()
    run_dir.rmdir()
    parent = run_dir.parent
    if parent.name == "runs" and not any(parent.iterdir()):
        parent.rmdir()
    return True


def _toml_value(value: Any) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, int):
        return str(value)
    if isinstance(value, float):
        if math.isnan(value):
            return "nan"
        if math.isinf(value):
            return "inf" if value > 0 else "-inf"
        return repr(value)
    if isinstance(value, str):
        return json.dumps(value)  # a JSON string is a valid TOML basic string
    if isinstance(value, list | tuple):
        return "[" + ", ".join(_toml_value(v) for v in value) + "]"
    if value is None:
        raise ValueError("TOML has no null")
    raise TypeError(f"cannot write {value!r} as TOML")


def write_config(path: Path, tables: dict[str, dict[str, Any]]) -> None:
    """A small TOML writer for flat tables of scalars and lists (tomllib only reads)."""
    lines: list[str] = []
    for table, values in tables.items():
        lines.append(f"[{table}]")
        for key, value in values.items():
            if value is not None:
                lines.append(f"{key} = {_toml_value(value)}")
        lines.append("")
    path.write_text("\n".join(lines), encoding="utf-8")


def _json_safe(value: Any) -> Any:
    """JSON has no inf/nan: write them as null (e.g. min_ttc_s when nothing was ahead)."""
    if isinstance(value, float) and not math.isfinite(value):
        return None
    if isinstance(value, dict):
        return {k: _json_safe(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_json_safe(v) for v in value]
    return value


def write_json(path: Path, data: Any) -> None:
    """Atomically: a full disk leaves no empty or half file (which a rerun would refuse as
    existing), and the error names ``path``."""
    from drive_rl.training.checkpoint import write_atomic

    write_atomic(path, (json.dumps(_json_safe(data), indent=2) + "\n").encode("utf-8"))


class JsonlSink:
    """``metrics.jsonl``: one line per record, flushed at once so a killed run keeps every line."""

    def __init__(self, path: Path) -> None:
        self.path = path
        self._file = open(path, "a", encoding="utf-8")  # noqa: SIM115 (kept open for the run)

    def write(self, kind: str, step: int, values: dict[str, float]) -> None:
        record = {"kind": kind, "step": step, **values}
        self._file.write(json.dumps(_json_safe(record)) + "\n")
        self._file.flush()

    def close(self) -> None:
        self._file.close()


def metrics_records(path: Path) -> list[int]:
    """The steps of the records a run's ``metrics.jsonl`` holds (none without one), each line
    checked to be one drive-rl wrote: a JSON object with a ``kind`` and an integer ``step``.
    Only a last line without its newline may be cut (a kill while writing it); any other line
    that is not a record is a UserError naming the file and the line, before a resume touches
    the file."""
    from drive_rl.user_files import check_regular

    if not path.exists():
        return []
    check_regular(path, "metrics file")
    try:
        text = path.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as error:
        raise UserError(f"{path}: cannot read: {error}; restore it from a copy") from None
    lines = text.splitlines(keepends=True)
    steps: list[int] = []
    for number, line in enumerate(lines, 1):
        try:
            record = json.loads(line)
        except json.JSONDecodeError:
            record = None
        if (
            isinstance(record, dict)
            and isinstance(record.get("kind"), str)
            and type(record.get("step")) is int
        ):
            steps.append(record["step"])
            continue
        if number == len(lines) and not line.endswith("\n"):
            continue  # cut by a kill: dropped with the lines after the checkpoint
        shown = line.strip()[:40]
        raise UserError(
            f"{path} line {number}: {shown!r} is not a record drive-rl wrote; remove the line "
            "or restore the file, then resume"
        )
    return steps


def truncate_metrics(path: Path, step: int, evaluated_to: int | None = None) -> None:
    """On resume: drop lines written after the checkpoint (a killed run may have left some),
    and ``eval`` lines after ``evaluated_to``, its last evaluation (the final one's line
    written, then a kill before the checkpoint that records it: the resume evaluates again)."""
    if not path.is_file():
        return
    lines = path.read_text(encoding="utf-8").splitlines(keepends=True)
    kept = []
    for line in lines:
        try:
            record = json.loads(line)
            at = record.get("step", 0)
            if at <= step and not (
                evaluated_to is not None and record.get("kind") == "eval" and at > evaluated_to
            ):
                kept.append(line)
        except json.JSONDecodeError:
            continue  # a line cut by a kill
    if len(kept) != len(lines):
        path.write_text("".join(kept), encoding="utf-8")


# --- a run's config.toml against its checkpoint -------------------------------------------------
def named_run(path: Path) -> Path:
    """The run a path names: RUN for ``RUN/checkpoints`` (the folder named instead of the run:
    the run, for eval and train --resume alike), else the path itself."""
    if path.is_dir() and path.name == "checkpoints" and not (path / "checkpoints").is_dir():
        return path.parent
    return path


def run_checkpoint(
    target: str | Path, may_differ: Collection[str] = ()
) -> tuple[Path, Path, dict[str, Any]]:
    """``(run directory, checkpoint file, checkpoint)`` for a run directory (its newest complete
    checkpoint; its ``checkpoints/`` folder named instead: the same) or a checkpoint file in one's
    ``checkpoints/``, with the run's ``config.toml``
    checked against it (``may_differ``: [run] keys it may hold other values for). A file's
    run directory without a ``config.toml`` is accepted: the checkpoint alone decides."""
    from drive_rl.training.checkpoint import load_checkpoint, newest_checkpoint

    path = named_run(Path(target))
    if path.is_dir():
        folder = path / "checkpoints"
        if not folder.is_dir():
            raise UserError(f"{path}: not a run directory with a checkpoint (no checkpoints/)")
        checkpoint, state = newest_checkpoint(folder)
        check_run_config(path, state, checkpoint, may_differ, required=True)
        return path, checkpoint, state
    state = load_checkpoint(path)
    run_dir = path.parent.parent
    if path.parent.name == "checkpoints":
        check_run_config(run_dir, state, path, may_differ, required=False)
    return run_dir, path, state


def same_value(a: Any, b: Any) -> bool:
    """Equal as a config value: lists and tuples alike, 1 and 1.0 alike, True only as True."""
    if isinstance(a, list | tuple) and isinstance(b, list | tuple):
        return len(a) == len(b) and all(same_value(x, y) for x, y in zip(a, b, strict=True))
    if isinstance(a, bool) or isinstance(b, bool):
        return a is b
    if isinstance(a, int | float) and isinstance(b, int | float):
        return a == b or (math.isnan(a) and math.isnan(b))
    return bool(a == b)


def refuse_another_run(
    run_dir: Path, differs: list[tuple[str, Any, Any]], whose: str, command: str
) -> None:
    """A run found where ``command`` (a sweep, a benchmark) puts one of its own must be that
    one: the first ``(key, held, wanted)`` whose values differ is a UserError naming both."""
    for key, held, wanted in differs:
        if not same_value(held, wanted):
            raise UserError(
                f"{run_dir}: trained with {key} = {held!r}, {whose} has {key} = "
                f"{wanted!r}; give the {command} another --out"
            )


def check_run_config(
    run_dir: Path,
    state: dict[str, Any],
    checkpoint: Path,
    may_differ: Collection[str] = (),
    *,
    required: bool = True,
) -> None:
    """``run_dir/config.toml`` holds the checkpoint's [run] settings and [agent] configuration;
    otherwise a UserError naming the key, the two values and how to go on."""
    config = run_dir / CONFIG
    restore = (
        f"restore it, or remove it and give the checkpoint file itself ({checkpoint}), "
        "which holds the run's configuration"
    )
    if not config.is_file():
        if required:
            raise UserError(
                f"{config}: missing; give the checkpoint file itself ({checkpoint}) to go on "
                "with the configuration it holds"
            )
        return
    from drive_rl.user_files import read_user_text

    try:
        tables = tomllib.loads(read_user_text(config, "run configuration"))
    except UserError as error:
        raise UserError(f"{error}; {restore}") from None
    except tomllib.TOMLDecodeError as error:
        raise UserError(f"{config}: invalid TOML ({error}); {restore}") from None
    expected = {"run": state.get("settings") or {}, "agent": state.get("agent_config") or {}}
    for table in tables:
        if table not in expected:
            raise UserError(f"{config}: unknown table [{table}] (known: [run], [agent]); {restore}")
    for table, values in expected.items():
        given = tables.get(table)
        if not isinstance(given, dict):
            raise UserError(f"{config}: no [{table}] table; {restore}")
        for key in given:
            if key not in values:
                raise UserError(f"{config}: unknown key {table}.{key}; {restore}")
        for key, value in values.items():
            if table == "run" and key in may_differ:
                continue
            if value is None and key not in given:
                continue  # TOML has no null: written as an absent key
            if key not in given:
                raise UserError(
                    f"{config}: {table}.{key} is missing (the checkpoint {checkpoint.name} has "
                    f"{_shown(value)}); put it back"
                )
            if value is None or not same_value(given[key], value):
                if table == "run" and key in RESUME_FLAGS:
                    flag = "--" + key.replace("_", "-")
                    how = f"pass {flag} {_shown(given[key])} to use it, or put back {_shown(value)}"
                else:
                    how = (
                        f"put back {key} = {_shown(value)}; a change of it needs a new run "
                        "(drive-rl does not rewrite config.toml)"
                    )
                raise UserError(
                    f"{config}: {table}.{key} = {_shown(given[key])} differs from the "
                    f"checkpoint {checkpoint.name} ({_shown(value)}); {how}"
                )


def _shown(value: Any) -> str:
    try:
        return _toml_value(value)
    except (TypeError, ValueError):
        return repr(value)
