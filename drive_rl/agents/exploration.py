"""Epsilon-greedy exploration over the available maneuvers, shared by DQN and the tabular and
model-based agents: the schedule, and the one order of random draws (resume replays it)."""

from __future__ import annotations

import numpy as np


def linear_epsilon(start: float, end: float, decay_steps: int, decisions: int) -> float:
    """Epsilon after ``decisions``: from ``start`` to ``end`` linearly over ``decay_steps``."""
    if decay_steps == 0:
        return end
    fraction = min(1.0, decisions / decay_steps)
    return start + fraction * (end - start)


def explore_masked(
    actions: np.ndarray, mask: np.ndarray, epsilon: float, rng: np.random.Generator
) -> np.ndarray:
    """Replace, with probability ``epsilon`` each, the greedy ``actions`` (B,) by a maneuver drawn
    uniformly among the available ones (``mask`` (B, A); all where none is); in place. Draws
    ``rng.random(B)`` twice, always: whether to explore, then which maneuver."""
    b, n_actions = len(actions), np.shape(mask)[1]
    explore_now = rng.random(b) < epsilon  # (B,)
    pick = rng.random(b)  # (B,) uniform choice among the available maneuvers
    for i in np.flatnonzero(explore_now):
        available = np.flatnonzero(mask[i]) if mask[i].any() else np.arange(n_actions)
        actions[i] = available[int(pick[i] * len(available))]
    return actions
