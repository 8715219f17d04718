"""Policy and value bodies: the MLP over the flat observation, and the ego-attention body.

Ego attention (Leurent & Mercat 2019, "Social Attention for Autonomous Decision-Making in Dense
Traffic"; rl-agents' ``EgoAttentionNetwork``)::

    ego row   e_0 = enc_ego(ego block, lane slots, road ahead)       (B, 64)   MLP (64, 64)
    vehicles  e_i = enc_vehicle(row_i), i = 1..N                     (B, N, 64) MLP (64, 64), shared
    per head h (2 heads, d_k = 32), the ego's row the only query:
        q = W_q^h e_0,  k_i = W_k^h e_i,  v_i = W_v^h e_i            over i = 0..N
        w = softmax_i(q . k_i / sqrt(d_k)), absent vehicles (presence 0) at -inf, so weight 0
        a^h = sum_i w_i v_i
    z = (W_o [a^1, a^2] + e_0) / 2                                   (B, 64)   residual
    out = decoder(z)                                                 (B, 64)   MLP (64, 64)

A sum over the rows weighted by a softmax over them does not depend on their order, and a row
of weight exactly 0 adds exactly 0: the body means the same whatever order the observation lists
the other vehicles in, and whatever an absent row holds. The MLP over the same vector learns
"vehicle 1" as a slot whose meaning changes whenever two vehicles swap places by distance.

The ego's row is the rest of the observation (``spaces.VehicleRows`` says which part is rows): its
own speed and lanes, the fixed lane slots and the road ahead, so the query knows what it looks for.
Only torch here; the numpy copy the env workers act with is ``actor.NumpyEgoAttention``.
"""

from __future__ import annotations

import itertools
import math
from typing import Any

import numpy as np
import torch
from gymnasium import spaces
from torch import nn

from drive_rl.errors import UserError
from drive_rl.spaces import VehicleRows, vehicle_rows_of

NETWORKS = ("mlp", "ego_attention")
"""The bodies an agent's ``network`` key may name."""

ENCODER = (64, 64)  # shared per-row encoder widths (the paper's)
HEADS = 2
KEY_SIZE = 32  # d_k per head; heads x d_k = the encoder's output width
DECODER = (64, 64)


def mlp(sizes: list[int], activation: type[nn.Module], last_activation: bool) -> nn.Sequential:
    """Linear layers of ``sizes``, ``activation`` between them (and after the last if asked)."""
    layers: list[nn.Module] = []
    for i, (n_in, n_out) in enumerate(itertools.pairwise(sizes)):
        layers.append(nn.Linear(n_in, n_out))
        if last_activation or i < len(sizes) - 2:
            layers.append(activation())
    return nn.Sequential(*layers)


def attention_rows(agent: str, network: str, observation_space: spaces.Space) -> VehicleRows | None:
    """The vehicle rows the ``network`` needs from the observation (``None`` for the MLP); a
    UserError naming the key where the observation has none."""
    if network not in NETWORKS:
        raise UserError(f"{agent}: network = {network!r} is not one of {', '.join(NETWORKS)}")
    if network == "mlp":
        return None
    rows = vehicle_rows_of(observation_space)
    if rows is None:
        raise UserError(
            f"{agent}: network = {network!r} needs an observation with one row per vehicle "
            f"([observation] kind = 'kinematics'), got {observation_space}"
        )
    return rows


class EgoAttention(nn.Module):
    """The ego-attention body: flat observations (B, D) -> features (B, 64) (ReLU after the
    decoder's last layer, as an MLP body's)."""

    def __init__(self, obs_size: int, rows: VehicleRows) -> None:
        super().__init__()
        self.rows = rows
        ego_size = obs_size - rows.count * rows.features
        width = ENCODER[-1]
        if width != HEADS * KEY_SIZE:
            raise ValueError("heads x key size must equal the encoder's width")
        self.ego_encoder = mlp([ego_size, *ENCODER], nn.ReLU, last_activation=True)
        self.vehicle_encoder = mlp([rows.features, *ENCODER], nn.ReLU, last_activation=True)
        self.query = nn.Linear(width, width, bias=False)
        self.key = nn.Linear(width, width, bias=False)
        self.value = nn.Linear(width, width, bias=False)
        self.combine = nn.Linear(width, width)
        self.decoder = mlp([width, *DECODER], nn.ReLU, last_activation=True)
        self.out_features = DECODER[-1]

    def split(self, obs: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """(B, D) -> the ego's inputs (B, E) and the vehicle rows (B, N, F)."""
        r = self.rows
        ego = torch.cat([obs[:, : r.start], obs[:, r.stop :]], dim=1)  # (B, E)
        return ego, obs[:, r.start : r.stop].reshape(-1, r.count, r.features)  # (B, N, F)

    def attention(self, obs: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """The ego's attention weights (B, heads, 1 + N) (entity 0: the ego itself) and the
        combined features (B, 64) before the decoder."""
        ego_in, rows = self.split(obs)
        b, n = rows.shape[0], rows.shape[1]
        ego = self.ego_encoder(ego_in)  # (B, 64)
        entities = torch.cat([ego[:, None], self.vehicle_encoder(rows)], dim=1)  # (B, 1+N, 64)
        present = torch.cat([torch.ones_like(rows[:, :1, 0]), rows[:, :, 0]], dim=1) > 0.5
        q = self.query(ego).view(b, HEADS, 1, KEY_SIZE)  # (B, H, 1, dk)
        k = self.key(entities).view(b, n + 1, HEADS, KEY_SIZE).transpose(1, 2)  # (B, H, 1+N, dk)
        v = self.value(entities).view(b, n + 1, HEADS, KEY_SIZE).transpose(1, 2)
        scores = (q @ k.transpose(-1, -2)) / math.sqrt(KEY_SIZE)  # (B, H, 1, 1+N)
        scores = scores.masked_fill(~present[:, None, None, :], -torch.inf)
        weights = torch.softmax(scores, dim=-1)  # (B, H, 1, 1+N), exactly 0 on absent rows
        attended = (weights @ v).reshape(b, HEADS * KEY_SIZE)  # (B, 64)
        return weights[:, :, 0], (self.combine(attended) + ego) / 2

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        return self.decoder(self.attention(obs)[1])  # (B, 64)

    def numpy_arrays(self) -> dict[str, Any]:
        """The parameters as float32 numpy arrays, (in, out) matrices (torch's transposed)."""

        def linears(seq: nn.Sequential) -> tuple[tuple[np.ndarray, np.ndarray], ...]:
            return tuple(numpy_linear(m) for m in seq if isinstance(m, nn.Linear))

        return {
            "rows": (self.rows.start, self.rows.count, self.rows.features),
            "ego_encoder": linears(self.ego_encoder),
            "vehicle_encoder": linears(self.vehicle_encoder),
            "query": numpy_weight(self.query),
            "key": numpy_weight(self.key),
            "value": numpy_weight(self.value),
            "combine": numpy_linear(self.combine),
            "decoder": linears(self.decoder),
            "heads": HEADS,
        }


def numpy_weight(m: nn.Linear) -> np.ndarray:
    return m.weight.detach().numpy().T.copy()


def numpy_linear(m: nn.Linear) -> tuple[np.ndarray, np.ndarray]:
    return numpy_weight(m), m.bias.detach().numpy().copy()


def body(obs_size: int, rows: VehicleRows | None, hidden: tuple[int, ...]) -> tuple[nn.Module, int]:
    """A feature body and its output width: ego attention where ``rows`` are given (its sizes
    are the paper's; ``hidden`` is not used), else an MLP of ``hidden`` widths (ReLU)."""
    if rows is not None:
        attention = EgoAttention(obs_size, rows)
        return attention, attention.out_features
    return mlp([obs_size, *hidden], nn.ReLU, last_activation=True), hidden[-1]


def orthogonal_init(
    module: nn.Module, gain: float, out_gain: float, generator: torch.Generator
) -> None:
    """Every Linear orthogonal with ``gain``, the last one with ``out_gain``, biases 0 (the PPO
    implementations' init), drawn from ``generator`` in module order."""
    linears = [m for m in module.modules() if isinstance(m, nn.Linear)]
    for i, linear in enumerate(linears):
        last = i == len(linears) - 1
        nn.init.orthogonal_(linear.weight, out_gain if last else gain, generator=generator)
        if linear.bias is not None:
            nn.init.zeros_(linear.bias)
