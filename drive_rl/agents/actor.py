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
from typing import Any, Protocol

import numpy as np


class NumpyActor(Protocol):
    """A policy the workers can act with: masked probabilities of one observation."""

    def probs(self, obs: np.ndarray, mask: np.ndarray) -> np.ndarray:
        """(D,) float32, (A,) bool -> (A,) float32, exactly 0 where unavailable."""
        ...


@dataclass(frozen=True)
class NumpyMLP:
    """tanh MLP -> logits; ``weights[i]`` is layer i's (in, out) matrix (torch's transposed)."""

    weights: tuple[np.ndarray, ...]
    biases: tuple[np.ndarray, ...]

    def probs(self, obs: np.ndarray, mask: np.ndarray) -> np.ndarray:
        x = np.asarray(obs, np.float32)
        last = len(self.weights) - 1
        for i, (w, b) in enumerate(zip(self.weights, self.biases, strict=True)):
            x = x @ w + b
            if i < last:
                x = np.tanh(x)
        return _masked_softmax(x, mask)


Linear = tuple[np.ndarray, np.ndarray]  # (in, out) weight, (out,) bias


@dataclass(frozen=True)
class NumpyEgoAttention:
    """The ego-attention policy (``networks.EgoAttention``, then a linear layer to the logits)
    in numpy: ``arrays`` are ``EgoAttention.numpy_arrays()``, ``weight``/``bias`` the logits'."""

    arrays: dict[str, Any]
    weight: np.ndarray
    bias: np.ndarray

    def probs(self, obs: np.ndarray, mask: np.ndarray) -> np.ndarray:
        a = self.arrays
        start, count, features = a["rows"]
        x = np.asarray(obs, np.float32)
        stop = start + count * features
        rows = x[start:stop].reshape(count, features)  # (N, F)
        ego = _relu_mlp(np.concatenate([x[:start], x[stop:]]), a["ego_encoder"])  # (64,)
        entities = np.concatenate([ego[None], _relu_mlp(rows, a["vehicle_encoder"])])  # (1+N, 64)
        present = np.concatenate([[True], rows[:, 0] > 0.5])  # (1+N,)
        heads = int(a["heads"])
        q = (ego @ a["query"]).reshape(heads, -1)  # (H, dk)
        k = (entities @ a["key"]).reshape(1 + count, heads, -1).transpose(1, 0, 2)  # (H, 1+N, dk)
        v = (entities @ a["value"]).reshape(1 + count, heads, -1).transpose(1, 0, 2)
        scores = np.einsum("hd,hnd->hn", q, k) / np.float32(np.sqrt(q.shape[1]))  # (H, 1+N)
        scores = np.where(present[None], scores, -np.inf)
        e = np.exp(scores - scores.max(axis=1, keepdims=True))
        weights = e / e.sum(axis=1, keepdims=True)  # (H, 1+N)
        attended = np.einsum("hn,hnd->hd", weights, v).reshape(-1)  # (64,)
        w, b = a["combine"]
        z = _relu_mlp((attended @ w + b + ego) / 2, a["decoder"])  # (64,)
        return _masked_softmax(z @ self.weight + self.bias, mask)


def _relu_mlp(x: np.ndarray, layers: tuple[Linear, ...]) -> np.ndarray:
    for w, b in layers:
        x = np.maximum(x @ w + b, 0.0)
    return x.astype(np.float32)


def _masked_softmax(logits: np.ndarray, mask: np.ndarray) -> np.ndarray:
    mask = np.asarray(mask, bool)
    if not mask.any():
        raise ValueError("every row of the action mask needs at least one available maneuver")
    masked = np.where(mask, logits, -np.inf)
    e = np.exp(masked - masked.max())
    return (e / e.sum()).astype(np.float32)


def sample_inverse_cdf(probs: np.ndarray, u: float) -> int:
    """The first action whose cumulative probability exceeds ``u`` times the total (u in
    [0, 1)); the CDF only rises at actions of positive probability, and a ``u`` that rounding
    puts on the total takes the last available action."""
    cdf = np.cumsum(probs, dtype=np.float64)
    action = int(np.count_nonzero(cdf <= u * cdf[-1]))
    last_available = int(np.flatnonzero(probs > 0)[-1])
    return min(action, last_available)
