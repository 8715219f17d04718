"""A policy network as plain numpy arrays, to act where torch is not: in the env workers.

A rollout agent (A2C, PPO) does not change its policy during a rollout, so the loop can hand
each worker process a copy of it and let the worker pick its own maneuvers for the whole
rollout, instead of a round trip to the parent for every decision. Sampling stays the agent's:
it draws the rollout's uniforms from its own generator up front (``rollout_noise``), and the
worker turns uniform ``u`` of step t into a maneuver with :func:`sample_inverse_cdf`, the one
masked sampler (``actor_critic.sample_masked`` calls it too), so a masked maneuver
(probability exactly 0) is never picked.

No torch here: the workers import this module.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class NumpyActor:
    """tanh MLP -> logits; ``weights[i]`` is layer i's (in, out) matrix (torch's transposed)."""

    weights: tuple[np.ndarray, ...]
    biases: tuple[np.ndarray, ...]

    def probs(self, obs: np.ndarray, mask: np.ndarray) -> np.ndarray:
        """(D,) float32, (A,) bool -> (A,) float32, exactly 0 where unavailable."""
        x = np.asarray(obs, np.float32)
        last = len(self.weights) - 1
        for i, (w, b) in enumerate(zip(self.weights, self.biases, strict=True)):
            x = x @ w + b
            if i < last:
                x = np.tanh(x)
        mask = np.asarray(mask, bool)
        if not mask.any():
            raise ValueError("every row of the action mask needs at least one available maneuver")
        logits = np.where(mask, x, -np.inf)
        e = np.exp(logits - logits.max())
        return (e / e.sum()).astype(np.float32)


def sample_inverse_cdf(probs: np.ndarray, u: float) -> int:
    """The first action whose cumulative probability exceeds ``u`` times the total (u in
    [0, 1)); the CDF only rises at actions of positive probability, and a ``u`` that rounding
    puts on the total takes the last available action."""
    cdf = np.cumsum(probs, dtype=np.float64)
    action = int(np.count_nonzero(cdf <= u * cdf[-1]))
    last_available = int(np.flatnonzero(probs > 0)[-1])
    return min(action, last_available)
