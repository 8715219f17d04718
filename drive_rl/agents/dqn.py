"""Deep Q-learning (Mnih et al. 2015) with double-DQN targets, an optional dueling head and n-step
returns, for a discrete set of maneuvers some of which may be unavailable.

The algorithm box, as the code below follows it::

    initialise Q(s, a; theta), target Q(s, a; theta^-) <- theta, replay buffer D (a ring)
    for every decision t, in each of B environments:
        a_t = random available maneuver with probability epsilon(t), else argmax_avail Q(s_t, a)
        store (s_t, a_t, R_t^(n), gamma^n * (1 - terminal), s_{t+n}, avail(s_{t+n})) in D
        every `train_every` decisions once `learning_starts` are stored, `gradient_steps` times:
            sample a minibatch from D                    (uniform; or prioritised: P(i) ~ p_i^alpha)
            a* = argmax_avail Q(s', a; theta)            (double DQN; theta^- without it)
            y  = R + discount * Q(s', a*; theta^-)       (discount = 0 after a crash: no bootstrap)
            minimise w * Huber(Q(s, a; theta) - y) with Adam, gradient norm clipped
                                                         (w = 1; prioritised: importance weights,
                                                          p_i <- |TD error| + eps; Schaul 2016)
        every `target_update_every` decisions: theta^- <- theta (or Polyak averaging with tau < 1)

Unavailable maneuvers are masked in the greedy choice, in the random choice and in the bootstrap
target. A time-limit truncation bootstraps from the true final observation; termination does not.

Only numpy, torch and gymnasium.spaces here: the agent sees arrays, never the env.
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import torch
from gymnasium import spaces
from torch import nn

from drive_rl.agents.base import (
    SAVED_IF_SET,
    ActOutput,
    Transition,
    check_ranges,
    config_dict,
    earlier_checkpoint,
    replay_checks,
)
from drive_rl.agents.exploration import explore_masked, linear_epsilon
from drive_rl.agents.networks import NETWORKS, attention_rows, body
from drive_rl.agents.optim import adam, adam_step, clip_grad_norm
from drive_rl.errors import UserError
from drive_rl.spaces import VehicleRows


@dataclass(frozen=True)
class DQNConfig:
    network: str = "mlp"
    """The Q-network's body: ``mlp`` over the flat observation, or ``ego_attention`` (the ego's
    row queries the other vehicles' rows, ``agents/networks.py``: the same Q-values whatever
    order the vehicles come in)."""
    hidden: tuple[int, ...] = (256, 256)
    """Widths of the hidden layers of the Q-network (ReLU); ``mlp`` only (ego attention's sizes
    are the paper's)."""
    lr: float = 5e-4
    """Adam learning rate (from ``lr_decay_start`` on, see ``lr_decay_steps``)."""
    lr_decay_steps: int = field(default=0, metadata=SAVED_IF_SET)
    """Decisions (summed over environments) over which the learning rate falls linearly from
    ``lr`` to ``lr_end``, from decision ``lr_decay_start`` on; ``lr_end`` after. 0: off (``lr``
    throughout). E.g. after a teacher's fade: start at its end, so the policy that drives alone
    settles instead of wandering between checkpoints."""
    lr_decay_start: int = field(default=0, metadata=SAVED_IF_SET)
    """The decision at which the learning-rate decay begins."""
    lr_end: float = field(default=5e-5, metadata=SAVED_IF_SET)
    """The learning rate at the end of the decay."""
    gamma: float = 0.8
    """Discount factor per decision."""
    batch_size: int = 32
    """Transitions per gradient step."""
    buffer_size: int = 15_000
    """Replay capacity in transitions (preallocated; refused up front if it would not fit)."""
    learning_starts: int = 200
    """Decisions stored before the first gradient step."""
    train_every: int = 1
    """Decisions (summed over environments) between two rounds of gradient steps."""
    gradient_steps: int = 1
    """Gradient steps per round."""
    target_update_every: int = 50
    """Decisions between two target-network refreshes (hard copy when ``tau`` is 1)."""
    tau: float = 1.0
    """Target refresh: 1 copies the network; below 1, Polyak averaging after every gradient step."""
    epsilon_start: float = 1.0
    """Exploration probability at the first decision."""
    epsilon_end: float = 0.05
    """Exploration probability once the schedule has decayed."""
    epsilon_decay_steps: int = 2_000
    """Decisions over which epsilon decays linearly from start to end."""
    double: bool = True
    """Double DQN: pick the bootstrap maneuver with the online network, value it with the target."""
    dueling: bool = False
    """Dueling head: Q = V + A - mean(A)."""
    n_step: int = 1
    """Return horizon of each stored transition (1 is one-step Q-learning)."""
    max_grad_norm: float = 10.0
    """Gradient norm clip."""
    huber_delta: float = 1.0
    """Where the Huber loss turns from quadratic to linear."""
    prioritized: bool = False
    """Prioritised replay (Schaul et al. 2016): sample transitions by their last TD error, so the
    rare crashes are replayed more often than the many uneventful steps."""
    priority_alpha: float = 0.6
    """How strongly priorities shape sampling (0 is uniform)."""
    priority_beta_start: float = 0.4
    """Importance-weight exponent at the first decision; it rises linearly to 1."""
    priority_beta_steps: int = 20_000
    """Decisions over which beta reaches 1."""
    priority_eps: float = 1e-3
    """Added to |TD error| so no transition's probability is zero."""
    shield_margin: float = 0.0
    """Where the scenario has a safety shield (its judgement arrives as ``next_unsafe``): a
    large-margin loss, as DQfD's for demonstrations (Hester et al. 2018), that keeps the best
    maneuver the shield judged unsafe at least this far below the best safe one,
    max(0, max_unsafe Q + margin - max_safe Q), on every replayed state. The policy then keeps
    to what the shield allows where no shield is (train on ``highway-shielded-loose``, drive
    ``highway``). 0: off."""

    def __post_init__(self) -> None:
        checks = {
            "network": (self.network in NETWORKS, f"one of {', '.join(NETWORKS)}"),
            "hidden": (
                all(w > 0 for w in self.hidden) and len(self.hidden) > 0,
                "a non-empty list of widths above 0",
            ),
            "lr": (self.lr > 0, "above 0"),
            "lr_decay_steps": (self.lr_decay_steps >= 0, "0 or above"),
            "lr_decay_start": (self.lr_decay_start >= 0, "0 or above"),
            "lr_end": (self.lr_end > 0, "above 0"),
            **replay_checks(self),
            "target_update_every": (self.target_update_every > 0, "above 0"),
            "tau": (0.0 < self.tau <= 1.0, "in (0, 1]"),
            "epsilon_start": (0.0 <= self.epsilon_start <= 1.0, "in [0, 1]"),
            "epsilon_end": (0.0 <= self.epsilon_end <= 1.0, "in [0, 1]"),
            "epsilon_decay_steps": (self.epsilon_decay_steps >= 0, "0 or above"),
            "n_step": (self.n_step >= 1, "1 or above"),
            "max_grad_norm": (self.max_grad_norm > 0, "above 0"),
            "huber_delta": (self.huber_delta > 0, "above 0"),
            "priority_alpha": (0.0 <= self.priority_alpha <= 1.0, "in [0, 1]"),
            "priority_beta_start": (0.0 <= self.priority_beta_start <= 1.0, "in [0, 1]"),
            "priority_beta_steps": (self.priority_beta_steps >= 0, "0 or above"),
            "priority_eps": (self.priority_eps > 0, "above 0"),
            "shield_margin": (self.shield_margin >= 0, "0 or above"),
        }
        check_ranges("dqn", self, checks)


class QNetwork(nn.Module):
    """A body (MLP, or ego attention over the ``rows``) from observations to one Q-value per
    maneuver, optionally with a dueling head."""

    def __init__(
        self,
        obs_dim: int,
        n_actions: int,
        hidden: tuple[int, ...],
        dueling: bool,
        rows: VehicleRows | None = None,
    ):
        super().__init__()
        self.body, width = body(obs_dim, rows, hidden)
        self.dueling = dueling
        self.advantage = nn.Linear(width, n_actions)
        self.value = nn.Linear(width, 1) if dueling else None
        self._layers = _plain_layers(self.body, self.advantage) if not dueling else None

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        if self._layers is not None:  # the MLP's own calls, without nn.Module's per-call work
            z = obs
            for weight, bias, relu in self._layers:
                z = nn.functional.linear(z, weight, bias)  # what nn.Linear calls
                if relu:
                    z = torch.relu(z)  # what nn.ReLU calls
            return z  # (B, A)
        z = self.body(obs)  # (B, H)
        a = self.advantage(z)  # (B, A)
        if self.value is None:
            return a
        return self.value(z) + a - a.mean(dim=1, keepdim=True)  # (B, A)


def _plain_layers(
    body: nn.Module, head: nn.Linear
) -> list[tuple[torch.Tensor, torch.Tensor | None, bool]] | None:
    """(weight, bias, ReLU after it) of each Linear of an MLP body (Linear and ReLU modules in
    a Sequential) and then of the head; None for any other body. A network's forward is about
    3 us of Python per module call (hooks, dispatch) beside some 20 us of arithmetic for a
    decision's single row; with these, the same ``linear`` and ``relu`` calls on the same
    parameters (``load_state_dict`` copies into them in place) skip it."""
    if not isinstance(body, nn.Sequential):
        return None
    layers: list[tuple[torch.Tensor, torch.Tensor | None, bool]] = []
    for module in body:
        if isinstance(module, nn.Linear):
            layers.append((module.weight, module.bias, False))
        elif isinstance(module, nn.ReLU) and not module.inplace and layers and not layers[-1][2]:
            weight, bias, _ = layers[-1]
            layers[-1] = (weight, bias, True)
        else:
            return None
    return [*layers, (head.weight, head.bias, False)]


class ReplayBuffer:
    """A preallocated ring of (n-step) transitions; ``discount`` is gamma^k, or 0 after a crash."""

    def __init__(self, capacity: int, obs_dim: int, n_actions: int):
        self.capacity = capacity
        self.obs = np.zeros((capacity, obs_dim), np.float32)
        self.next_obs = np.zeros((capacity, obs_dim), np.float32)
        self.next_mask = np.zeros((capacity, n_actions), bool)
        self.next_unsafe = np.zeros((capacity, n_actions), bool)  # no shield: none unsafe
        self.actions = np.zeros(capacity, np.int64)
        self.returns = np.zeros(capacity, np.float32)
        self.discount = np.zeros(capacity, np.float32)
        self.size = 0
        self.cursor = 0

    @staticmethod
    def bytes_needed(capacity: int, obs_dim: int, n_actions: int) -> int:
        return capacity * (2 * 4 * obs_dim + 2 * n_actions + 8 + 4 + 4)

    def add(self, obs, action, ret, discount, next_obs, next_mask, next_unsafe) -> None:  # type: ignore[no-untyped-def]
        i = self.cursor
        self.obs[i], self.actions[i], self.returns[i] = obs, action, ret
        self.discount[i], self.next_obs[i], self.next_mask[i] = discount, next_obs, next_mask
        self.next_unsafe[i] = False if next_unsafe is None else next_unsafe
        self.cursor = (i + 1) % self.capacity
        self.size = min(self.size + 1, self.capacity)

    def batch(self, idx: np.ndarray) -> dict[str, torch.Tensor]:
        return {
            "obs": torch.from_numpy(self.obs[idx]),
            "actions": torch.from_numpy(self.actions[idx]),
            "returns": torch.from_numpy(self.returns[idx]),
            "discount": torch.from_numpy(self.discount[idx]),
            "next_obs": torch.from_numpy(self.next_obs[idx]),
            "next_mask": torch.from_numpy(self.next_mask[idx]),
            "next_unsafe": torch.from_numpy(self.next_unsafe[idx]),
        }

    def state_dict(self) -> dict[str, Any]:
        n = self.size  # only the filled part: a young buffer makes a small checkpoint
        return {
            "size": self.size,
            "cursor": self.cursor,
            **{k: torch.from_numpy(getattr(self, k)[:n].copy()) for k in self._arrays},
        }

    def load_state_dict(self, state: dict[str, Any]) -> None:
        self.size, self.cursor = int(state["size"]), int(state["cursor"])
        if self.size > self.capacity:
            raise UserError(
                f"replay buffer of {self.size} does not fit buffer_size {self.capacity}"
            )
        missing = [k for k in self._arrays if k not in state]
        if missing:
            raise earlier_checkpoint(f"its replay buffer has no {', '.join(missing)}")
        for k in self._arrays:
            getattr(self, k)[: self.size] = state[k].numpy()

    _arrays = ("obs", "next_obs", "next_mask", "next_unsafe", "actions", "returns", "discount")


class SumTree:
    """Priorities of the replay ring in a binary sum tree: sampling and updates in O(log n).

    Node 1 is the root, node k has children 2k and 2k + 1, leaves start at ``leaf0``."""

    def __init__(self, capacity: int) -> None:
        self.capacity = capacity
        self.leaf0 = max(2, 1 << (capacity - 1).bit_length())
        self.tree = np.zeros(2 * self.leaf0, np.float64)
        self.max_priority = 1.0

    def update(self, idx: np.ndarray, priority: np.ndarray) -> None:
        nodes = np.asarray(idx, np.int64) + self.leaf0
        self.tree[nodes] = priority
        while nodes[0] > 1:  # one level at a time (every leaf is equally deep)
            nodes = np.unique(nodes // 2)
            self.tree[nodes] = self.tree[2 * nodes] + self.tree[2 * nodes + 1]

    def sample(self, rng: np.random.Generator, n: int) -> np.ndarray:
        """n slots, stratified: one uniform draw in each of n equal slices of the total."""
        mass = (np.arange(n) + rng.random(n)) * (self.tree[1] / n)
        nodes = np.ones(n, np.int64)
        while nodes[0] < self.leaf0:
            left = 2 * nodes
            # rounding must never walk into the empty right part of the tree
            go_right = (mass >= self.tree[left]) & (self.tree[left + 1] > 0)
            mass = np.where(go_right, mass - self.tree[left], mass)
            nodes = np.where(go_right, left + 1, left)
        return nodes - self.leaf0

    def probabilities(self, idx: np.ndarray) -> np.ndarray:
        return self.tree[np.asarray(idx) + self.leaf0] / self.tree[1]


def available_memory_bytes() -> int | None:
    """Free memory (MemAvailable) [bytes], None where it cannot be read."""
    try:
        with open("/proc/meminfo") as f:
            for line in f:
                if line.startswith("MemAvailable:"):
                    return int(line.split()[1]) * 1024
    except OSError:
        pass
    try:
        return os.sysconf("SC_AVPHYS_PAGES") * os.sysconf("SC_PAGE_SIZE")
    except (ValueError, OSError, AttributeError):
        return None


def masked_argmax(q: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
    """argmax over available maneuvers; a row with none available falls back to all."""
    mask = mask | ~mask.any(dim=1, keepdim=True)
    return q.masked_fill(~mask, -torch.inf).argmax(dim=1)  # (B,)


def shield_margin_loss(
    q: torch.Tensor, mask: torch.Tensor, unsafe: torch.Tensor, rows: torch.Tensor, margin: float
) -> torch.Tensor:
    """mean over the batch of max(0, max_unsafe Q + margin - max_safe Q), on the ``rows`` that
    have both an unsafe and a safe available maneuver (others add 0): it lowers the best unsafe
    value and raises the best safe one, as DQfD's loss does for the demonstrated action (holding
    the safe one fixed was no better: docs/benchmarks.md). (N, A) x3, (N,) -> ()."""
    safe = mask & ~unsafe
    rows = rows & unsafe.any(1) & safe.any(1)
    if not bool(rows.any()):
        return q.sum() * 0.0
    q, safe, unsafe = q[rows], safe[rows], unsafe[rows]
    best_safe = q.masked_fill(~safe, -torch.inf).amax(1)
    best_unsafe = q.masked_fill(~unsafe, -torch.inf).amax(1)
    return torch.relu(best_unsafe + margin - best_safe).sum() / len(rows)


class DQN:
    """Deep Q-learning agent for the one training loop (see ``agents/base.py``)."""

    name = "dqn"
    overlaps_learning = True  # off-policy: the loop may learn from step t while t+1 simulates

    def __init__(
        self,
        observation_space: spaces.Space,
        action_space: spaces.Space,
        config: DQNConfig,
        seed: int,
    ) -> None:
        if not isinstance(action_space, spaces.Discrete):
            raise UserError(f"dqn needs a discrete action space, got {action_space}")
        assert observation_space.shape is not None
        self.config = config
        self.obs_dim = int(np.prod(observation_space.shape))
        self.n_actions = int(action_space.n)
        rows = attention_rows(self.name, config.network, observation_space)
        need = ReplayBuffer.bytes_needed(config.buffer_size, self.obs_dim, self.n_actions)
        available = available_memory_bytes()
        if available is not None and need > 0.8 * available:
            raise UserError(
                f"dqn: buffer_size = {config.buffer_size} needs {need / 2**30:.1f} GiB of memory, "
                f"only {available / 2**30:.1f} GiB available; choose a smaller buffer_size"
            )
        torch.set_num_threads(1)
        self.rng = np.random.default_rng(seed)
        with torch.random.fork_rng(devices=[]):  # networks from our seed, global RNG untouched
            torch.manual_seed(seed)
            self.q = QNetwork(self.obs_dim, self.n_actions, config.hidden, config.dueling, rows)
        self.q_target = QNetwork(self.obs_dim, self.n_actions, config.hidden, config.dueling, rows)
        self.q_target.load_state_dict(self.q.state_dict())
        self.q_target.requires_grad_(False)
        self._parameters = list(self.q.parameters())  # the optimizer's one group, in its order
        self.optimizer = adam(self._parameters, lr=config.lr, fused=True)
        self.buffer = ReplayBuffer(config.buffer_size, self.obs_dim, self.n_actions)
        self.priorities = SumTree(config.buffer_size) if config.prioritized else None
        self.decisions = 0  # decisions observed, summed over environments
        self.updates = 0  # gradient steps taken
        self.rounds = 0  # training rounds done (one every `train_every` decisions)
        self.target_refreshes = 0
        # n-step: per environment, the last steps not yet stored: (obs, mask, action, reward)
        self._pending: dict[int, list[tuple[np.ndarray, int, float]]] = {}

    def learning_rate(self) -> float:
        """The learning rate at the current decision (``lr`` unless ``lr_decay_steps``)."""
        c = self.config
        if c.lr_decay_steps <= 0:
            return c.lr
        fraction = min(1.0, max(0.0, (self.decisions - c.lr_decay_start) / c.lr_decay_steps))
        return c.lr + fraction * (c.lr_end - c.lr)

    # --- acting --------------------------------------------------------------------------------
    def epsilon(self) -> float:
        c = self.config
        return linear_epsilon(c.epsilon_start, c.epsilon_end, c.epsilon_decay_steps, self.decisions)

    def act(self, obs: np.ndarray, mask: np.ndarray, *, explore: bool) -> ActOutput:
        with torch.no_grad():
            q = self.q(torch.as_tensor(obs, dtype=torch.float32))  # (B, A)
        # a copy: the env's info hands its masks out read-only, which torch warns about
        greedy = masked_argmax(q, torch.tensor(mask, dtype=torch.bool)).numpy()
        actions = greedy.astype(np.int64)
        if explore:
            explore_masked(actions, mask, self.epsilon(), self.rng)
        return ActOutput(actions=actions, extras={"q_values": q.numpy().astype(np.float32)})

    # --- learning ------------------------------------------------------------------------------
    def observe(self, t: Transition) -> dict[str, float]:
        c = self.config
        b = len(t.actions)
        envs = range(b) if t.envs is None else [int(e) for e in t.envs]
        for i, env in enumerate(envs):
            self._store(
                env,
                t.obs[i],
                int(t.actions[i]),
                float(t.rewards[i]),
                t.next_obs[i],
                t.next_mask[i],
                None if t.next_unsafe is None else t.next_unsafe[i],
                bool(t.terminated[i]),
                bool(t.truncated[i]),
            )
        self.decisions += b
        losses = []
        if self.decisions >= c.learning_starts:
            while self.rounds < self.decisions // c.train_every:
                self.rounds += 1
                for _ in range(c.gradient_steps):
                    losses.append(self._gradient_step())
        else:
            self.rounds = self.decisions // c.train_every
        if c.tau >= 1.0:
            while self.target_refreshes < self.decisions // c.target_update_every:
                self.target_refreshes += 1
                self.q_target.load_state_dict(self.q.state_dict())
        if not losses:
            return {}
        out = {"loss": float(np.mean(losses)), "epsilon": self.epsilon()}
        if c.lr_decay_steps > 0:  # only then: every other run's metrics stay as they were
            out["lr"] = self.learning_rate()
        return out

    def _store(
        self,
        env: int,
        obs: np.ndarray,
        action: int,
        reward: float,
        next_obs: np.ndarray,
        next_mask: np.ndarray,
        next_unsafe: np.ndarray | None,
        terminated: bool,
        truncated: bool,
    ) -> None:
        """Keep the last n steps of each env; store an n-step transition when one is complete."""
        n = self.config.n_step
        pending = self._pending.setdefault(env, [])
        pending.append((np.array(obs, np.float32), action, reward))
        if terminated or truncated:
            while pending:  # the episode ended: every pending step gets a (shorter) return
                bootstrap = not terminated
                self._store_first(pending, next_obs, next_mask, next_unsafe, bootstrap=bootstrap)
            return
        if len(pending) == n:
            self._store_first(pending, next_obs, next_mask, next_unsafe, bootstrap=True)

    def _store_first(
        self,
        pending: list,
        next_obs: np.ndarray,
        next_mask: np.ndarray,
        next_unsafe: np.ndarray | None,
        *,
        bootstrap: bool,
    ) -> None:
        gamma = self.config.gamma
        ret = sum(gamma**k * r for k, (_, _, r) in enumerate(pending))
        discount = gamma ** len(pending) if bootstrap else 0.0
        obs, action, _ = pending.pop(0)
        if self.priorities is not None:  # new transitions are replayed at least once, soon
            slot = np.array([self.buffer.cursor])
            self.priorities.update(slot, np.array([self.priorities.max_priority]))
        self.buffer.add(obs, action, ret, discount, next_obs, next_mask, next_unsafe)

    def _gradient_step(self) -> float:
        c = self.config
        if self.priorities is None:
            idx = self.rng.integers(0, self.buffer.size, c.batch_size)
        else:
            idx = self.priorities.sample(self.rng, c.batch_size)
        batch = self.buffer.batch(idx)
        # with the shield margin, the online network's Q(s') also learns (see shield_margin_loss)
        q_next_online = self.q(batch["next_obs"]) if c.shield_margin > 0 else None  # (N, A)
        with torch.no_grad():
            q_next_target = self.q_target(batch["next_obs"])  # (N, A)
            if not c.double:
                chooser = q_next_target
            elif q_next_online is not None:
                chooser = q_next_online.detach()
            else:
                chooser = self.q(batch["next_obs"])
            a_star = masked_argmax(chooser, batch["next_mask"])  # (N,)
            q_next = q_next_target.gather(1, a_star[:, None]).squeeze(1)  # (N,)
            y = batch["returns"] + batch["discount"] * q_next  # (N,)
        q = self.q(batch["obs"]).gather(1, batch["actions"][:, None]).squeeze(1)  # (N,)
        if self.priorities is None:
            loss = nn.functional.huber_loss(q, y, delta=c.huber_delta)
        else:
            weights = torch.from_numpy(self._importance_weights(idx))  # (N,)
            elementwise = nn.functional.huber_loss(q, y, delta=c.huber_delta, reduction="none")
            loss = (weights * elementwise).mean()
            td = (q.detach() - y).abs().numpy().astype(np.float64) + c.priority_eps
            new = td**c.priority_alpha
            self.priorities.update(idx, new)
            self.priorities.max_priority = max(self.priorities.max_priority, float(new.max()))
        if q_next_online is not None:
            acted_in = batch["discount"] > 0  # a crash's final state is never acted in
            mask, unsafe = batch["next_mask"], batch["next_unsafe"]
            loss = loss + shield_margin_loss(q_next_online, mask, unsafe, acted_in, c.shield_margin)
        for p in self._parameters:  # optimizer.zero_grad(set_to_none=True), without its Python
            p.grad = None
        if c.lr_decay_steps > 0:  # set from the decision count, so a resume needs nothing more
            self.optimizer.param_groups[0]["lr"] = self.learning_rate()
        loss.backward()
        clip_grad_norm(self._parameters, c.max_grad_norm)
        adam_step(self.optimizer)
        self.updates += 1
        if c.tau < 1.0:
            with torch.no_grad():
                for p_t, p in zip(self.q_target.parameters(), self.q.parameters(), strict=True):
                    p_t.lerp_(p, c.tau)
        return float(loss.item())

    def _importance_weights(self, idx: np.ndarray) -> np.ndarray:
        """(N * P(i))^-beta, divided by the largest in the batch (Schaul et al. 2016)."""
        c = self.config
        assert self.priorities is not None
        fraction = min(1.0, self.decisions / max(c.priority_beta_steps, 1))
        beta = c.priority_beta_start + fraction * (1.0 - c.priority_beta_start)
        p = np.maximum(self.priorities.probabilities(idx), 1e-12)
        w = (self.buffer.size * p) ** -beta
        return (w / w.max()).astype(np.float32)

    # --- checkpoints ---------------------------------------------------------------------------
    def state_dict(self) -> dict[str, Any]:
        return {
            "config": config_dict(self.config),
            "q": self.q.state_dict(),
            "q_target": self.q_target.state_dict(),
            "optimizer": self.optimizer.state_dict(),
            "buffer": self.buffer.state_dict(),
            "priorities": None
            if self.priorities is None
            else {
                "tree": torch.from_numpy(self.priorities.tree.copy()),
                "max": self.priorities.max_priority,
            },
            "rng": self.rng.bit_generator.state,
            "counters": {
                "decisions": self.decisions,
                "updates": self.updates,
                "rounds": self.rounds,
                "target_refreshes": self.target_refreshes,
            },
            "pending": {
                str(env): [(torch.from_numpy(o.copy()), a, r) for o, a, r in steps]
                for env, steps in self._pending.items()
            },
        }

    def load_state_dict(self, state: dict[str, Any]) -> None:
        self.q.load_state_dict(state["q"])
        self.q_target.load_state_dict(state["q_target"])
        self.optimizer.load_state_dict(state["optimizer"])
        self.buffer.load_state_dict(state["buffer"])
        if self.priorities is not None:
            saved = state.get("priorities")
            if saved is None or saved["tree"].shape != self.priorities.tree.shape:
                raise UserError("checkpoint has no replay priorities for this buffer_size")
            self.priorities.tree[:] = saved["tree"].numpy()
            self.priorities.max_priority = float(saved["max"])
        self.rng.bit_generator.state = state["rng"]
        counters = state["counters"]
        self.decisions = int(counters["decisions"])
        self.updates = int(counters["updates"])
        self.rounds = int(counters["rounds"])
        self.target_refreshes = int(counters["target_refreshes"])
        self._pending = {
            int(env): [(o.numpy().copy(), int(a), float(r)) for o, a, r in steps]
            for env, steps in state["pending"].items()
        }
