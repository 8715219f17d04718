"""Asynchronous advantage actor-critic, A3C (Mnih et al. 2016, algorithm S3), Hogwild-style.

The update math is A2C's (``actor_critic.py``): n-step returns, -log pi(a|s) A + c_v (V - R)^2 / 2
- c_e H, gradient clipped. What differs is who applies it, and when::

    shared parameters theta (and Adam's moments) in shared memory
    each of `workers` actor-learner processes, with its own env and its own copy theta':
        repeat until the run's decisions are spent:
            theta' <- theta                                  (sync)
            play n_steps decisions with pi(. | s; theta')    (one rollout, its own env)
            g = grad of the A2C loss on that rollout at theta'
            theta <- Adam(theta, g)                          (no lock: Hogwild, Recht et al. 2011)

So a worker's gradient may be applied to parameters that other workers moved since it synced: a
stale gradient, which the paper found harmless for small step sizes. Nothing waits for the
slowest env, and no two workers need to be in step.

Not bit-reproducible, by construction: which worker's update lands first, and which parameters a
worker reads mid-update by another, depend on the operating system's scheduling, so two runs
with one seed differ from the first collision of two updates on; a resume continues from the
checkpoint's parameters and optimizer, but its workers start new episodes (their envs are not
in the checkpoint: the next episodes' seeds move on by a generation). Everything else about a
run (its seeds, its envs, its per-worker sampling) is fixed by the seed.

:class:`A3C` is the policy (act, checkpoints: what ``drive-rl eval`` loads); :class:`A3CWorker`
is one actor-learner, an A2C agent whose optimiser step lands on the shared parameters. The
processes and the run are ``training/a3c.py``'s. Only numpy and torch here.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, ClassVar

import torch
from gymnasium import spaces
from torch import nn

from drive_rl.agents.actor_critic import A2C, A2CConfig


@dataclass(frozen=True)
class A3CConfig(A2CConfig):
    agent: ClassVar[str] = "a3c"

    workers: int = 2
    """Actor-learner processes, each with its own env and network copy (one per core)."""
    n_steps: int = 16
    """Decisions per rollout of one worker: the n of the n-step return (the paper's 5; 16 is
    what drive-rl's A2C preset found to learn on highway)."""
    lr: float = 5e-4
    """Adam step size, on the shared parameters."""
    normalize_advantages: bool = True
    """Scale advantages to zero mean and unit std within each worker's rollout."""

    def _checks(self) -> dict[str, tuple[bool, str]]:
        return {**super()._checks(), "workers": (1 <= self.workers <= 64, "in 1 to 64")}


def shared_adam(net: nn.Module, config: A3CConfig) -> torch.optim.Adam:
    """Adam over ``net``'s parameters with its moments allocated now and placed in shared
    memory, so every process that builds an Adam around the same tensors (:func:`adopt_adam`)
    moves the same moments. Single-tensor updates (``foreach=False``): every change in place."""
    optimizer = torch.optim.Adam(net.parameters(), lr=config.lr, eps=1e-5, foreach=False)
    for p in net.parameters():
        optimizer.state[p] = {
            "step": torch.zeros((), dtype=torch.float32),
            "exp_avg": torch.zeros_like(p, memory_format=torch.preserve_format),
            "exp_avg_sq": torch.zeros_like(p, memory_format=torch.preserve_format),
        }
    share_optimizer(optimizer)
    return optimizer


def share_optimizer(optimizer: torch.optim.Optimizer) -> None:
    """Move every state tensor of ``optimizer`` into shared memory (after a load, too)."""
    for state in optimizer.state.values():
        for value in state.values():
            if isinstance(value, torch.Tensor):
                value.share_memory_()


def optimizer_moments(optimizer: torch.optim.Optimizer, net: nn.Module) -> list[list[torch.Tensor]]:
    """Per parameter of ``net`` (in order): its step, exp_avg, exp_avg_sq (shared tensors)."""
    return [
        [optimizer.state[p][k] for k in ("step", "exp_avg", "exp_avg_sq")] for p in net.parameters()
    ]


def adopt_adam(net: nn.Module, moments: list[list[torch.Tensor]], lr: float) -> torch.optim.Adam:
    """An Adam over the shared ``net`` that moves the shared ``moments`` (a worker's side)."""
    optimizer = torch.optim.Adam(net.parameters(), lr=lr, eps=1e-5, foreach=False)
    for p, (step, exp_avg, exp_avg_sq) in zip(net.parameters(), moments, strict=True):
        optimizer.state[p] = {"step": step, "exp_avg": exp_avg, "exp_avg_sq": exp_avg_sq}
    return optimizer


class A3C(A2C):
    """The shared policy: A2C's network and Adam, in shared memory; acts and checkpoints as
    any agent. Training it takes worker processes (``training/a3c.py``), not the one loop."""

    name = "a3c"
    asynchronous = True  # trained by its own actor-learner processes (training/a3c.py)
    config: A3CConfig

    def __init__(
        self,
        observation_space: spaces.Space,
        action_space: spaces.Space,
        config: A3CConfig,
        seed: int,
    ) -> None:
        super().__init__(observation_space, action_space, config, seed)
        self.optimizer = shared_adam(self.net, config)

    def share_memory(self) -> None:
        """Put the parameters and Adam's moments in shared memory (again after a load, which
        gives the optimizer fresh tensors)."""
        self.net.share_memory()
        share_optimizer(self.optimizer)

    def load_state_dict(self, state: dict[str, Any]) -> None:
        super().load_state_dict(state)
        self.share_memory()


class A3CWorker(A2C):
    """One actor-learner: A2C over its own env and network copy, whose every optimiser step
    goes to the shared network (then the copy syncs from it). ``decisions_total`` is the
    run's shared decision counter, which the step-size schedule follows."""

    name = "a3c"

    def __init__(
        self,
        observation_space: spaces.Space,
        action_space: spaces.Space,
        config: A3CConfig,
        seed: int,
        shared_net: nn.Module,
        moments: list[list[torch.Tensor]],
        decisions_total: Any = None,
    ) -> None:
        super().__init__(observation_space, action_space, config, seed)
        self.shared_net = shared_net
        self.shared_optimizer = adopt_adam(shared_net, moments, config.lr)
        self.decisions_total = decisions_total  # a multiprocessing Value, or None
        self.net.load_state_dict(shared_net.state_dict())

    def learning_rate(self) -> float:
        c = self.config
        if c.lr_decay_decisions == 0:
            return c.lr
        done = self.decisions if self.decisions_total is None else self.decisions_total.value
        return c.lr * max(0.0, 1.0 - done / c.lr_decay_decisions)

    def _step(self, loss: torch.Tensor) -> float:
        """The gradient at this worker's copy, applied to the shared parameters; then sync."""
        self.net.zero_grad(set_to_none=True)
        loss.backward()
        norm = nn.utils.clip_grad_norm_(self.net.parameters(), self.config.max_grad_norm)
        for shared, local in zip(self.shared_net.parameters(), self.net.parameters(), strict=True):
            shared.grad = local.grad  # this process's view of the shared tensor: no copy
        for group in self.shared_optimizer.param_groups:
            group["lr"] = self.learning_rate()
        self.shared_optimizer.step()  # Hogwild: no lock against the other workers
        with torch.no_grad():
            for shared, local in zip(
                self.shared_net.parameters(), self.net.parameters(), strict=True
            ):
                local.copy_(shared)
        return float(norm)
