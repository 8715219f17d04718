"""The run directory: resolved config, metrics.jsonl, checkpoints, evaluation JSON, recordings.

``runs/<scenario>-<agent>-s<seed>-<YYYYmmdd-HHMMSS>/`` holds ``config.toml``, ``metrics.jsonl``
(one JSON object per line, appended and flushed), ``checkpoints/step-<N>.pt`` and ``latest.pt``,
``eval/step-<N>.json``, ``episodes/*.rrd``, ``train.rrd`` and ``learning_curve.png``.
"""

from __future__ import annotations

import json
import math
import time
from pathlib import Path
from typing import Any

from drive_rl.errors import UserError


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
    path.mkdir(parents=True, exist_ok=True)
    return path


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
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(_json_safe(data), indent=2) + "\n", encoding="utf-8")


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


def truncate_metrics(path: Path, step: int) -> None:
    """On resume: drop lines written after the checkpoint (a killed run may have left some)."""
    if not path.is_file():
        return
    lines = path.read_text(encoding="utf-8").splitlines(keepends=True)
    kept = []
    for line in lines:
        try:
            if json.loads(line).get("step", 0) <= step:
                kept.append(line)
        except json.JSONDecodeError:
            continue  # a line cut by a kill
    if len(kept) != len(lines):
        path.write_text("".join(kept), encoding="utf-8")
