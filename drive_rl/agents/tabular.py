"""Tabular Q-learning (Watkins 1989) and SARSA (Rummery and Niranjan 1994; expected SARSA, van
Seijen et al. 2009) on a finite state: one row of Q-values per state, one column per maneuver.

The algorithm box, as the code below follows it (Sutton and Barto, 2nd ed., 6.4 to 6.6)::

    Q(s, a) <- q_init for every state and maneuver
    for every decision, in each of B environments, s = the index of the one-hot observation:
        a = a random available maneuver with probability epsilon(t), else argmax_avail Q(s, .)
        take a, see r, s'
        Q-learning:       target = r + gamma * max_avail(s') Q(s', .)
        SARSA:            target = r + gamma * Q(s', a'), a' the maneuver then taken at s'
        expected SARSA:   target = r + gamma * sum_a' pi(a' | s') Q(s', a'), pi epsilon-greedy
        (target = r after a crash: no bootstrap; a time limit bootstraps from s')
        Q(s, a) <- Q(s, a) + alpha(s, a) * (target - Q(s, a)),
                   alpha(s, a) = max(alpha_min, alpha / n(s, a)^alpha_decay)  (n: visits so far)

Plain SARSA learns from (s, a, r, s', a'), so each env's last step waits in ``_pending`` until
that env's next step shows a'; an episode's last step does not wait (a crash has no a', and at
a time limit a' is never taken: its target is the expected one). The table is the whole
policy: it goes into the checkpoint with the visit counts, the pending steps and the generator,
so a resume continues exactly.

The observation must be one-hot over the states (``[observation] kind = "ttc_grid"``); its
argmax is the state. Only numpy and gymnasium.spaces here (torch only to hand the checkpoint
tensors).
"""

from __future__ import annotations

from dataclasses import asdict, dataclass
from typing import Any

import numpy as np
from gymnasium import spaces

from drive_rl.agents.base import ActOutput, Transition, check_ranges
from drive_rl.agents.exploration import explore_masked, linear_epsilon
from drive_rl.errors import UserError


@dataclass(frozen=True)
class TabularConfig:
    gamma: float = 0.8
    """Discount factor per decision."""
    alpha: float = 0.2
    """Step size at a state-maneuver's first visit."""
    alpha_decay: float = 0.0
    """Exponent w of the step-size schedule alpha / n(s, a)^w over the visits n of each entry:
    0 keeps alpha constant; 0.5 < w <= 1 meets the Robbins-Monro conditions (w = 1: the mean)."""
    alpha_min: float = 0.0
    """The step size never falls below this."""
    epsilon_start: float = 1.0
    """Exploration probability at the first decision."""
    epsilon_end: float = 0.05
    """Exploration probability once the schedule has decayed."""
    epsilon_decay_steps: int = 10_000
    """Decisions over which epsilon decays linearly from start to end."""
    q_init: float = 0.0
    """Every entry's first value. Rewards are normalised to [0, 1] and a crash ends the
    episode, so 0 reads an untried maneuver as a crash (cautious); above 1 / (1 - gamma) is
    optimism that makes a greedy learner try everything."""

    def __post_init__(self) -> None:
        checks = {
            "gamma": (0.0 <= self.gamma <= 1.0, "in [0, 1]"),
            "alpha": (0.0 < self.alpha <= 1.0, "in (0, 1]"),
            "alpha_decay": (0.0 <= self.alpha_decay <= 1.0, "in [0, 1]"),
            "alpha_min": (
                0.0 <= self.alpha_min <= self.alpha,
                f"in [0, alpha] ([0, {self.alpha}])",
            ),
            "epsilon_start": (0.0 <= self.epsilon_start <= 1.0, "in [0, 1]"),
            "epsilon_end": (0.0 <= self.epsilon_end <= 1.0, "in [0, 1]"),
            "epsilon_decay_steps": (self.epsilon_decay_steps >= 0, "0 or above"),
        }
        check_ranges(type(self).__name__, self, checks)


@dataclass(frozen=True)
class QLearningConfig(TabularConfig):
    pass


@dataclass(frozen=True)
class SarsaConfig(TabularConfig):
    expected: bool = False
    """Expected SARSA: the target averages Q(s', .) over the epsilon-greedy policy instead of
    taking the a' that was sampled (lower variance; with epsilon 0 it is Q-learning)."""


def table_shape(
    name: str, observation_space: spaces.Space, action_space: spaces.Space
) -> tuple[int, int]:
    """(states, maneuvers) of a table over a one-hot (S,) observation, or one line why not."""
    if not isinstance(action_space, spaces.Discrete):
        raise UserError(f"{name} needs a discrete action space, got {action_space}")
    shape = observation_space.shape
    if not isinstance(observation_space, spaces.Box) or shape is None or len(shape) != 1:
        raise UserError(f"{name} needs a one-hot (S,) observation, got {observation_space}")
    return int(shape[0]), int(action_space.n)


def state_indices(obs: np.ndarray) -> np.ndarray:
    """(B, S) one-hot observations -> (B,) state indices; anything else is refused."""
    obs = np.asarray(obs).reshape(len(obs), -1)
    states = obs.argmax(axis=1)
    if not (np.all(obs.sum(axis=1) == 1.0) and np.all(obs[np.arange(len(obs)), states] == 1.0)):
        raise UserError(
            "tabular agents need a one-hot observation: a scenario with "
            '[observation] kind = "ttc_grid" (e.g. highway-ttc)'
        )
    return states


def masked_greedy(q: np.ndarray, mask: np.ndarray) -> np.ndarray:
    """(B, A) values, (B, A) availability -> (B,) argmax over the available (the lowest index on
    a tie; a row with none available falls back to all)."""
    mask = mask | ~mask.any(axis=1, keepdims=True)
    return np.where(mask, q, -np.inf).argmax(axis=1)


def epsilon_greedy_probs(q: np.ndarray, mask: np.ndarray, epsilon: float) -> np.ndarray:
    """(A,) values and availability of one state -> pi(. | s) of the epsilon-greedy policy."""
    mask = mask if mask.any() else np.ones_like(mask)
    probs = mask * (epsilon / mask.sum())
    probs[masked_greedy(q[None], mask[None])[0]] += 1.0 - epsilon
    return probs


class _Tabular:
    """What Q-learning and SARSA share: the table, acting, the schedules, checkpoints."""

    name = "tabular"

    def __init__(
        self,
        observation_space: spaces.Space,
        action_space: spaces.Space,
        config: TabularConfig,
        seed: int,
    ) -> None:
        self.config = config
        self.n_states, self.n_actions = table_shape(self.name, observation_space, action_space)
        self.q = np.full((self.n_states, self.n_actions), config.q_init, np.float64)  # (S, A)
        self.visits = np.zeros((self.n_states, self.n_actions), np.int64)  # (S, A)
        self.rng = np.random.default_rng(seed)
        self.decisions = 0  # decisions observed, summed over environments

    def epsilon(self) -> float:
        c = self.config
        return linear_epsilon(c.epsilon_start, c.epsilon_end, c.epsilon_decay_steps, self.decisions)

    def act(self, obs: np.ndarray, mask: np.ndarray, *, explore: bool) -> ActOutput:
        states = state_indices(obs)
        q = self.q[states]  # (B, A)
        actions = masked_greedy(q, np.asarray(mask, bool)).astype(np.int64)
        if explore:
            explore_masked(actions, mask, self.epsilon(), self.rng)
        return ActOutput(actions=actions, extras={"q_values": q.astype(np.float32)})

    def _update(self, state: int, action: int, target: float) -> tuple[float, float]:
        """One step of Q(s, a) towards ``target``; (|TD error|, step size)."""
        c = self.config
        self.visits[state, action] += 1
        alpha = max(c.alpha_min, c.alpha / float(self.visits[state, action]) ** c.alpha_decay)
        error = target - self.q[state, action]
        self.q[state, action] += alpha * error
        return abs(error), alpha

    def _max_next(self, state: int, mask: np.ndarray) -> float:
        return float(self.q[state, masked_greedy(self.q[state][None], mask[None])[0]])

    def _expected_next(self, state: int, mask: np.ndarray) -> float:
        probs = epsilon_greedy_probs(self.q[state], np.asarray(mask, bool), self.epsilon())
        return float(probs @ self.q[state])

    def observe(self, t: Transition) -> dict[str, float]:
        states, next_states = state_indices(t.obs), state_indices(t.next_obs)
        envs = range(len(t.actions)) if t.envs is None else [int(e) for e in t.envs]
        steps = [
            self._learn(
                env,
                int(states[i]),
                int(t.actions[i]),
                float(t.rewards[i]),
                int(next_states[i]),
                np.asarray(t.next_mask[i], bool),
                bool(t.terminated[i]),
                bool(t.truncated[i]),
            )
            for i, env in enumerate(envs)
        ]
        self.decisions += len(t.actions)
        done = [step for row in steps for step in row]
        if not done:
            return {}
        return {
            "td_error": float(np.mean([e for e, _ in done])),
            "alpha": float(np.mean([a for _, a in done])),
            "epsilon": self.epsilon(),
        }

    def _learn(
        self,
        env: int,
        state: int,
        action: int,
        reward: float,
        next_state: int,
        next_mask: np.ndarray,
        terminated: bool,
        truncated: bool,
    ) -> list[tuple[float, float]]:
        """Learn from one env's step; the (|TD error|, step size) of each update made."""
        raise NotImplementedError

    def state_dict(self) -> dict[str, Any]:
        import torch

        return {
            "config": asdict(self.config),
            "q": torch.from_numpy(self.q.copy()),
            "visits": torch.from_numpy(self.visits.copy()),
            "rng": self.rng.bit_generator.state,
            "decisions": self.decisions,
        }

    def load_state_dict(self, state: dict[str, Any]) -> None:
        q = state["q"].numpy()
        if q.shape != self.q.shape:
            raise ValueError(
                f"table of {q.shape[0]} states x {q.shape[1]} maneuvers, this scenario has "
                f"{self.n_states} x {self.n_actions}"
            )
        self.q[:] = q
        self.visits[:] = state["visits"].numpy()
        self.rng.bit_generator.state = state["rng"]
        self.decisions = int(state["decisions"])


class QLearning(_Tabular):
    """Off-policy: the target takes the best available maneuver at s', whatever is taken next."""

    name = "q-learning"
    overlaps_learning = True  # off-policy: the loop may learn from step t while t+1 simulates

    def _learn(
        self,
        env: int,
        state: int,
        action: int,
        reward: float,
        next_state: int,
        next_mask: np.ndarray,
        terminated: bool,
        truncated: bool,
    ) -> list[tuple[float, float]]:
        target = (
            reward
            if terminated
            else reward + self.config.gamma * self._max_next(next_state, next_mask)
        )
        return [self._update(state, action, target)]


class Sarsa(_Tabular):
    """On-policy: the target takes the maneuver the epsilon-greedy policy then takes at s'
    (or, ``expected``, its average over that policy)."""

    name = "sarsa"
    config: SarsaConfig

    def __init__(
        self,
        observation_space: spaces.Space,
        action_space: spaces.Space,
        config: SarsaConfig,
        seed: int,
    ) -> None:
        super().__init__(observation_space, action_space, config, seed)
        # per env, the last step, waiting for a': (s, a, r, s')
        self._pending: dict[int, tuple[int, int, float, int]] = {}

    def _learn(
        self,
        env: int,
        state: int,
        action: int,
        reward: float,
        next_state: int,
        next_mask: np.ndarray,
        terminated: bool,
        truncated: bool,
    ) -> list[tuple[float, float]]:
        gamma = self.config.gamma
        done: list[tuple[float, float]] = []
        waiting = self._pending.pop(env, None)
        if waiting is not None:  # this step's (s, a) is the waiting step's (s', a')
            s, a, r, s_next = waiting
            if s_next != state:
                raise RuntimeError(
                    f"env {env}: SARSA's waiting step ended in {s_next}, not {state}"
                )
            done.append(self._update(s, a, r + gamma * float(self.q[state, action])))
        if terminated:
            done.append(self._update(state, action, reward))
        elif truncated or self.config.expected:
            target = reward + gamma * self._expected_next(next_state, next_mask)
            done.append(self._update(state, action, target))
        else:
            self._pending[env] = (state, action, reward, next_state)
        return done

    def state_dict(self) -> dict[str, Any]:
        return {
            **super().state_dict(),
            "pending": {str(e): list(p) for e, p in self._pending.items()},
        }

    def load_state_dict(self, state: dict[str, Any]) -> None:
        super().load_state_dict(state)
        self._pending = {
            int(e): (int(s), int(a), float(r), int(n))
            for e, (s, a, r, n) in state["pending"].items()
        }
