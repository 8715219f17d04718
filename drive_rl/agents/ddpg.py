"""DDPG (Lillicrap et al. 2016) and TD3 (Fujimoto et al. 2018) for a continuous (``Box``) action.

The algorithm box, as the code below follows it (TD3's three changes marked; DDPG is TD3 with
one critic, ``policy_delay`` 1 and no target smoothing)::

    initialise actor mu(s; phi), critics Q_j(s, a; theta_j) (j = 1, or 1 and 2 for TD3),
        target copies phi^- <- phi, theta_j^- <- theta_j, replay buffer D (a ring)
    for every decision t, in each of B environments:
        a_t = uniform in the box for the first `learning_starts` decisions, else
              clip(mu(s_t) + noise_t)        (Gaussian N(0, sigma), or Ornstein-Uhlenbeck per env)
        store (s_t, a_t, r_t, gamma * (1 - terminal), s_{t+1}) in D
        every `train_every` decisions once `learning_starts` are stored, `gradient_steps` times:
            sample a minibatch from D (uniform)
            a' = clip(mu(s'; phi^-) + clip(eps, -c, c))      eps ~ N(0, sigma~)  (TD3: smoothing)
            y  = r + discount * min_j Q_j(s', a'; theta_j^-)                      (TD3: clipped
                                                                                   double Q)
            minimise sum_j (Q_j(s, a) - y)^2 with Adam
            every `policy_delay`-th step (TD3: delayed policy updates):
                maximise Q_1(s, mu(s)) over phi with Adam
                soft updates: phi^- <- tau phi + (1 - tau) phi^-, theta_j^- likewise

The actor acts in [-1, 1]^K (tanh); the env gets the command scaled to the action space's
bounds, and the buffer keeps the [-1, 1] one. A time-limit truncation bootstraps from the true
final observation; termination does not. Every random number (exploration, sampling, target
smoothing) comes from the agent's one numpy generator, so a resumed run draws the same ones.

Only numpy, torch and gymnasium.spaces here: the agent sees arrays, never the env.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass
from typing import Any

import numpy as np
import torch
from gymnasium import spaces
from torch import nn

from drive_rl.agents.base import (
    ActOutput,
    Transition,
    check_ranges,
    earlier_checkpoint,
    replay_checks,
)
from drive_rl.agents.dqn import available_memory_bytes
from drive_rl.errors import UserError

NOISE_KINDS = ("gaussian", "ou", "none")


@dataclass(frozen=True)
class DDPGConfig:
    hidden: tuple[int, ...] = (400, 300)
    """Widths of the hidden layers of the actor and of each critic (ReLU), as in both papers."""
    actor_lr: float = 1e-3
    """Adam learning rate of the actor."""
    critic_lr: float = 1e-3
    """Adam learning rate of the critic(s)."""
    gamma: float = 0.99
    """Discount factor per decision."""
    tau: float = 0.005
    """Soft target update: target <- tau * online + (1 - tau) * target, after each actor update."""
    batch_size: int = 256
    """Transitions per gradient step."""
    buffer_size: int = 100_000
    """Replay capacity in transitions (preallocated; refused up front if it would not fit)."""
    learning_starts: int = 1_000
    """Decisions of uniform random actions stored before the first gradient step."""
    train_every: int = 1
    """Decisions (summed over environments) between two rounds of gradient steps."""
    gradient_steps: int = 1
    """Gradient steps per round."""
    noise: str = "gaussian"
    """Exploration noise on the actor's [-1, 1] output: ``gaussian``, ``ou``
    (Ornstein-Uhlenbeck, one process per row the agent acts for, started again from 0 where
    that env's episode ends; under the staggered schedule, whose rows are one group's envs in
    turn, the processes run on across episodes) or ``none``."""
    noise_std: float = 0.1
    """Standard deviation of the Gaussian noise, or the OU process's sigma (in [-1, 1] units)."""
    ou_theta: float = 0.15
    """Mean reversion of the OU process per decision."""
    twin_critics: bool = False
    """TD3's clipped double Q: two critics, the target takes the smaller of their values."""
    policy_delay: int = 1
    """Critic steps per actor step (and per soft target update); TD3 uses 2."""
    target_noise: float = 0.0
    """TD3's target policy smoothing: std of the noise on the target action (0: off)."""
    target_noise_clip: float = 0.5
    """That noise is clipped to [-c, c]."""

    def __post_init__(self) -> None:
        checks = {
            "hidden": (
                len(self.hidden) > 0 and all(w > 0 for w in self.hidden),
                "a non-empty list of widths above 0",
            ),
            "actor_lr": (self.actor_lr > 0, "above 0"),
            "critic_lr": (self.critic_lr > 0, "above 0"),
            **replay_checks(self),
            "tau": (0.0 < self.tau <= 1.0, "in (0, 1]"),
            "noise": (self.noise in NOISE_KINDS, f"one of {', '.join(NOISE_KINDS)}"),
            "noise_std": (self.noise_std >= 0, "0 or above"),
            "ou_theta": (0.0 <= self.ou_theta <= 1.0, "in [0, 1]"),
            "policy_delay": (self.policy_delay >= 1, "1 or above"),
            "target_noise": (self.target_noise >= 0, "0 or above"),
            "target_noise_clip": (self.target_noise_clip >= 0, "0 or above"),
        }
        check_ranges(self.agent_name, self, checks)

    @property
    def agent_name(self) -> str:
        return "ddpg"


@dataclass(frozen=True)
class TD3Config(DDPGConfig):
    """TD3's three changes to DDPG switched on, with the paper's values."""

    twin_critics: bool = True
    policy_delay: int = 2
    target_noise: float = 0.2

    @property
    def agent_name(self) -> str:
        return "td3"


def mlp(widths: list[int], out_activation: nn.Module | None = None) -> nn.Sequential:
    """Linear layers of ``widths`` with ReLU between them (and ``out_activation`` after)."""
    layers: list[nn.Module] = []
    for i in range(len(widths) - 1):
        layers.append(nn.Linear(widths[i], widths[i + 1]))
        if i < len(widths) - 2:
            layers.append(nn.ReLU())
    if out_activation is not None:
        layers.append(out_activation)
    return nn.Sequential(*layers)


class Critic(nn.Module):
    """Q(s, a): an MLP over the observation and the [-1, 1] action side by side."""

    def __init__(self, obs_dim: int, action_dim: int, hidden: tuple[int, ...]) -> None:
        super().__init__()
        self.net = mlp([obs_dim + action_dim, *hidden, 1])

    def forward(self, obs: torch.Tensor, action: torch.Tensor) -> torch.Tensor:
        return self.net(torch.cat([obs, action], dim=1)).squeeze(1)  # (N,)


def soft_update(target: nn.Module, online: nn.Module, tau: float) -> None:
    """Polyak averaging: every target parameter <- tau * online + (1 - tau) * target."""
    with torch.no_grad():
        for p_target, p in zip(target.parameters(), online.parameters(), strict=True):
            p_target.lerp_(p, tau)


def smoothed_target_action(
    target_action: torch.Tensor, noise: torch.Tensor, noise_clip: float
) -> torch.Tensor:
    """TD3's target policy smoothing: clip(mu^-(s') + clip(noise, -c, c), -1, 1). (N, K)."""
    return (target_action + noise.clamp(-noise_clip, noise_clip)).clamp(-1.0, 1.0)


def td_target(
    rewards: torch.Tensor, discount: torch.Tensor, next_q: list[torch.Tensor]
) -> torch.Tensor:
    """y = r + discount * min_j Q_j^-(s', a'): the smaller critic's value where there are two
    (TD3's clipped double Q), the one critic's for DDPG; discount is 0 after a crash. (N,)."""
    q = next_q[0] if len(next_q) == 1 else torch.minimum(next_q[0], next_q[1])
    return rewards + discount * q


class ContinuousReplay:
    """A preallocated ring of one-step transitions; ``discount`` is gamma, or 0 after a crash."""

    _arrays = ("obs", "actions", "rewards", "discount", "next_obs")

    def __init__(self, capacity: int, obs_dim: int, action_dim: int) -> None:
        self.capacity = capacity
        self.obs = np.zeros((capacity, obs_dim), np.float32)
        self.actions = np.zeros((capacity, action_dim), np.float32)  # in [-1, 1]
        self.rewards = np.zeros(capacity, np.float32)
        self.discount = np.zeros(capacity, np.float32)
        self.next_obs = np.zeros((capacity, obs_dim), np.float32)
        self.size = 0
        self.cursor = 0

    @staticmethod
    def bytes_needed(capacity: int, obs_dim: int, action_dim: int) -> int:
        return capacity * 4 * (2 * obs_dim + action_dim + 2)

    def add(self, obs: Any, action: Any, reward: float, discount: float, next_obs: Any) -> None:
        i = self.cursor
        self.obs[i], self.actions[i], self.rewards[i] = obs, action, reward
        self.discount[i], self.next_obs[i] = discount, next_obs
        self.cursor = (i + 1) % self.capacity
        self.size = min(self.size + 1, self.capacity)

    def batch(self, idx: np.ndarray) -> dict[str, torch.Tensor]:
        return {k: torch.from_numpy(getattr(self, k)[idx]) for k in self._arrays}

    def state_dict(self) -> dict[str, Any]:
        n = self.size  # only the filled part: a young buffer makes a small checkpoint
        arrays = {k: torch.from_numpy(getattr(self, k)[:n].copy()) for k in self._arrays}
        return {"size": self.size, "cursor": self.cursor, **arrays}

    def load_state_dict(self, state: dict[str, Any]) -> None:
        self.size, self.cursor = int(state["size"]), int(state["cursor"])
        if self.size > self.capacity:
            raise UserError(
                f"replay buffer of {self.size} does not fit buffer_size {self.capacity}"
            )
        for k in self._arrays:
            getattr(self, k)[: self.size] = state[k].numpy()


class DDPG:
    """DDPG for the one training loop (see ``agents/base.py``); :class:`TD3` is its config."""

    name = "ddpg"
    overlaps_learning = True  # off-policy: the loop may learn from step t while t+1 simulates

    def __init__(
        self,
        observation_space: spaces.Space,
        action_space: spaces.Space,
        config: DDPGConfig,
        seed: int,
    ) -> None:
        if not isinstance(action_space, spaces.Box):
            raise UserError(
                f"{self.name} needs a continuous action (a Box space), got {action_space}; "
                'a scenario gets one with [action] kind = "continuous"'
            )
        assert observation_space.shape is not None
        self.config = config
        self.obs_dim = int(np.prod(observation_space.shape))
        self.action_dim = int(np.prod(action_space.shape))
        self.low = np.asarray(action_space.low, np.float32).reshape(-1)  # (K,)
        self.high = np.asarray(action_space.high, np.float32).reshape(-1)  # (K,)
        need = ContinuousReplay.bytes_needed(config.buffer_size, self.obs_dim, self.action_dim)
        available = available_memory_bytes()
        if available is not None and need > 0.8 * available:
            raise UserError(
                f"{self.name}: buffer_size = {config.buffer_size} needs {need / 2**30:.1f} GiB "
                f"of memory, only {available / 2**30:.1f} GiB available; choose a smaller one"
            )
        torch.set_num_threads(1)
        self.rng = np.random.default_rng(seed)
        n_critics = 2 if config.twin_critics else 1
        with torch.random.fork_rng(devices=[]):  # networks from our seed, global RNG untouched
            torch.manual_seed(seed)
            self.actor = mlp([self.obs_dim, *config.hidden, self.action_dim], nn.Tanh())
            self.critics = nn.ModuleList(
                Critic(self.obs_dim, self.action_dim, config.hidden) for _ in range(n_critics)
            )
        self.actor_target = mlp([self.obs_dim, *config.hidden, self.action_dim], nn.Tanh())
        self.critics_target = nn.ModuleList(
            Critic(self.obs_dim, self.action_dim, config.hidden) for _ in range(n_critics)
        )
        self.actor_target.load_state_dict(self.actor.state_dict())
        self.critics_target.load_state_dict(self.critics.state_dict())
        self.actor_target.requires_grad_(False)
        self.critics_target.requires_grad_(False)
        self.actor_optimizer = torch.optim.Adam(self.actor.parameters(), lr=config.actor_lr)
        self.critic_optimizer = torch.optim.Adam(self.critics.parameters(), lr=config.critic_lr)
        self.buffer = ContinuousReplay(config.buffer_size, self.obs_dim, self.action_dim)
        self.ou_state: dict[int, np.ndarray] = {}  # per act row: the OU process now, (K,)
        self.decisions = 0  # decisions observed, summed over environments
        self.updates = 0  # critic gradient steps taken
        self.rounds = 0  # training rounds done (one every `train_every` decisions)

    # --- acting --------------------------------------------------------------------------------
    def scale(self, unit: np.ndarray) -> np.ndarray:
        """[-1, 1] actions to the action space's bounds. (B, K)."""
        return (self.low + (unit + 1.0) * 0.5 * (self.high - self.low)).astype(np.float32)

    def unscale(self, actions: np.ndarray) -> np.ndarray:
        """The action space's bounds to [-1, 1]. (B, K)."""
        unit = 2.0 * (actions - self.low) / (self.high - self.low) - 1.0
        return np.clip(unit, -1.0, 1.0).astype(np.float32)

    def act(self, obs: np.ndarray, mask: np.ndarray, *, explore: bool) -> ActOutput:
        b = len(obs)
        with torch.no_grad():
            unit = self.actor(torch.as_tensor(obs, dtype=torch.float32)).numpy()  # (B, K)
        if explore:
            if self.decisions < self.config.learning_starts:
                unit = self.rng.uniform(-1.0, 1.0, (b, self.action_dim))
            else:
                unit = np.clip(unit + self._noise(b), -1.0, 1.0)
        actions = self.scale(np.asarray(unit, np.float32))
        return ActOutput(actions=actions, extras={"command": actions.copy()})

    def _noise(self, b: int) -> np.ndarray:
        """Exploration noise for rows 0..B-1 of the next act (OU: one process per env row)."""
        c = self.config
        if c.noise == "none":
            return np.zeros((b, self.action_dim))
        draws = self.rng.standard_normal((b, self.action_dim)) * c.noise_std
        if c.noise == "gaussian":
            return draws
        for row in range(b):  # x <- x - theta * x + sigma * N(0, 1): mean-reverting to 0
            x = self.ou_state.get(row, np.zeros(self.action_dim))
            self.ou_state[row] = x - c.ou_theta * x + draws[row]
        return np.stack([self.ou_state[row] for row in range(b)])

    # --- learning ------------------------------------------------------------------------------
    def observe(self, t: Transition) -> dict[str, float]:
        c = self.config
        b = len(t.rewards)
        units = self.unscale(np.asarray(t.actions, np.float32).reshape(b, self.action_dim))
        for row in range(b):
            discount = 0.0 if t.terminated[row] else c.gamma
            self.buffer.add(
                t.obs[row], units[row], float(t.rewards[row]), discount, t.next_obs[row]
            )
            if (t.terminated[row] or t.truncated[row]) and t.envs is None:
                self.ou_state.pop(row, None)  # a new episode: the OU process starts from 0
        self.decisions += b
        stats: list[tuple[float, float | None]] = []
        if self.decisions >= c.learning_starts:
            while self.rounds < self.decisions // c.train_every:
                self.rounds += 1
                for _ in range(c.gradient_steps):
                    stats.append(self._gradient_step())
        else:
            self.rounds = self.decisions // c.train_every
        if not stats:
            return {}
        out = {"critic_loss": float(np.mean([s[0] for s in stats]))}
        actor_losses = [s[1] for s in stats if s[1] is not None]
        if actor_losses:
            out["actor_loss"] = float(np.mean(actor_losses))
        return out

    def _gradient_step(self) -> tuple[float, float | None]:
        """One critic step and, every ``policy_delay``-th, an actor step with soft updates."""
        c = self.config
        idx = self.rng.integers(0, self.buffer.size, c.batch_size)
        batch = self.buffer.batch(idx)
        smoothing = self.rng.standard_normal((c.batch_size, self.action_dim)) * c.target_noise
        with torch.no_grad():
            next_action = self.actor_target(batch["next_obs"])  # (N, K)
            if c.target_noise > 0:
                noise = torch.from_numpy(smoothing.astype(np.float32))
                next_action = smoothed_target_action(next_action, noise, c.target_noise_clip)
            next_q = [q(batch["next_obs"], next_action) for q in self.critics_target]
            y = td_target(batch["rewards"], batch["discount"], next_q)  # (N,)
        critic_loss = sum(
            nn.functional.mse_loss(q(batch["obs"], batch["actions"]), y) for q in self.critics
        )
        assert isinstance(critic_loss, torch.Tensor)
        self.critic_optimizer.zero_grad(set_to_none=True)
        critic_loss.backward()
        self.critic_optimizer.step()
        self.updates += 1
        if self.updates % c.policy_delay:
            return float(critic_loss.item()), None
        actor_loss = -self.critics[0](batch["obs"], self.actor(batch["obs"])).mean()
        self.actor_optimizer.zero_grad(set_to_none=True)
        actor_loss.backward()
        self.actor_optimizer.step()
        soft_update(self.actor_target, self.actor, c.tau)
        soft_update(self.critics_target, self.critics, c.tau)
        return float(critic_loss.item()), float(actor_loss.item())

    # --- checkpoints ---------------------------------------------------------------------------
    def state_dict(self) -> dict[str, Any]:
        return {
            "config": asdict(self.config),
            "actor": self.actor.state_dict(),
            "actor_target": self.actor_target.state_dict(),
            "critics": self.critics.state_dict(),
            "critics_target": self.critics_target.state_dict(),
            "actor_optimizer": self.actor_optimizer.state_dict(),
            "critic_optimizer": self.critic_optimizer.state_dict(),
            "buffer": self.buffer.state_dict(),
            "rng": self.rng.bit_generator.state,
            "ou_state": {str(env): torch.from_numpy(x.copy()) for env, x in self.ou_state.items()},
            "counters": {
                "decisions": self.decisions,
                "updates": self.updates,
                "rounds": self.rounds,
            },
        }

    def load_state_dict(self, state: dict[str, Any]) -> None:
        if "critics_target" not in state:
            raise earlier_checkpoint("it has no continuous-action critics")
        self.actor.load_state_dict(state["actor"])
        self.actor_target.load_state_dict(state["actor_target"])
        self.critics.load_state_dict(state["critics"])
        self.critics_target.load_state_dict(state["critics_target"])
        self.actor_optimizer.load_state_dict(state["actor_optimizer"])
        self.critic_optimizer.load_state_dict(state["critic_optimizer"])
        self.buffer.load_state_dict(state["buffer"])
        self.rng.bit_generator.state = state["rng"]
        self.ou_state = {int(env): x.numpy().copy() for env, x in state["ou_state"].items()}
        counters = state["counters"]
        self.decisions = int(counters["decisions"])
        self.updates = int(counters["updates"])
        self.rounds = int(counters["rounds"])


class TD3(DDPG):
    """TD3: DDPG with clipped double Q, delayed policy updates and target policy smoothing,
    all three switched on by :class:`TD3Config`'s defaults."""

    name = "td3"
