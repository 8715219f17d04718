"""Actor-critic agents: A2C, PPO-Clip and REINFORCE with a learned baseline.

All three share one policy-and-value network over the observation and one way of acting:
logits of unavailable maneuvers are set to -inf, so their probability is exactly 0, and the
inverse-CDF sampler below can never pick them. The one training loop feeds every vector step
through :meth:`observe`; an agent learns when its batch is complete::

    A2C (Mnih et al. 2016, synchronous):     PPO-Clip (Schulman et al. 2017):
      collect n_steps x B transitions           collect n_steps x B transitions
      A_t = n-step return - V(s_t)              A_t = GAE(gamma, lambda)
      one gradient step on                      n_epochs x minibatches of
        -log pi(a|s) A + c_v (V - R)^2            -min(r A, clip(r, 1-eps, 1+eps) A)
        - c_e H[pi]                               + c_v (V - R)^2 - c_e H[pi]

    REINFORCE with baseline (Williams 1992; Sutton & Barto 13.4):
      per env, run whole episodes; G_t = sum_k gamma^k r_{t+k} (no bootstrapping)
      when episodes_per_update are complete: one step on -log pi(a|s) (G - V(s)) + c_v (V - G)^2

Returns bootstrap from ``V(next_obs)`` where an episode is truncated (time limit) and not where it
terminated (crash, off-road, route end); the loop passes the true final observation for that.
Old log-probabilities and values are recomputed at update time from the stored observations:
the parameters do not change during a rollout, so they equal what acting saw, and ``act`` stays
free of bookkeeping (evaluation may call it too).
"""

from __future__ import annotations

import itertools
from collections.abc import Callable
from dataclasses import asdict, dataclass
from typing import Any, ClassVar

import numpy as np
import torch
from gymnasium import spaces
from torch import nn

from drive_rl.agents.actor import NumpyActor, NumpyEgoAttention, NumpyMLP, sample_inverse_cdf
from drive_rl.agents.base import ActOutput, Transition, check_ranges, earlier_checkpoint
from drive_rl.agents.networks import (
    DECODER,
    NETWORKS,
    EgoAttention,
    attention_rows,
    numpy_linear,
    orthogonal_init,
)
from drive_rl.agents.optim import adam, adam_step
from drive_rl.errors import UserError
from drive_rl.spaces import VehicleRows


# --- configuration -------------------------------------------------------------------------------
@dataclass(frozen=True)
class _PolicyGradientConfig:
    agent: ClassVar[str] = "actor-critic"

    network: str = "mlp"
    """The body of the policy and, separately, of the value network: ``mlp`` over the flat
    observation (tanh), or ``ego_attention`` (the ego's row queries the other vehicles' rows,
    ReLU, ``agents/networks.py``: the same output whatever order the vehicles come in)."""
    hidden: tuple[int, ...] = (256, 256)
    """Hidden layer widths of the policy MLP and, separately, of the value MLP (tanh); ``mlp``
    only (ego attention's sizes are the paper's)."""
    lr: float = 5e-4
    """Adam step size."""
    lr_decay_decisions: int = 0
    """Decisions over which the step size falls linearly from ``lr`` to 0 (SB3's linear schedule
    when set to the training budget); 0 keeps it constant."""
    gamma: float = 0.8
    """Discount per decision (highway-env's choice: about 5 decisions of look-ahead)."""
    value_coef: float = 0.5
    """Weight of the value (baseline) loss in the total loss."""
    entropy_coef: float = 0.01
    """Weight of the entropy bonus; keeps the policy from collapsing to one maneuver early."""
    max_grad_norm: float = 0.5
    """Gradients are clipped to this global L2 norm before each step."""
    normalize_advantages: bool = True
    """Scale advantages to zero mean and unit std within each (mini)batch."""

    def __post_init__(self) -> None:
        # TOML gives arrays as lists; the frozen config keeps a tuple so it stays hashable
        object.__setattr__(self, "hidden", tuple(int(h) for h in self.hidden))
        check_ranges(self.agent, self, self._checks())

    def _checks(self) -> dict[str, tuple[bool, str]]:
        return {
            "network": (self.network in NETWORKS, f"one of {', '.join(NETWORKS)}"),
            "hidden": (
                len(self.hidden) > 0 and min(self.hidden) > 0,
                "a non-empty list of widths above 0",
            ),
            "lr": (self.lr > 0, "above 0"),
            "lr_decay_decisions": (self.lr_decay_decisions >= 0, "0 or above"),
            "gamma": (0.0 <= self.gamma <= 1.0, "in [0, 1]"),
            "value_coef": (self.value_coef >= 0, "0 or above"),
            "entropy_coef": (self.entropy_coef >= 0, "0 or above"),
            "max_grad_norm": (self.max_grad_norm > 0, "above 0"),
        }


@dataclass(frozen=True)
class A2CConfig(_PolicyGradientConfig):
    agent: ClassVar[str] = "a2c"

    n_steps: int = 5
    """Decisions per env in one rollout: the n of the n-step return (A3C used 5)."""
    gae_lambda: float = 1.0
    """1.0 gives the plain n-step return; below 1 blends in shorter returns (GAE)."""
    lr: float = 7e-4
    """Adam step size."""
    normalize_advantages: bool = False
    """Scale advantages to zero mean and unit std within each rollout (off in A2C's paper)."""

    def _checks(self) -> dict[str, tuple[bool, str]]:
        return {
            **super()._checks(),
            "n_steps": (self.n_steps >= 1, "1 or above"),
            "gae_lambda": (0.0 <= self.gae_lambda <= 1.0, "in [0, 1]"),
        }


@dataclass(frozen=True)
class PPOConfig(_PolicyGradientConfig):
    agent: ClassVar[str] = "ppo"

    n_steps: int = 128
    """Decisions per env in one rollout; the batch is n_steps x number of envs."""
    gae_lambda: float = 0.95
    """GAE's lambda: bias (0, one-step TD) against variance (1, Monte Carlo)."""
    n_epochs: int = 10
    """Passes over each rollout."""
    minibatch_size: int = 64
    """Transitions per gradient step (the last minibatch of an epoch may be smaller)."""
    clip_range: float = 0.2
    """epsilon of the clipped ratio: how far the policy may move per rollout."""
    value_clip: float = 0.0
    """Clip the value change per rollout to +- this much, as in PPO2; 0 turns it off."""
    target_kl: float = 0.0
    """Stop a rollout's epochs early once the approximate KL exceeds this; 0 turns it off."""
    shield_coef: float = 0.0
    """Where the scenario has a safety shield (its judgement arrives as ``Transition.unsafe``):
    weight of -log pi(safe | s), with pi over every available maneuver, masked by the shield or
    not. Driving it to 0 puts the policy's mass on what the shield allows even where no shield
    is (train on ``highway-shielded``, drive ``highway``). 0: off."""

    def _checks(self) -> dict[str, tuple[bool, str]]:
        return {
            **super()._checks(),
            "n_steps": (self.n_steps >= 1, "1 or above"),
            "gae_lambda": (0.0 <= self.gae_lambda <= 1.0, "in [0, 1]"),
            "n_epochs": (self.n_epochs >= 1, "1 or above"),
            "minibatch_size": (self.minibatch_size >= 1, "1 or above"),
            "clip_range": (self.clip_range > 0, "above 0"),
            "value_clip": (self.value_clip >= 0, "0 or above"),
            "target_kl": (self.target_kl >= 0, "0 or above"),
            "shield_coef": (self.shield_coef >= 0, "0 or above"),
        }


@dataclass(frozen=True)
class ReinforceConfig(_PolicyGradientConfig):
    agent: ClassVar[str] = "reinforce"

    episodes_per_update: int = 8
    """Complete episodes (over all envs) in one gradient step."""
    lr: float = 1e-3
    """Adam step size."""

    def _checks(self) -> dict[str, tuple[bool, str]]:
        return {
            **super()._checks(),
            "episodes_per_update": (self.episodes_per_update >= 1, "1 or above"),
        }


# --- the policy and value networks -------------------------------------------------------------
def _mlp(sizes: list[int], out_gain: float, generator: torch.Generator) -> nn.Sequential:
    """tanh MLP, orthogonal init (sqrt 2 hidden, ``out_gain`` last) as in the PPO implementations
    that work; the generator makes init depend on the agent's seed only, not on global RNG."""
    layers: list[nn.Module] = []
    for i, (n_in, n_out) in enumerate(itertools.pairwise(sizes)):
        linear = nn.Linear(n_in, n_out)
        last = i == len(sizes) - 2
        nn.init.orthogonal_(
            linear.weight, out_gain if last else float(np.sqrt(2)), generator=generator
        )
        nn.init.zeros_(linear.bias)
        layers.append(linear)
        if not last:
            layers.append(nn.Tanh())
    return nn.Sequential(*layers)


def _attention_head(
    obs_size: int, rows: VehicleRows, n_out: int, out_gain: float, generator: torch.Generator
) -> nn.Sequential:
    """Ego attention, then a linear layer to ``n_out``; orthogonal init as the MLP's."""
    net = nn.Sequential(EgoAttention(obs_size, rows), nn.Linear(DECODER[-1], n_out))
    orthogonal_init(net, float(np.sqrt(2)), out_gain, generator)
    return net


class PolicyValueNet(nn.Module):
    """Separate policy and value networks over the same observation (no shared trunk: the value
    loss cannot disturb the policy's features): MLPs, or ego attention over the ``rows``."""

    def __init__(
        self,
        obs_size: int,
        n_actions: int,
        hidden: tuple[int, ...],
        generator: torch.Generator,
        rows: VehicleRows | None = None,
    ) -> None:
        super().__init__()
        # small policy gain: near-uniform initial probabilities; unit value gain
        if rows is None:
            self.policy = _mlp([obs_size, *hidden, n_actions], 0.01, generator)
            self.value = _mlp([obs_size, *hidden, 1], 1.0, generator)
        else:
            self.policy = _attention_head(obs_size, rows, n_actions, 0.01, generator)
            self.value = _attention_head(obs_size, rows, 1, 1.0, generator)

    def forward(self, obs: torch.Tensor, mask: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """(B, D), (B, A) bool -> masked log-probs (B, A), -inf where unavailable; V (B,)."""
        return self.log_probs(obs, mask), self.value(obs).squeeze(-1)

    def log_probs(self, obs: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
        """The policy alone (acting needs no value): (B, D), (B, A) bool -> (B, A)."""
        logits = self.policy(obs).masked_fill(~mask, float("-inf"))  # (B, A)
        return torch.log_softmax(logits, dim=-1)


def masked_entropy(log_probs: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
    """H[pi] per row (B,); the masked entries are zeroed before the product so 0 * -inf never
    produces a NaN, in the value or in its gradient."""
    safe = log_probs.masked_fill(~mask, 0.0)
    return -(safe.exp() * safe).masked_fill(~mask, 0.0).sum(-1)


def sample_masked(probs: torch.Tensor, generator: torch.Generator) -> torch.Tensor:
    """The one masked sampler (``actor.sample_inverse_cdf``: inverse CDF, so a masked action,
    of probability 0, is never chosen) on each row, with a uniform per row from the agent's
    generator: the same rule as the env workers act by. (B, A) -> (B,) int64."""
    uniforms = torch.rand(probs.shape[0], 1, generator=generator)  # (B, 1)
    rows = probs.detach().numpy()
    picks = [sample_inverse_cdf(p, u) for p, u in zip(rows, uniforms[:, 0].tolist(), strict=True)]
    return torch.tensor(picks, dtype=torch.int64)


# --- the shared rollout buffer (A2C, PPO) ------------------------------------------------------
class RolloutBuffer:
    """n_steps vector steps of B envs, preallocated at the first step (B is known then)."""

    FIELDS: ClassVar[dict[str, type]] = {
        "obs": np.float32,
        "mask": np.bool_,
        "unsafe": np.bool_,  # what a shield judged unsafe at obs; none without one
        "actions": np.int64,
        "rewards": np.float32,
        "next_obs": np.float32,
        "terminated": np.bool_,
        "truncated": np.bool_,
    }

    def __init__(self, n_steps: int) -> None:
        self.n_steps = n_steps
        self.size = 0
        self.data: dict[str, np.ndarray] = {}

    def add(self, t: Transition) -> None:
        if not self.data:
            shapes = {name: np.shape(getattr(t, name)) for name in self.FIELDS}
            shapes["unsafe"] = shapes["mask"]  # also where the transition has none
            self.data = {
                name: np.zeros((self.n_steps, *shapes[name]), dtype)
                for name, dtype in self.FIELDS.items()
            }
        for name in self.FIELDS:
            value = getattr(t, name)
            self.data[name][self.size] = False if value is None else value
        self.size += 1

    @property
    def full(self) -> bool:
        return self.size == self.n_steps

    def tensors(self) -> dict[str, torch.Tensor]:
        """Each field as (T, B, ...) tensors."""
        return {name: torch.from_numpy(a[: self.size].copy()) for name, a in self.data.items()}

    def clear(self) -> None:
        self.size = 0

    def state_dict(self) -> dict[str, Any]:
        return {"size": self.size, **self.tensors()} if self.data else {"size": 0}

    def load_state_dict(self, state: dict[str, Any]) -> None:
        self.size = 0
        self.data = {}
        if "obs" in state:
            missing = [name for name in self.FIELDS if name not in state]
            if missing:
                raise earlier_checkpoint(f"its rollout buffer has no {', '.join(missing)}")
            for name in self.FIELDS:
                saved = state[name].numpy()
                self.data[name] = np.zeros((self.n_steps, *saved.shape[1:]), dtype=saved.dtype)
                self.data[name][: len(saved)] = saved
            self.size = int(state["size"])


def generalized_advantages(
    rewards: torch.Tensor,
    values: torch.Tensor,
    next_values: torch.Tensor,
    terminated: torch.Tensor,
    truncated: torch.Tensor,
    gamma: float,
    lam: float,
) -> torch.Tensor:
    """GAE over a (T, B) rollout. ``next_values`` are V(next_obs) of each step, so a truncated step
    bootstraps from its own final observation, a terminated one from nothing, and the rollout's
    last step from the observation after it. lam = 1 gives the n-step return minus V."""
    delta = rewards + gamma * next_values * (~terminated) - values  # (T, B)
    not_done = (~(terminated | truncated)).float()  # (T, B): the advantage chain is cut at ends
    advantages = torch.zeros_like(delta)
    running = torch.zeros_like(delta[0])  # (B,)
    for t in reversed(range(delta.shape[0])):
        running = delta[t] + gamma * lam * not_done[t] * running
        advantages[t] = running
    return advantages


def unsafe_mass_loss(
    logits: torch.Tensor, mask: torch.Tensor, unsafe: torch.Tensor
) -> torch.Tensor:
    """Mean over the batch of -log pi(safe | s) = logsumexp(available) - logsumexp(safe): the
    policy over every available maneuver (``mask`` | ``unsafe``: the acting mask, which a
    masking shield narrowed to the safe ones, and those it took away), and its mass on those
    the shield judged safe. Rows without an unsafe maneuver add 0. (N, A) x3 -> ()."""
    available = mask | unsafe
    safe = available & ~unsafe
    rows = unsafe.any(1) & safe.any(1)
    if not bool(rows.any()):
        return logits.sum() * 0.0
    logits, available, safe = logits[rows], available[rows], safe[rows]
    every = torch.logsumexp(logits.masked_fill(~available, -torch.inf), dim=1)
    allowed = torch.logsumexp(logits.masked_fill(~safe, -torch.inf), dim=1)
    return (every - allowed).sum() / len(rows)


def _normalize(x: torch.Tensor) -> torch.Tensor:
    return (x - x.mean()) / (x.std() + 1e-8) if x.numel() > 1 else x


# --- the agents ---------------------------------------------------------------------------------
class _ActorCriticAgent:
    """Acting, the optimisation step and checkpoints, common to the three algorithms."""

    name = "actor-critic"
    config: _PolicyGradientConfig

    def __init__(
        self,
        observation_space: spaces.Space,
        action_space: spaces.Space,
        config: _PolicyGradientConfig,
        seed: int,
    ) -> None:
        if not isinstance(action_space, spaces.Discrete):
            raise UserError(  # a scenario with [action] kind = "continuous": ddpg or td3
                f"{self.name} needs a discrete action space (maneuvers), got {action_space}"
            )
        if observation_space.shape is None:
            raise ValueError(f"{self.name} needs a shaped observation space")
        torch.set_num_threads(1)  # small networks: one thread is as fast and deterministic
        self.config = config
        self.obs_size = int(np.prod(observation_space.shape))
        self.n_actions = int(action_space.n)
        # one generator for init, sampling and minibatch order: the seed fixes everything
        self.generator = torch.Generator().manual_seed(seed)
        rows = attention_rows(self.name, config.network, observation_space)
        self.net = PolicyValueNet(
            self.obs_size, self.n_actions, config.hidden, self.generator, rows
        )
        self.optimizer = adam(self.net.parameters(), lr=config.lr, eps=1e-5, fused=True)
        self.decisions = 0  # transitions observed
        self.updates = 0  # gradient updates done (rollouts or episode batches)

    @staticmethod
    def _inputs(obs: np.ndarray, mask: np.ndarray) -> tuple[torch.Tensor, torch.Tensor]:
        # a copy: the env's info hands its masks out read-only, which torch warns about
        mask_t = torch.tensor(np.asarray(mask, dtype=bool))
        if not bool(mask_t.any(-1).all()):
            raise ValueError("every row of the action mask needs at least one available maneuver")
        return torch.as_tensor(np.asarray(obs, dtype=np.float32)), mask_t

    def act(self, obs: np.ndarray, mask: np.ndarray, *, explore: bool) -> ActOutput:
        """Sample from the masked policy (explore) or take its most probable maneuver."""
        obs_t, mask_t = self._inputs(obs, mask)
        with torch.no_grad():
            log_probs = self.net.log_probs(obs_t, mask_t)  # (B, A)
        probs = log_probs.exp()
        actions = sample_masked(probs, self.generator) if explore else log_probs.argmax(-1)
        return ActOutput(actions=actions.numpy().astype(np.int64), extras={"probs": probs.numpy()})

    def _check(self, t: Transition) -> None:
        taken = np.asarray(t.mask)[np.arange(len(t.actions)), np.asarray(t.actions)]
        if not taken.all():
            raise ValueError(f"{self.name}: a transition's action was masked as unavailable")

    def _vanilla_policy_gradient_step(
        self,
        batch: dict[str, torch.Tensor],
        advantages_of: Callable[[torch.Tensor], torch.Tensor],
    ) -> dict[str, float]:
        """A2C's and REINFORCE's update: -log pi(a|s) A + c_v (V - G)^2 / 2 - c_e H, one step.

        ``advantages_of(values)`` gives A (N,) from the values the network computes now."""
        c = self.config
        log_probs, values = self.net(batch["obs"], batch["mask"])  # (N, A), (N,)
        log_prob = log_probs.gather(1, batch["actions"][:, None]).squeeze(1)  # (N,)
        advantages = advantages_of(values)
        if c.normalize_advantages:
            advantages = _normalize(advantages)
        policy_loss = -(log_prob * advantages).mean()
        value_loss = 0.5 * (values - batch["returns"]).pow(2).mean()
        entropy = masked_entropy(log_probs, batch["mask"]).mean()
        loss = policy_loss + c.value_coef * value_loss - c.entropy_coef * entropy
        grad_norm = self._step(loss)
        return {
            "loss": loss.item(),
            "policy_loss": policy_loss.item(),
            "value_loss": value_loss.item(),
            "entropy": entropy.item(),
            "grad_norm": grad_norm,
        }

    def learning_rate(self) -> float:
        """The step size now: ``lr``, or on the linear decay by the decisions observed."""
        c = self.config
        if c.lr_decay_decisions == 0:
            return c.lr
        return c.lr * max(0.0, 1.0 - self.decisions / c.lr_decay_decisions)

    def _step(self, loss: torch.Tensor) -> float:
        """One Adam step on ``loss`` with the gradient clipped; the norm before clipping."""
        self.optimizer.zero_grad()
        loss.backward()
        norm = nn.utils.clip_grad_norm_(self.net.parameters(), self.config.max_grad_norm)
        for group in self.optimizer.param_groups:  # from decisions, so a resume continues it
            group["lr"] = self.learning_rate()
        adam_step(self.optimizer)
        return float(norm)

    def state_dict(self) -> dict[str, Any]:
        return {
            "algorithm": self.name,
            "config": asdict(self.config),
            "net": self.net.state_dict(),
            "optimizer": self.optimizer.state_dict(),
            "generator": self.generator.get_state(),
            "decisions": self.decisions,
            "updates": self.updates,
            "buffer": self._buffer_state(),
        }

    def load_state_dict(self, state: dict[str, Any]) -> None:
        if state.get("algorithm") != self.name:
            held = state.get("algorithm")
            raise ValueError(f"checkpoint holds a {held!r} agent, not {self.name}")
        self.net.load_state_dict(state["net"])
        self.optimizer.load_state_dict(state["optimizer"])
        self.generator.set_state(state["generator"])
        self.decisions = int(state["decisions"])
        self.updates = int(state["updates"])
        self._load_buffer_state(state["buffer"])

    def _buffer_state(self) -> dict[str, Any]:
        raise NotImplementedError

    def _load_buffer_state(self, state: dict[str, Any]) -> None:
        raise NotImplementedError


class _RolloutAgent(_ActorCriticAgent):
    """A2C and PPO: fixed-length rollouts of all envs, advantages by GAE with bootstrapping."""

    config: A2CConfig | PPOConfig

    def __init__(
        self,
        observation_space: spaces.Space,
        action_space: spaces.Space,
        config: A2CConfig | PPOConfig,
        seed: int,
    ) -> None:
        super().__init__(observation_space, action_space, config, seed)
        self.buffer = RolloutBuffer(config.n_steps)

    @property
    def rollout_length(self) -> int:
        """Vector steps per update: the loop may stagger the envs within a rollout, never
        across one (see ``training/loop.py``)."""
        return self.config.n_steps

    def actor(self) -> NumpyActor:
        """The policy now, as numpy arrays for the env workers to act with during a rollout
        (see ``agents/actor.py``); the value network stays here."""
        first, logits = self.net.policy[0], self.net.policy[-1]
        if isinstance(first, EgoAttention):
            assert isinstance(logits, nn.Linear)
            weight, bias = numpy_linear(logits)
            return NumpyEgoAttention(first.numpy_arrays(), weight, bias)
        linears = [m for m in self.net.policy if isinstance(m, nn.Linear)]
        return NumpyMLP(
            weights=tuple(m.weight.detach().numpy().T.copy() for m in linears),
            biases=tuple(m.bias.detach().numpy().copy() for m in linears),
        )

    def rollout_noise(self, n_envs: int) -> np.ndarray:
        """One rollout's sampling uniforms, (n_steps, n_envs) in [0, 1), drawn from the
        agent's generator when the rollout starts: where the workers act, step t of env i takes
        ``[t, i]``, so the maneuvers depend on the seed alone, not on which process acts."""
        shape = (self.config.n_steps, n_envs)
        return torch.rand(shape, generator=self.generator, dtype=torch.float64).numpy()

    def observe(self, transition: Transition) -> dict[str, float]:
        self._check(transition)
        self.buffer.add(transition)
        self.decisions += len(transition.actions)
        if not self.buffer.full:
            return {}
        stats = self._update(self._prepare(self.buffer.tensors()))
        self.buffer.clear()
        self.updates += 1
        return {**stats, "lr": self.learning_rate()}

    def _prepare(self, b: dict[str, torch.Tensor]) -> dict[str, torch.Tensor]:
        """Flatten the (T, B) rollout and add old log-probs, values, advantages and returns."""
        T, B = b["actions"].shape
        with torch.no_grad():
            log_probs, values = self.net(b["obs"].flatten(0, 1), b["mask"].flatten(0, 1))
            next_values = self.net.value(b["next_obs"].flatten(0, 1)).view(T, B)
        values = values.view(T, B)
        advantages = generalized_advantages(
            b["rewards"],
            values,
            next_values,
            b["terminated"],
            b["truncated"],
            self.config.gamma,
            self.config.gae_lambda,
        )
        actions = b["actions"].flatten()
        return {
            "obs": b["obs"].flatten(0, 1),  # (N, D), N = T * B
            "mask": b["mask"].flatten(0, 1),  # (N, A)
            "unsafe": b["unsafe"].flatten(0, 1),  # (N, A)
            "actions": actions,  # (N,)
            "old_log_probs": log_probs.gather(1, actions[:, None]).squeeze(1),  # (N,)
            "old_values": values.flatten(),  # (N,)
            "advantages": advantages.flatten(),  # (N,)
            "returns": (advantages + values).flatten(),  # (N,)
        }

    def _update(self, batch: dict[str, torch.Tensor]) -> dict[str, float]:
        raise NotImplementedError

    def _buffer_state(self) -> dict[str, Any]:
        return self.buffer.state_dict()

    def _load_buffer_state(self, state: dict[str, Any]) -> None:
        self.buffer.load_state_dict(state)


def _explained_variance(values: torch.Tensor, returns: torch.Tensor) -> dict[str, float]:
    """1 - Var[R - V] / Var[R]: how much of the returns the critic predicts. Left out where the
    returns do not vary (undefined there), so the training log never holds a NaN."""
    var = float(returns.var()) if returns.numel() > 1 else 0.0
    return {} if var == 0 else {"explained_variance": 1 - float((returns - values).var()) / var}


class A2C(_RolloutAgent):
    """Advantage actor-critic, synchronous: one gradient step per n-step rollout of all envs."""

    name = "a2c"
    config: A2CConfig

    def __init__(
        self,
        observation_space: spaces.Space,
        action_space: spaces.Space,
        config: A2CConfig,
        seed: int,
    ) -> None:
        super().__init__(observation_space, action_space, config, seed)

    def _update(self, batch: dict[str, torch.Tensor]) -> dict[str, float]:
        stats = self._vanilla_policy_gradient_step(batch, lambda values: batch["advantages"])
        return {**stats, **_explained_variance(batch["old_values"], batch["returns"])}


class PPO(_RolloutAgent):
    """PPO-Clip with GAE: several epochs of minibatch steps on each rollout."""

    name = "ppo"
    config: PPOConfig

    def __init__(
        self,
        observation_space: spaces.Space,
        action_space: spaces.Space,
        config: PPOConfig,
        seed: int,
    ) -> None:
        super().__init__(observation_space, action_space, config, seed)

    def _update(self, batch: dict[str, torch.Tensor]) -> dict[str, float]:
        c = self.config
        n = batch["actions"].shape[0]
        totals = dict.fromkeys(
            ("loss", "policy_loss", "value_loss", "entropy", "approx_kl", "clip_fraction"), 0.0
        )
        minibatches = 0
        for _ in range(c.n_epochs):
            order = torch.randperm(n, generator=self.generator)
            for start in range(0, n, c.minibatch_size):
                idx = order[start : start + c.minibatch_size]
                log_probs, values = self.net(batch["obs"][idx], batch["mask"][idx])
                log_prob = log_probs.gather(1, batch["actions"][idx, None]).squeeze(1)
                log_ratio = log_prob - batch["old_log_probs"][idx]
                ratio = log_ratio.exp()
                advantages = batch["advantages"][idx]
                if c.normalize_advantages:
                    advantages = _normalize(advantages)
                policy_loss = torch.max(
                    -advantages * ratio,
                    -advantages * ratio.clamp(1 - c.clip_range, 1 + c.clip_range),
                ).mean()
                returns = batch["returns"][idx]
                value_error = (values - returns).pow(2)
                if c.value_clip > 0:
                    old = batch["old_values"][idx]
                    clipped = old + (values - old).clamp(-c.value_clip, c.value_clip)
                    value_error = torch.max(value_error, (clipped - returns).pow(2))
                value_loss = 0.5 * value_error.mean()
                entropy = masked_entropy(log_probs, batch["mask"][idx]).mean()
                loss = policy_loss + c.value_coef * value_loss - c.entropy_coef * entropy
                if c.shield_coef > 0:
                    obs, mask, unsafe = (batch[k][idx] for k in ("obs", "mask", "unsafe"))
                    loss = loss + c.shield_coef * unsafe_mass_loss(
                        self.net.policy(obs), mask, unsafe
                    )
                self._step(loss)
                with torch.no_grad():
                    # the low-variance KL estimator (ratio - 1) - log ratio, always >= 0
                    approx_kl = float(((ratio - 1) - log_ratio).mean())
                    clip_fraction = float(((ratio - 1).abs() > c.clip_range).float().mean())
                for key, value in (
                    ("loss", loss),
                    ("policy_loss", policy_loss),
                    ("value_loss", value_loss),
                    ("entropy", entropy),
                ):
                    totals[key] += value.item()
                totals["approx_kl"] += approx_kl
                totals["clip_fraction"] += clip_fraction
                minibatches += 1
            if c.target_kl > 0 and approx_kl > c.target_kl:
                break
        stats = {key: value / minibatches for key, value in totals.items()}
        stats.update(_explained_variance(batch["old_values"], batch["returns"]))
        return stats


class Reinforce(_ActorCriticAgent):
    """REINFORCE with a learned baseline: whole-episode Monte-Carlo returns, no bootstrapping,
    not even at a time limit (that is what makes it Monte Carlo). Each env collects its own
    episode; once ``episodes_per_update`` are complete they make one gradient step. An episode
    still running in another env at that moment keeps its earlier steps (slightly off-policy)."""

    name = "reinforce"
    config: ReinforceConfig

    def __init__(
        self,
        observation_space: spaces.Space,
        action_space: spaces.Space,
        config: ReinforceConfig,
        seed: int,
    ) -> None:
        super().__init__(observation_space, action_space, config, seed)
        self.running: list[list[tuple[np.ndarray, np.ndarray, int, float]]] = []  # per env
        self.complete: list[dict[str, torch.Tensor]] = []  # finished episodes, oldest first

    def observe(self, transition: Transition) -> dict[str, float]:
        self._check(transition)
        n_envs = len(transition.actions)
        if not self.running:
            self.running = [[] for _ in range(n_envs)]
        self.decisions += n_envs
        done = np.asarray(transition.terminated) | np.asarray(transition.truncated)
        for i in range(n_envs):
            self.running[i].append(
                (
                    np.array(transition.obs[i], dtype=np.float32),
                    np.array(transition.mask[i], dtype=bool),
                    int(transition.actions[i]),
                    float(transition.rewards[i]),
                )
            )
            if done[i]:
                self.complete.append(self._episode(self.running[i]))
                self.running[i] = []
        if len(self.complete) < self.config.episodes_per_update:
            return {}
        stats = self._update()
        self.complete = []
        self.updates += 1
        return {**stats, "lr": self.learning_rate()}

    def _episode(self, steps: list[tuple[np.ndarray, np.ndarray, int, float]]) -> dict[str, Any]:
        """Stack one finished episode and compute G_t = r_t + gamma G_{t+1}, G_T = 0."""
        rewards = [r for _, _, _, r in steps]
        returns = np.zeros(len(steps), dtype=np.float32)
        g = 0.0
        for t in reversed(range(len(steps))):
            g = rewards[t] + self.config.gamma * g
            returns[t] = g
        return {
            "obs": torch.from_numpy(np.stack([o for o, _, _, _ in steps])),  # (T, D)
            "mask": torch.from_numpy(np.stack([m for _, m, _, _ in steps])),  # (T, A)
            "actions": torch.tensor([a for _, _, a, _ in steps], dtype=torch.int64),  # (T,)
            "rewards": torch.tensor(rewards, dtype=torch.float64),  # (T,) exact through a resume
            "returns": torch.from_numpy(returns),  # (T,)
        }

    def _update(self) -> dict[str, float]:
        batch = {key: torch.cat([e[key] for e in self.complete]) for key in self.complete[0]}
        # the learned baseline only reduces variance: no gradient flows through it here
        stats = self._vanilla_policy_gradient_step(
            batch, lambda values: batch["returns"] - values.detach()
        )
        return {
            **stats,
            "episodes": float(len(self.complete)),
            "episode_return": float(np.mean([float(e["rewards"].sum()) for e in self.complete])),
        }

    def _buffer_state(self) -> dict[str, Any]:
        running = []
        for steps in self.running:
            if steps:
                episode = self._episode(steps)
                running.append({k: episode[k] for k in ("obs", "mask", "actions", "rewards")})
            else:
                running.append({})
        return {"running": running, "complete": list(self.complete)}

    def _load_buffer_state(self, state: dict[str, Any]) -> None:
        self.complete = [dict(e) for e in state["complete"]]
        self.running = []
        for saved in state["running"]:
            if not saved:
                self.running.append([])
                continue
            self.running.append(
                [
                    (
                        saved["obs"][t].numpy().copy(),
                        saved["mask"][t].numpy().copy(),
                        int(saved["actions"][t]),
                        float(saved["rewards"][t]),
                    )
                    for t in range(len(saved["actions"]))
                ]
            )
