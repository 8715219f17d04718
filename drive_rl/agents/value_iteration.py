"""Value iteration and policy iteration (Bellman 1957; Howard 1960) on a finite MDP estimated
from the simulator: model-based, certainty-equivalence RL on a one-hot finite state.

The algorithm box, as the code below follows it::

    N(s, a, s') <- 0, R(s, a) <- 0                     (s' ranges over the states and "ended")
    for every decision, in each of B environments:
        a = a random available maneuver with probability epsilon(t), else argmax_avail Q(s, .)
        count the step: N(s, a, s') += 1 (s' = "ended" after a crash), R(s, a) += r
        every `solve_every` decisions, solve the estimated MDP
            P(s' | s, a) = N(s, a, s') / N(s, a),   r(s, a) = R(s, a) / N(s, a)
        value iteration, one sweep:   V_k+1(s) = max_avail(s) [ r(s, a) + gamma P(. | s, a) V_k ]
        policy iteration: evaluate pi by sweeps of its own backup, then pi <- greedy(Q); until
        pi is stable
        until the Bellman residual max_s |V_k+1(s) - V_k(s)| < tolerance (or max_sweeps)

A time limit is no part of the MDP (the state does not hold the time): a truncated step counts as
a step to its s'. An (s, a) never tried has no model: its value stays 0, a crash's, so the greedy
policy keeps to what it has seen survive. "Available" at s is every maneuver that was available
whenever s was met (the grid leaves some lane facts out of the state); acting masks with the
real mask. The model is sparse (a dict of counts), so a grid of thousands of states is cheap.

Each solve reports its final residual and number of sweeps to the training log; the residual of
every sweep of every solve is in the checkpoint (``residuals``), and each solve warm-starts from
the last values. Only numpy and gymnasium.spaces here (torch only for the checkpoint tensors).
"""

from __future__ import annotations

from dataclasses import asdict, dataclass
from typing import Any

import numpy as np
from gymnasium import spaces

from drive_rl.agents.base import ActOutput, Transition, check_ranges
from drive_rl.agents.exploration import explore_masked, linear_epsilon
from drive_rl.agents.tabular import masked_greedy, state_indices, table_shape


@dataclass(frozen=True)
class ModelBasedConfig:
    gamma: float = 0.8
    """Discount factor per decision."""
    solve_every: int = 1_000
    """Decisions (summed over environments) between two solves of the estimated MDP."""
    tolerance: float = 1e-6
    """A solve stops once the Bellman residual (largest change of a value in a sweep) is below."""
    max_sweeps: int = 1_000
    """Sweeps at most per solve (policy iteration: per policy evaluation)."""
    epsilon_start: float = 1.0
    """Exploration probability at the first decision, while the model is being counted."""
    epsilon_end: float = 0.05
    """Exploration probability once the schedule has decayed."""
    epsilon_decay_steps: int = 10_000
    """Decisions over which epsilon decays linearly from start to end."""

    def __post_init__(self) -> None:
        checks = {
            "gamma": (0.0 <= self.gamma < 1.0, "in [0, 1)"),
            "solve_every": (self.solve_every > 0, "above 0"),
            "tolerance": (self.tolerance > 0, "above 0"),
            "max_sweeps": (self.max_sweeps > 0, "above 0"),
            "epsilon_start": (0.0 <= self.epsilon_start <= 1.0, "in [0, 1]"),
            "epsilon_end": (0.0 <= self.epsilon_end <= 1.0, "in [0, 1]"),
            "epsilon_decay_steps": (self.epsilon_decay_steps >= 0, "0 or above"),
        }
        check_ranges("model-based", self, checks)


class FiniteModel:
    """The counted MDP: N(s, a, s') sparse, N(s, a), R(s, a) summed, availability seen."""

    def __init__(self, n_states: int, n_actions: int) -> None:
        self.n_states, self.n_actions = n_states, n_actions
        self.ended = n_states  # the successor index of a crash (absorbing, value 0)
        self.transitions: dict[int, int] = {}  # (s * A + a) * (S + 1) + s' -> count
        self.tries = np.zeros((n_states, n_actions), np.int64)  # N(s, a)
        self.reward_sum = np.zeros((n_states, n_actions), np.float64)  # sum of R(s, a)
        self.available = np.zeros((n_states, n_actions), bool)  # available whenever s was met
        self.met = np.zeros(n_states, bool)

    def add(self, s: int, mask: np.ndarray, a: int, r: float, s_next: int, ended: bool) -> None:
        self.available[s] = mask if not self.met[s] else self.available[s] & mask
        self.met[s] = True
        key = (s * self.n_actions + a) * (self.n_states + 1) + (self.ended if ended else s_next)
        self.transitions[key] = self.transitions.get(key, 0) + 1
        self.tries[s, a] += 1
        self.reward_sum[s, a] += r

    def arrays(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """The estimate as flat arrays: per nonzero entry its (s, a) pair index, s' and
        probability; and r(s, a) flat (S * A,)."""
        keys = np.fromiter(self.transitions, np.int64, len(self.transitions))
        counts = np.fromiter(self.transitions.values(), np.float64, len(self.transitions))
        pair, successor = np.divmod(keys, self.n_states + 1)
        tries = self.tries.reshape(-1).astype(np.float64)
        probability = counts / tries[pair]
        reward = self.reward_sum.reshape(-1) / np.maximum(tries, 1.0)
        return pair, successor, probability, reward

    def state_dict(self) -> dict[str, Any]:
        import torch

        keys = np.fromiter(self.transitions, np.int64, len(self.transitions))
        counts = np.fromiter(self.transitions.values(), np.int64, len(self.transitions))
        return {
            "keys": torch.from_numpy(keys),
            "counts": torch.from_numpy(counts),
            "tries": torch.from_numpy(self.tries.copy()),
            "reward_sum": torch.from_numpy(self.reward_sum.copy()),
            "available": torch.from_numpy(self.available.copy()),
            "met": torch.from_numpy(self.met.copy()),
        }

    def load_state_dict(self, state: dict[str, Any]) -> None:
        keys, counts = state["keys"].tolist(), state["counts"].tolist()
        self.transitions = dict(zip(keys, counts, strict=True))
        for name in ("tries", "reward_sum", "available", "met"):
            getattr(self, name)[:] = state[name].numpy()


class Solver:
    """Bellman backups on a :class:`FiniteModel`'s arrays."""

    def __init__(self, model: FiniteModel, gamma: float) -> None:
        self.pair, self.successor, self.probability, self.reward = model.arrays()
        self.gamma = gamma
        self.shape = (model.n_states, model.n_actions)
        tried = model.tries > 0
        # the maneuvers the max runs over: available whenever met, and tried (others are worth 0)
        self.choices = model.available & tried  # (S, A)
        self.has_choice = self.choices.any(axis=1)  # (S,)

    def q(self, values: np.ndarray) -> np.ndarray:
        """(S,) values -> (S, A): r(s, a) + gamma * sum_s' P(s' | s, a) V(s'), V(ended) = 0."""
        extended = np.append(values, 0.0)  # (S + 1,)
        expected = np.bincount(
            self.pair,
            weights=self.probability * extended[self.successor],
            minlength=self.shape[0] * self.shape[1],
        )
        return (self.reward + self.gamma * expected).reshape(self.shape)

    def greedy_values(self, q: np.ndarray) -> np.ndarray:
        best = np.where(self.choices, q, -np.inf).max(axis=1)
        return np.where(self.has_choice, best, 0.0)  # (S,)

    def greedy_policy(self, q: np.ndarray) -> np.ndarray:
        return masked_greedy(q, self.choices)  # (S,)


class ValueIteration:
    """Counts the simulator's transitions, solves them by value iteration every
    ``solve_every`` decisions, acts epsilon-greedily on the solution."""

    name = "value-iteration"
    overlaps_learning = True  # it learns from whatever it saw: acting may lag a step behind

    def __init__(
        self,
        observation_space: spaces.Space,
        action_space: spaces.Space,
        config: ModelBasedConfig,
        seed: int,
    ) -> None:
        self.config = config
        self.n_states, self.n_actions = table_shape(self.name, observation_space, action_space)
        self.model = FiniteModel(self.n_states, self.n_actions)
        self.q = np.zeros((self.n_states, self.n_actions), np.float64)  # (S, A) the solution's
        self.values = np.zeros(self.n_states, np.float64)  # (S,) warm start of the next solve
        self.residuals: list[list[float]] = []  # per solve, the residual after each sweep
        self.rng = np.random.default_rng(seed)
        self.decisions = 0
        self.solves = 0

    # --- acting --------------------------------------------------------------------------------
    def epsilon(self) -> float:
        c = self.config
        return linear_epsilon(c.epsilon_start, c.epsilon_end, c.epsilon_decay_steps, self.decisions)

    def policy(self) -> np.ndarray:
        """(S,) the greedy maneuver of each state under the last solution (unmasked)."""
        return masked_greedy(self.q, self.model.available | ~self.model.met[:, None])

    def act(self, obs: np.ndarray, mask: np.ndarray, *, explore: bool) -> ActOutput:
        states = state_indices(obs)
        q = self.q[states]  # (B, A)
        actions = masked_greedy(q, np.asarray(mask, bool)).astype(np.int64)
        if explore:
            explore_masked(actions, mask, self.epsilon(), self.rng)
        return ActOutput(actions=actions, extras={"q_values": q.astype(np.float32)})

    # --- learning ------------------------------------------------------------------------------
    def observe(self, t: Transition) -> dict[str, float]:
        states, next_states = state_indices(t.obs), state_indices(t.next_obs)
        for i in range(len(t.actions)):
            self.model.add(
                int(states[i]),
                np.asarray(t.mask[i], bool),
                int(t.actions[i]),
                float(t.rewards[i]),
                int(next_states[i]),
                bool(t.terminated[i]),
            )
        self.decisions += len(t.actions)
        if self.solves >= self.decisions // self.config.solve_every:
            return {}
        self.solves = self.decisions // self.config.solve_every
        trace = self.solve()
        return {
            "bellman_residual": trace[-1],
            "sweeps": float(len(trace)),
            "states_met": float(self.model.met.sum()),
            "epsilon": self.epsilon(),
        }

    def solve(self) -> list[float]:
        """Solve the model as counted so far into ``q`` and ``values``; the residual per sweep."""
        solver = Solver(self.model, self.config.gamma)
        trace = self._iterate(solver)
        self.residuals.append(trace)
        return trace

    def _iterate(self, solver: Solver) -> list[float]:
        trace: list[float] = []
        values = self.values
        for _ in range(self.config.max_sweeps):
            q = solver.q(values)
            new = solver.greedy_values(q)
            trace.append(float(np.max(np.abs(new - values), initial=0.0)))
            values = new
            if trace[-1] < self.config.tolerance:
                break
        self.q, self.values = solver.q(values), values
        return trace

    # --- checkpoints ---------------------------------------------------------------------------
    def state_dict(self) -> dict[str, Any]:
        import torch

        return {
            "config": asdict(self.config),
            "model": self.model.state_dict(),
            "q": torch.from_numpy(self.q.copy()),
            "values": torch.from_numpy(self.values.copy()),
            "policy": torch.from_numpy(self.policy()),
            "residuals": [list(r) for r in self.residuals],
            "rng": self.rng.bit_generator.state,
            "decisions": self.decisions,
            "solves": self.solves,
        }

    def load_state_dict(self, state: dict[str, Any]) -> None:
        q = state["q"].numpy()
        if q.shape != self.q.shape:
            raise ValueError(
                f"model of {q.shape[0]} states x {q.shape[1]} maneuvers, this scenario has "
                f"{self.n_states} x {self.n_actions}"
            )
        self.model.load_state_dict(state["model"])
        self.q[:] = q
        self.values[:] = state["values"].numpy()
        self.residuals = [[float(x) for x in r] for r in state["residuals"]]
        self.rng.bit_generator.state = state["rng"]
        self.decisions = int(state["decisions"])
        self.solves = int(state["solves"])


class PolicyIteration(ValueIteration):
    """The same model, solved by policy iteration: evaluate the policy by sweeps of its own
    backup, improve it greedily, until it is stable. The trace holds the residual of every
    evaluation sweep; a policy that stops changing ends the solve."""

    name = "policy-iteration"

    def _iterate(self, solver: Solver) -> list[float]:
        trace: list[float] = []
        values = self.values
        rows = np.arange(self.n_states)
        policy = solver.greedy_policy(solver.q(values))
        while len(trace) < self.config.max_sweeps:
            for _ in range(self.config.max_sweeps - len(trace)):  # evaluate the policy
                new = np.where(solver.has_choice, solver.q(values)[rows, policy], 0.0)
                trace.append(float(np.max(np.abs(new - values), initial=0.0)))
                values = new
                if trace[-1] < self.config.tolerance:
                    break
            improved = solver.greedy_policy(solver.q(values))
            q = solver.q(values)
            # a tie is no improvement: only a strictly better maneuver changes the policy
            better = q[rows, improved] > q[rows, policy] + self.config.tolerance
            if not better.any():
                break
            policy = np.where(better, improved, policy)
        self.q, self.values = solver.q(values), values
        return trace
