"""Agent hyperparameters: dataclass defaults, then TOML presets, then ``--set KEY=VALUE``.

Layers, later ones win: ``presets/<agent>.toml``, ``presets/<agent>-<scenario>.toml`` (shipped in
the package), a user's ``--preset FILE``, and ``--set`` flags. Every layer is validated against the
agent's config dataclass: an unknown key or a wrong type names the file (or flag) and the key.
"""

from __future__ import annotations

import tomllib
from pathlib import Path
from typing import Any

from drive_rl.config import build_dataclass
from drive_rl.errors import UserError

PRESETS_DIR = Path(__file__).resolve().parents[1] / "presets"


def read_toml(path: Path, kind: str = "preset file") -> dict[str, Any]:
    """A TOML file's tables; a missing, bad, non-regular or oversized file is one line naming
    it."""
    from drive_rl.user_files import read_user_text

    text = read_user_text(path, kind)  # a regular file of bounded size: no FIFO, no /dev/zero
    try:
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError as error:
        raise UserError(f"{path}: invalid TOML: {error}") from None


def parse_set(item: str) -> tuple[str, Any]:
    """``KEY=VALUE``, VALUE in TOML syntax (``0.5``, ``true``, ``[256, 256]``) or a bare word."""
    key, sep, text = item.partition("=")
    key = key.strip()
    if not sep or not key:
        raise UserError(f"--set {item!r}: expected KEY=VALUE")
    try:
        value = tomllib.loads(f"v = {text.strip()}")["v"]
    except tomllib.TOMLDecodeError:
        value = text.strip()
    return key, value


def _layer(cls: type, data: dict[str, Any], source: Path) -> dict[str, Any]:
    """Validate one layer against ``cls``; its keys with values coerced to the field types."""
    built = build_dataclass(cls, data, source, "")
    return {key: getattr(built, key) for key in data}


def shipped_presets(agent: str, scenario_name: str) -> list[Path]:
    return [
        p
        for p in (PRESETS_DIR / f"{agent}.toml", PRESETS_DIR / f"{agent}-{scenario_name}.toml")
        if p.is_file()
    ]


def resolve_config(
    cls: type,
    agent: str,
    scenario_name: str,
    preset: str | None = None,
    sets: list[str] | tuple[str, ...] = (),
) -> Any:
    """The agent's config dataclass with every layer applied."""
    values: dict[str, Any] = {}
    for path in shipped_presets(agent, scenario_name):
        values.update(_layer(cls, read_toml(path), path))
    if preset is not None:
        path = Path(preset)
        shipped = PRESETS_DIR / f"{preset}.toml"
        if not path.exists() and "/" not in preset and shipped.is_file():  # a shipped name
            raise UserError(
                f"{preset}: no such preset file; the shipped preset of that name is {shipped} "
                "(--preset takes a file; <agent>.toml and <agent>-<scenario>.toml apply by "
                "themselves)"
            )
        values.update(_layer(cls, read_toml(path), path))
    if sets:
        data: dict[str, Any] = {}
        for item in sets:
            key, value = parse_set(item)
            data[key] = value
        values.update(_layer(cls, data, Path("--set")))
    try:
        return cls(**values)
    except TypeError as error:
        raise UserError(f"{agent} config: {error}") from None


def config_from_dict(cls: type, data: dict[str, Any], source: str) -> Any:
    """Rebuild a config from a checkpoint's or a run directory's saved values."""
    return build_dataclass(cls, dict(data), Path(source), "agent")
