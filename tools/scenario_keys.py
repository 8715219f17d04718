"""Write docs/scenario-keys.md: every ``scenario.toml`` key with its type, default, range and unit,
read from the config dataclasses of ``drive_rl/config.py`` (their field docstrings included).

    .venv/bin/python tools/scenario_keys.py          # rewrite docs/scenario-keys.md
    .venv/bin/python tools/scenario_keys.py --check  # exit 1 if it is out of date (the tests)
"""

from __future__ import annotations

import argparse
import ast
import dataclasses
import inspect
import math
import re
import sys
import typing
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))
TARGET = REPO / "docs" / "scenario-keys.md"

HEADER = """# Scenario keys

Every key of a scenario file (`scenarios/NAME.toml` or `scenarios/NAME/scenario.toml`), by
section. An unknown or mistyped key, or a value out of range, is refused where the file is read,
naming the file and the key. Paths are relative to the scenario's folder and must stay inside it.
Units are in the key names (`_s`, `_m`, `_mps`, `_mps2`) and in brackets. Generated from
`drive_rl/config.py` by `tools/scenario_keys.py`; do not edit by hand.

## Top level

| key | type | default | range | meaning |
| --- | --- | --- | --- | --- |
| `name` | string | (required) | | the scenario's name, as `--scenario` takes it |
| `backend` | string | (required) | `highway`, `sumo` | which simulator runs it |
| `description` | string | `""` | | one line for `drive-rl scenario list` |
"""

SECTION_NOTES = {
    "episode": "How long an episode runs and how often the policy decides.",
    "observation": "What the policy sees (`env/observation.py`); parts can be left out.",
    "reward": "Weights of the named reward terms (`env/reward.py`); the terms are in "
    '`info["rewards"]`.',
    "safety": "The rule-based safety shield (`env/safety.py`).",
    "outcomes": "How an episode ends and what counts as success (`env/outcomes.py`).",
    "highway": "highway-env backend only.",
    "sumo": "SUMO backend only. Exactly one of `sumocfg`, `net`, `nodes` + `edges`, "
    "`[sumo.generate]`; exactly one of `ego_route`, `ego_edges`, `ego_start_edge` (none with "
    "`[sumo.generate]`).",
    "sumo.generate": "Generated networks, one per map seed (`traffic/generated.py`, "
    "docs/generated-maps.md). A mix file instead holds only `name`, `description` and `[mix]` "
    "with `scenarios` (names, or paths relative to the file) and `weights` (default equal).",
}


def field_docs(cls: type) -> dict[str, str]:
    """The docstring under each field of a dataclass, from its source."""
    tree = ast.parse(inspect.getsource(cls))
    body = tree.body[0].body  # type: ignore[attr-defined]
    docs: dict[str, str] = {}
    for node, following in zip(body, [*body[1:], None], strict=True):
        if (
            isinstance(node, ast.AnnAssign)
            and isinstance(node.target, ast.Name)
            and isinstance(following, ast.Expr)
            and isinstance(following.value, ast.Constant)
            and isinstance(following.value.value, str)
        ):
            docs[node.target.id] = " ".join(following.value.value.split())
    return docs


def _type(tp: typing.Any) -> str:
    origin = typing.get_origin(tp)
    args = [a for a in typing.get_args(tp) if a is not type(None)]
    if origin is tuple:
        return "list of " + _type(args[0]) + "s" if ... in typing.get_args(tp) else "pair"
    if origin is dict:
        return "table"
    if args and origin is not None:  # X | None
        return _type(args[0])
    if dataclasses.is_dataclass(tp):
        return "table"
    return {float: "number", int: "integer", bool: "true/false", str: "string"}.get(tp, str(tp))


def _value(value: typing.Any) -> str:
    if value is None:
        return "(unset)"
    if isinstance(value, bool):
        return f"`{str(value).lower()}`"
    if isinstance(value, tuple):
        return "`[" + ", ".join(_value(v).strip("`") for v in value) + "]`"
    if isinstance(value, dict):
        return "`{}`"
    if isinstance(value, str):
        return f'`"{value}"`'
    return f"`{value:g}`" if isinstance(value, float) else f"`{value}`"


def _range(meta: typing.Mapping[str, typing.Any]) -> str:
    lo, hi, open_lo = meta.get("lo"), meta.get("hi"), meta.get("open_lo", False)
    if lo is None and hi is None:
        return ""
    left = "" if lo is None else f"{'>' if open_lo else '>='} {lo:g}"
    right = "" if hi is None or (isinstance(hi, float) and math.isinf(hi)) else f"<= {hi:g}"
    return ", ".join(part for part in (left, right) if part)


def render() -> str:
    from drive_rl.config import (
        _SECTIONS,
        GENERATED_KINDS,
        INFRACTION_ACTIONS,
        SIGNAL_COUNTDOWNS,
        SIGNAL_TYPES,
        SLOT_FRAMES,
        SUCCESS_RULES,
        TLS_LAYOUTS,
        GenerateConfig,
    )

    choices = {
        ("outcomes", "red_light"): INFRACTION_ACTIONS,
        ("outcomes", "lane_ended"): INFRACTION_ACTIONS,
        ("outcomes", "stalled"): INFRACTION_ACTIONS,
        ("outcomes", "success"): SUCCESS_RULES,
        ("observation", "kind"): ("kinematics", "ttc_grid"),
        ("observation", "slot_frame"): SLOT_FRAMES,
        ("observation", "signal_countdown"): SIGNAL_COUNTDOWNS,
        ("sumo.generate", "kinds"): GENERATED_KINDS,
        ("sumo.generate", "signal_types"): SIGNAL_TYPES,
        ("sumo.generate", "tls_layouts"): TLS_LAYOUTS,
    }
    lines = [HEADER]
    sections: list[tuple[str, type]] = [*_SECTIONS.items(), ("sumo.generate", GenerateConfig)]
    for section, cls in sections:
        hints = typing.get_type_hints(cls)
        docs = field_docs(cls)
        lines += [
            f"## [{section}]",
            "",
            SECTION_NOTES.get(section, ""),
            "",
            "| key | type | default | range | meaning |",
            "| --- | --- | --- | --- | --- |",
        ]
        for f in dataclasses.fields(cls):
            if not f.init:
                continue
            if f.default is not dataclasses.MISSING:
                default = f.default
            elif f.default_factory is not dataclasses.MISSING:
                default = f.default_factory()
            else:
                default = None
            allowed = choices.get((section, f.name))
            span = ", ".join(f"`{c}`" for c in allowed) if allowed else _range(f.metadata)
            text = docs.get(f.name, "").replace("|", "\\|").replace("``", "`")
            lines.append(
                f"| `{f.name}` | {_type(hints[f.name])} | {_value(default)} | {span} | {text} |"
            )
        lines.append("")
    return re.sub(r"\n{3,}", "\n\n", "\n".join(lines)).rstrip() + "\n"


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--check", action="store_true", help="exit 1 if the file is stale")
    args = parser.parse_args()
    text = render()
    if args.check:
        current = TARGET.read_text() if TARGET.is_file() else ""
        if current != text:
            print(f"{TARGET} is out of date: run tools/scenario_keys.py", file=sys.stderr)
            return 1
        return 0
    TARGET.parent.mkdir(exist_ok=True)
    TARGET.write_text(text)
    print(f"wrote {TARGET}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
