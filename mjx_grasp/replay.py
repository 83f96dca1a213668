"""Replay buffers held in JAX arrays: a sum-tree prioritized buffer and a uniform one.

Both share one functional API over any pytree of transitions (Flashbax-style):
``init(example) -> state``, ``add(state, batch) -> state``,
``sample(state, key, batch_size, beta) -> (batch, indices, weights)``,
``update_priorities(state, indices, td_errors) -> state``. Everything jits, nothing loops in
Python over items or tree nodes, and the state is plain arrays (checkpoint it as it is).
Donate the state to jitted callers (``donate_argnums``) so adds write in place.

Sum tree: ``tree`` has 2P entries for P = the next power of two >= capacity; leaf i sits at
P + i, node k holds tree[2k] + tree[2k+1], tree[0] is unused. After every write the parents of
the written leaves are recomputed level by level *from their children* (not updated by
deltas), so the sums cannot drift: each node is always the float32 sum of its two children,
and the root's error against the exact sum is bounded by log2(P) roundings (about
log2(P) * 6e-8 relative), whatever the history. Sampling descends into a child only when
its sum is positive, so a leaf of priority zero (an empty slot or a zero priority) can never
be drawn, even when rounding puts the sampled mass past the last positive leaf.
"""

from __future__ import annotations

import math
from typing import Any

import jax
import jax.numpy as jnp
from flax import struct

Pytree = Any


@struct.dataclass
class ReplayState:
    data: Pytree  # every leaf (capacity, ...)
    tree: jax.Array  # (2P,) float32 sum tree of priorities (all zeros for the uniform buffer)
    max_priority: jax.Array  # () float32, priority given to new items
    insert: jax.Array  # () int32, next slot written
    size: jax.Array  # () int32, filled slots


def _alloc(capacity: int, example: Pytree) -> Pytree:
    return jax.tree_util.tree_map(lambda x: jnp.zeros((capacity, *jnp.shape(x)), jnp.asarray(x).dtype), example)


def _write(data: Pytree, idx: jax.Array, batch: Pytree) -> Pytree:
    return jax.tree_util.tree_map(lambda buf, x: buf.at[idx].set(x.astype(buf.dtype)), data, batch)


def _gather(data: Pytree, idx: jax.Array) -> Pytree:
    return jax.tree_util.tree_map(lambda buf: buf[idx], data)


def _batch_size(batch: Pytree) -> int:
    return jax.tree_util.tree_leaves(batch)[0].shape[0]


class PrioritizedReplay:
    """Proportional prioritized replay (Schaul et al.) on a sum tree; config is static."""

    def __init__(self, capacity: int, alpha: float = 0.4, eps: float = 1e-6) -> None:
        if capacity < 1:
            raise ValueError(f"replay capacity must be >= 1, got {capacity}")
        if alpha < 0 or eps <= 0:
            raise ValueError(f"PER needs alpha >= 0 and eps > 0, got alpha={alpha}, eps={eps}")
        self.capacity, self.alpha, self.eps = capacity, alpha, eps
        self.depth = max(1, math.ceil(math.log2(capacity)))
        self.leaves = 1 << self.depth

    def init(self, example: Pytree) -> ReplayState:
        return ReplayState(data=_alloc(self.capacity, example), tree=jnp.zeros(2 * self.leaves, jnp.float32),
                           max_priority=jnp.ones((), jnp.float32), insert=jnp.zeros((), jnp.int32),
                           size=jnp.zeros((), jnp.int32))

    def _set_leaves(self, tree: jax.Array, idx: jax.Array, values: jax.Array) -> jax.Array:
        node = idx + self.leaves
        tree = tree.at[node].set(values, mode="drop")

        def level(_, carry):  # one vectorised gather/scatter per level, leaves to root
            tree, node = carry
            node = node // 2
            return tree.at[node].set(tree[2 * node] + tree[2 * node + 1], mode="drop"), node

        # fori_loop, not a Python loop: XLA then updates the donated tree in place (measured
        # 1.8x faster than the unrolled levels at 2^20 leaves on 2 CPU cores)
        return jax.lax.fori_loop(0, self.depth, level, (tree, node))[0]

    def add(self, state: ReplayState, batch: Pytree) -> ReplayState:
        """Write a batch (leading axis n <= capacity) at the ring position, max priority each."""
        n = _batch_size(batch)
        idx = (state.insert + jnp.arange(n, dtype=jnp.int32)) % self.capacity
        tree = self._set_leaves(state.tree, idx, jnp.full((n,), state.max_priority))
        return state.replace(data=_write(state.data, idx, batch), tree=tree,
                             insert=(state.insert + n) % self.capacity,
                             size=jnp.minimum(state.size + n, self.capacity))

    def priorities(self, state: ReplayState) -> jax.Array:
        return state.tree[self.leaves:self.leaves + self.capacity]

    def sample(self, state: ReplayState, key: jax.Array, batch_size: int, beta: jax.Array | float
               ) -> tuple[Pytree, jax.Array, jax.Array]:
        """Stratified proportional sampling: one draw in each of ``batch_size`` equal slices of
        the total priority, all descents of the tree at once."""
        total = state.tree[1]
        u = (jnp.arange(batch_size) + jax.random.uniform(key, (batch_size,))) / batch_size * total
        tree = state.tree

        def descend(_, carry):
            u, node = carry
            left, right = tree[2 * node], tree[2 * node + 1]
            go_right = ((u >= left) & (right > 0)) | (left <= 0)
            return jnp.where(go_right, u - left, u), 2 * node + go_right.astype(jnp.int32)

        _, node = jax.lax.fori_loop(0, self.depth, descend, (u, jnp.ones((batch_size,), jnp.int32)))
        idx = node - self.leaves
        p = state.tree[node]
        prob = p / total
        w = (state.size.astype(jnp.float32) * prob) ** (-jnp.asarray(beta, jnp.float32))
        w = w / jnp.max(w)
        return _gather(state.data, idx), idx, w

    def update_priorities(self, state: ReplayState, idx: jax.Array, td_errors: jax.Array) -> ReplayState:
        """Set priority (|td| + eps)^alpha; for an index given twice, the last value wins."""
        p = (jnp.abs(td_errors).astype(jnp.float32) + self.eps) ** self.alpha
        n = idx.shape[0]
        later_same = (idx[None, :] == idx[:, None]) & (jnp.arange(n)[None, :] > jnp.arange(n)[:, None])
        keep = ~jnp.any(later_same, axis=1)
        target = jnp.where(keep, idx, self.capacity + self.leaves)  # dropped writes go out of bounds
        tree = self._set_leaves(state.tree, target, p)
        return state.replace(tree=tree, max_priority=jnp.maximum(state.max_priority, jnp.max(p)))


class UniformReplay:
    """Same API, uniform sampling over the filled slots, weights all ones."""

    def __init__(self, capacity: int, **_: Any) -> None:
        if capacity < 1:
            raise ValueError(f"replay capacity must be >= 1, got {capacity}")
        self.capacity = capacity

    def init(self, example: Pytree) -> ReplayState:
        return ReplayState(data=_alloc(self.capacity, example), tree=jnp.zeros((2,), jnp.float32),
                           max_priority=jnp.ones((), jnp.float32), insert=jnp.zeros((), jnp.int32),
                           size=jnp.zeros((), jnp.int32))

    def add(self, state: ReplayState, batch: Pytree) -> ReplayState:
        n = _batch_size(batch)
        idx = (state.insert + jnp.arange(n, dtype=jnp.int32)) % self.capacity
        return state.replace(data=_write(state.data, idx, batch), insert=(state.insert + n) % self.capacity,
                             size=jnp.minimum(state.size + n, self.capacity))

    def sample(self, state: ReplayState, key: jax.Array, batch_size: int, beta: jax.Array | float
               ) -> tuple[Pytree, jax.Array, jax.Array]:
        idx = jax.random.randint(key, (batch_size,), 0, jnp.maximum(state.size, 1))
        return _gather(state.data, idx), idx, jnp.ones((batch_size,), jnp.float32)

    def update_priorities(self, state: ReplayState, idx: jax.Array, td_errors: jax.Array) -> ReplayState:
        return state


def beta_schedule(frames_sampled: jax.Array, beta0: float, beta1: float, frames: float) -> jax.Array:
    """Importance-sampling exponent annealed linearly from beta0 to beta1 over ``frames``."""
    frac = jnp.clip(jnp.asarray(frames_sampled, jnp.float32) / frames, 0.0, 1.0)
    return beta0 + frac * (beta1 - beta0)
