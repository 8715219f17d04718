"""torch's Adam, used without importing ``torch._dynamo``.

Every ``torch.optim.Optimizer`` method that torch marks "not for the compiler" (its
constructor's ``add_param_group``, ``zero_grad``, ``state_dict``, ``load_state_dict``) imports
``torch._dynamo`` on its first call, and ``step`` imports it on every call for two graph breaks;
that import costs as much CPU as importing torch itself (0.9 s on an idle core, 2.4 s at load
10), in every command that builds an agent. drive-rl never compiles a model, so the compiler's
exclusion of these methods changes nothing here: :func:`without_compiler` records each method
as its own "compiler-excluded" version (what ``torch._disable_dynamo`` caches on its first
call), and :func:`adam_step` runs Adam's step itself under ``no_grad`` (what the graph-break
wrapper does with ``differentiable=False``), without the profiler's record or step hooks, which
nothing here registers. The same kernels, so the same numbers bit for bit; where torch's
internals differ from these expectations, nothing is changed and torch imports the compiler as
before.
"""

from __future__ import annotations

import inspect
from collections.abc import Callable, Iterable
from typing import Any

import torch

_EXCLUDED_CODE = torch._disable_dynamo(lambda: None).__code__  # torch's wrapper, not called


def without_compiler() -> None:
    """Give each compiler-excluded method of the optimizer classes its own function as the
    excluded version, so that calling it imports nothing (idempotent)."""
    for cls in (torch.optim.Optimizer, torch.optim.Adam):
        for method in vars(cls).values():
            original = getattr(method, "__wrapped__", None)
            if getattr(method, "__code__", None) is _EXCLUDED_CODE and original is not None:
                original.__dynamo_disable = original


def adam(params: Iterable[torch.nn.Parameter], **kwargs: Any) -> torch.optim.Adam:
    """``torch.optim.Adam(params, **kwargs)``, built without importing the compiler."""
    without_compiler()
    return torch.optim.Adam(params, **kwargs)


_RAW_ADAM_STEP: Callable[..., Any] = inspect.unwrap(torch.optim.Adam.step)


def adam_step(optimizer: torch.optim.Adam) -> None:
    """``optimizer.step()`` (no closure), without the wrappers that import the compiler."""
    if optimizer.defaults.get("differentiable") or _has_step_hooks(optimizer):
        optimizer.step()  # what the shortcut would not do the same: torch's own path
        return
    with torch.no_grad():
        _RAW_ADAM_STEP(optimizer)


def clip_grad_norm(parameters: list[torch.nn.Parameter], max_norm: float) -> None:
    """``torch.nn.utils.clip_grad_norm_(parameters, max_norm)`` (the 2-norm over all
    gradients): for gradients on one device in one dtype, torch's own foreach calls in its
    order (per-tensor norms, the norm of their stack, the clamped coefficient multiplied in),
    without its per-call grouping and checks (a third of a small network's clip); anything
    else goes to torch's function."""
    grads = [p.grad for p in parameters if p.grad is not None]
    if not grads:
        return
    first = grads[0]
    if (
        any(
            g.device != first.device
            or g.dtype != first.dtype
            or g.is_sparse
            or g.layout != first.layout
            for g in grads
        )
        or first.device.type != "cpu"
    ):
        torch.nn.utils.clip_grad_norm_(parameters, max_norm)
        return
    with torch.no_grad():
        norms = torch._foreach_norm(grads, 2.0)
        total_norm = torch.linalg.vector_norm(torch.stack(norms), 2.0)
        coefficient = torch.clamp(float(max_norm) / (total_norm + 1e-6), max=1.0)
        torch._foreach_mul_(grads, coefficient)


def _has_step_hooks(optimizer: torch.optim.Optimizer) -> bool:
    from torch.optim import optimizer as module

    hooks = (module._global_optimizer_pre_hooks, module._global_optimizer_post_hooks)
    own = (optimizer._optimizer_step_pre_hooks, optimizer._optimizer_step_post_hooks)
    return any(len(h) for h in (*hooks, *own))
