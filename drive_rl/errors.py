"""User-facing errors: the CLI prints ``str(error)`` as one line and exits with code 2."""

from __future__ import annotations

import functools
import threading
import warnings
from collections.abc import Callable
from typing import Any, TypeVar

F = TypeVar("F", bound=Callable[..., Any])

ONE_LINE_PRINTED = threading.Event()
"""Set once the command line has printed a UserError's line (a watchdog that ends the process
itself prints it only when this is not set)."""


class UserError(Exception):
    """A mistake in the user's input (a file, a key, a value, a flag); never a bug of ours."""


class ScenarioError(UserError):
    """A scenario file or folder is invalid; the message names the file and the key."""


def quiet_user_errors(method: F) -> F:
    """Warnings raised during ``method`` are held back, and dropped if it ends in a UserError.

    gymnasium's ``AsyncVectorEnv`` re-raises a worker's exception in the parent after warning
    the worker's whole traceback: for a user's mistake its one line is the report, and the
    traceback above it only hides it. Any other outcome shows the held warnings as they came.
    """

    @functools.wraps(method)
    def wrapper(*args: Any, **kwargs: Any) -> Any:
        held: list[warnings.WarningMessage] = []
        try:
            with warnings.catch_warnings(record=True) as caught:
                try:
                    return method(*args, **kwargs)
                finally:
                    held = list(caught)
        except UserError:
            held = []
            raise
        finally:
            for w in held:
                warnings.showwarning(w.message, w.category, w.filename, w.lineno, w.file, w.line)

    return wrapper  # type: ignore[return-value]
