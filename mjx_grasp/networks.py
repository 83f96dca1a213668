"""Actor and critic networks (SPEC 4). Per-agent parameters are stacked on a leading agent
axis and applied with vmap, so both agents' layers run as one batched matmul."""

from __future__ import annotations

from collections.abc import Sequence

import flax.linen as nn
import jax
import jax.numpy as jnp


class Actor(nn.Module):
    """o_j (22) -> 256 -> 128 -> 64 -> a_j (6), ReLU, tanh out."""

    hidden: Sequence[int]
    act_dim: int = 6

    @nn.compact
    def __call__(self, obs: jax.Array) -> jax.Array:
        x = obs
        for h in self.hidden:
            x = nn.relu(nn.Dense(h)(x))
        return jnp.tanh(nn.Dense(self.act_dim)(x))


class Critic(nn.Module):
    """Centralised Q_j(s, a_1, a_2): global state (44) + both actions (12) -> ... -> 1, linear out."""

    hidden: Sequence[int]

    @nn.compact
    def __call__(self, state: jax.Array, actions: jax.Array) -> jax.Array:
        x = jnp.concatenate([state, actions], -1)
        for h in self.hidden:
            x = nn.relu(nn.Dense(h)(x))
        return nn.Dense(1)(x)[..., 0]
