"""highway-env's own ``default_config()`` of an env, for the checks of a scenario
(``traffic/highway.py``: keys and types; ``traffic/highway_limits.py``: values), and the import
of highway-env itself. Below both, so neither imports the other.
"""

from __future__ import annotations

import functools
import os
from pathlib import Path
from typing import Any


def import_highway_env() -> Any:
    """gymnasium with highway-env's environments registered (quietly: no display, no banner)."""
    os.environ.setdefault("SDL_VIDEODRIVER", "dummy")
    os.environ.setdefault("PYGAME_HIDE_SUPPORT_PROMPT", "1")
    import gymnasium as gym
    import highway_env  # noqa: F401  (registers the environments)

    return gym


def highway_defaults(env_id: str) -> dict[str, Any]:
    """The env's own ``default_config()`` (``env_id`` already checked). Where highway-env is
    not imported yet (the parent checking a scenario before its workers start), the copy kept
    in the cache folder for this highway-env's source (:func:`cached_highway_defaults`): the
    import costs the parent about 1.8 s of CPU before its first decision (matplotlib and pandas
    with it, which nothing else there needs), the copy a few milliseconds."""
    import sys

    if "highway_env" in sys.modules:
        return _class_defaults(env_id)
    return cached_highway_defaults(env_id)


def _class_defaults(env_id: str) -> dict[str, Any]:
    """``default_config()`` of the env class registered as ``env_id`` (imports highway-env)."""
    import importlib

    gym = import_highway_env()
    module_name, cls_name = str(gym.spec(env_id).entry_point).split(":")
    return dict(getattr(importlib.import_module(module_name), cls_name).default_config())


def cached_highway_defaults(env_id: str) -> dict[str, Any]:
    """:func:`_class_defaults`, kept as JSON in the cache folder (``sumo_files.cache_dir()``)
    under the digest of every ``.py`` file of the installed highway-env, so an upgrade or an
    edit of it is a new entry; computed and written (atomically) where missing or unreadable.
    A config JSON does not hold as it is (tuples) is not kept: it is computed every time."""
    import json

    from drive_rl.traffic.sumo_files import _write_cached, cache_dir

    digest = _highway_source_digest()
    if digest is None:
        return _class_defaults(env_id)
    path = cache_dir() / "highway-defaults" / f"{env_id}-{digest}.json"
    try:
        cached = json.loads(path.read_text(encoding="utf-8"))
        if isinstance(cached, dict):
            return cached
    except (OSError, ValueError):
        pass
    defaults = _class_defaults(env_id)
    text = json.dumps(defaults, sort_keys=True)
    if json.loads(text) == defaults:
        try:
            path.unlink(missing_ok=True)  # an unreadable entry: replaced
            _write_cached(path, lambda tmp: tmp.write_text(text, encoding="utf-8"))
        except OSError:
            pass  # a read-only cache folder: the defaults are computed every time
    return defaults


@functools.cache  # (once per process: a check reads the defaults twice)
def _highway_source_digest() -> str | None:
    """SHA-256 (24 hex digits) of the paths and bytes of highway-env's ``.py`` files, found
    without importing it; None where it cannot be read."""
    import hashlib
    import importlib.util

    try:
        spec = importlib.util.find_spec("highway_env")
        if spec is None or not spec.submodule_search_locations:
            return None
        root = Path(next(iter(spec.submodule_search_locations)))
        sha = hashlib.sha256(b"highway-defaults-1")
        for file in sorted(root.rglob("*.py")):
            sha.update(str(file.relative_to(root)).encode())
            sha.update(file.read_bytes())
    except (OSError, ValueError, ImportError):
        return None
    return sha.hexdigest()[:24]
