"""The house rules of DESIGN.md, read from the source: imports only point down a layer (judged
by package, so a new module is judged by where it lives), no two files import each other, even
through others or inside a function, and docs/architecture.md lists every module of training/.

Every import of a ``drive_rl`` module counts: at the top, inside a function (a lazy import is
still a dependency) and under ``TYPE_CHECKING``.
"""

from __future__ import annotations

import ast
import functools
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PACKAGE = ROOT / "drive_rl"

TOP = {"cli", "arguments", "__main__", "__init__"}
"""Top-level modules of the command line: they may import anything."""
MAY_IMPORT: dict[str, set[str]] = {
    "ground": {"ground"},
    "traffic": {"ground", "traffic"},
    "env": {"ground", "traffic", "env"},
    "agents": {"ground", "agents"},  # agents never import env or traffic: spaces and arrays only
    "training": {"ground", "traffic", "env", "agents", "training"},  # no viz: hooks are passed in
    "viz": {"ground", "traffic", "env", "agents", "viz"},  # no training
    "scenarios": {"ground", "traffic", "env", "scenarios"},
    "commands": {"ground", "traffic", "env", "agents", "training", "viz", "scenarios", "commands"},
    "top": {
        "ground",
        "traffic",
        "env",
        "agents",
        "training",
        "viz",
        "scenarios",
        "commands",
        "top",
    },
}
"""Which layers each layer may import (DESIGN.md's layers). ``ground``: the modules at the top
of the package (config.py, types.py, errors.py, ...) other than the command line's."""


def _module_name(path: Path) -> str:
    parts = path.relative_to(ROOT).with_suffix("").parts
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def _modules() -> dict[str, Path]:
    return {_module_name(p): p for p in sorted(PACKAGE.rglob("*.py"))}


def _layer(module: str, modules: dict[str, Path]) -> str:
    parts = module.split(".")
    if len(parts) == 1:
        return "top"  # drive_rl/__init__.py
    if (PACKAGE / parts[1]).is_dir():
        return parts[1] if parts[1] in MAY_IMPORT else "ground"
    return "top" if parts[1] in TOP else "ground"


def _imports(path: Path, modules: dict[str, Path]) -> set[str]:
    """The drive_rl modules ``path`` imports (a name imported from a package that is itself a
    module counts as that module)."""
    this = _module_name(path)
    package = this if path.name == "__init__.py" else this.rpartition(".")[0]
    found: set[str] = set()
    for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
        if isinstance(node, ast.Import):
            names = [alias.name for alias in node.names]
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                up = package.split(".")[: len(package.split(".")) - node.level + 1]
                base = ".".join([*up, base] if base else up)
            names = [f"{base}.{alias.name}" for alias in node.names] + [base]
        else:
            continue
        for name in names:
            while name and name not in modules:
                name = name.rpartition(".")[0]
            if name.startswith("drive_rl") and name != this:
                found.add(name)
    # importing a module also imports its package: that edge says nothing about layers
    return {name for name in found if modules[name].name != "__init__.py"}


@functools.cache
def _graph() -> tuple[dict[str, Path], dict[str, set[str]]]:
    modules = _modules()
    return modules, {name: _imports(path, modules) for name, path in modules.items()}


def _where(module: str, modules: dict[str, Path]) -> str:
    return str(modules[module].relative_to(ROOT))


def test_imports_point_down_the_layers() -> None:
    modules, graph = _graph()
    wrong = []
    for module, imported in sorted(graph.items()):
        layer = _layer(module, modules)
        for target in sorted(imported):
            target_layer = _layer(target, modules)
            if target_layer not in MAY_IMPORT[layer]:
                allowed = ", ".join(sorted(MAY_IMPORT[layer]))
                wrong.append(
                    f"{_where(module, modules)} ({layer}) imports {target} ({target_layer}); "
                    f"{layer} may import only {allowed}: move what it needs into one of those, "
                    "or have the caller pass the object in"
                )
    assert not wrong, "\n".join(wrong)


def _cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """The strongly connected components of more than one module (Tarjan), each as a loop."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    found: list[list[str]] = []

    def visit(node: str) -> None:
        index[node] = low[node] = len(index)
        stack.append(node)
        on_stack.add(node)
        for nxt in sorted(graph.get(node, ())):
            if nxt not in index:
                visit(nxt)
                low[node] = min(low[node], low[nxt])
            elif nxt in on_stack:
                low[node] = min(low[node], index[nxt])
        if low[node] == index[node]:
            component = []
            while True:
                member = stack.pop()
                on_stack.discard(member)
                component.append(member)
                if member == node:
                    break
            if len(component) > 1:
                found.append(sorted(component))

    for node in sorted(graph):
        if node not in index:
            visit(node)
    return found


def _a_loop(component: list[str], graph: dict[str, set[str]]) -> list[str]:
    """One path that closes a loop inside ``component``, for the message."""
    members = set(component)
    path = [component[0]]
    while True:
        step = sorted(graph[path[-1]] & members)
        nxt = next((m for m in step if m in path), step[0])
        path.append(nxt)
        if path.count(nxt) > 1:
            return path[path.index(nxt) :]


KNOWN_LOOPS: list[list[str]] = []
"""Loops not mended yet. The test fails on any other, and on one of these once it is gone
(then delete its entry): this list only shrinks."""


def test_no_two_files_import_each_other() -> None:
    modules, graph = _graph()
    found = _cycles(graph)
    gone = [loop for loop in KNOWN_LOOPS if loop not in found]
    assert not gone, f"tests/test_layers.py: delete the mended loops from KNOWN_LOOPS: {gone}"
    loops = [
        " -> ".join(_where(m, modules) for m in _a_loop(component, graph))
        + f"  (all of: {', '.join(component)})"
        for component in found
        if component not in KNOWN_LOOPS
    ]
    assert not loops, (
        "import loops (lazy and TYPE_CHECKING imports count): move what both sides need into "
        "a small module below both, or pass the object in:\n" + "\n".join(loops)
    )


def test_architecture_lists_every_training_module() -> None:
    text = (ROOT / "docs" / "architecture.md").read_text(encoding="utf-8")
    missing = [
        path.name
        for path in sorted((PACKAGE / "training").glob("*.py"))
        if path.name != "__init__.py" and f"`{path.name}`" not in text
    ]
    assert not missing, (
        "docs/architecture.md does not list "
        + ", ".join(f"training/{name}" for name in missing)
        + ": add a row for each to its `training/` table (| `name.py` | what it holds |)"
    )


def test_the_checks_see_what_they_look_for() -> None:
    """The graph is read right: known edges are found, a made-up loop is reported."""
    modules, graph = _graph()
    assert "drive_rl.training.loop" in graph["drive_rl.training.train"]
    assert "drive_rl.agents.registry" in graph["drive_rl.training.train"]  # a lazy import
    assert _layer("drive_rl.training.loop", modules) == "training"
    assert _layer("drive_rl.config", modules) == "ground"
    assert _layer("drive_rl.cli", modules) == "top"
    loop = {"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}}
    assert _cycles(loop) == [["a", "b", "c"]]
    assert _a_loop(["a", "b", "c"], loop) == ["a", "b", "c", "a"]
