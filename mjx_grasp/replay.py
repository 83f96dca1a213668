"""Replay buffers held in JAX arrays: a sum-tree prioritized buffer and a uniform one.

Both share one functional API over any pytree of transitions (Flashbax-style):
``init(example) -> state``, ``add(state, batch) -> state``,
``sample(state, key, batch_size, beta) -> (batch, indices, weights)``,
``update_priorities(state, indices, td_errors) -> state``. Everything jits, nothing loops in
Python over items or tree nodes, and the state is plain arrays (checkpoint it as it is).
Donate the state to jitted callers (``donate_argnums``) so adds write in place.

Sum tree: a K-ary tree (K = 8 by default) flattened level by level into one array ``tree``:
the root first, then its K children, and so on down to the K^D >= capacity leaves. Node j of
level d holds the sum of its K children. Wide nodes keep the tree shallow (7 levels at 1e6
items against 20 for a binary tree), so a batched write or a batched descent is 7 vectorised
steps, not 20 (measured on 2 cores, bench/replay_throughput.py: K = 8 beat K = 2, 4 and 16
over add, sample and update together). After every write the parents of the written leaves are recomputed level by
level *from their children* (never updated by deltas), so the sums cannot drift: each node is
always the float32 sum of its K children, and the root's error against the exact sum is
bounded by D log2(K) roundings (about 1.3e-6 relative at 1e6 items), whatever the history.
Sampling only ever enters a child whose sum is positive, so a leaf of priority zero (an empty
slot or a zero priority) can never be drawn, even when rounding puts the sampled mass past the
last positive child.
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
    """Proportional prioritized replay (Schaul et al.) on a K-ary sum tree; config is static."""

    def __init__(self, capacity: int, alpha: float = 0.4, eps: float = 1e-6, branching: int = 8) -> None:
        if capacity < 1:
            raise ValueError(f"replay capacity must be >= 1, got {capacity}")
        if alpha < 0 or eps <= 0:
            raise ValueError(f"PER needs alpha >= 0 and eps > 0, got alpha={alpha}, eps={eps}")
        if branching < 2:
            raise ValueError(f"sum-tree branching must be >= 2, got {branching}")
        self.capacity, self.alpha, self.eps, self.k = capacity, alpha, eps, branching
        self.depth = max(1, math.ceil(math.log(capacity, branching) - 1e-9))
        sizes = [branching ** d for d in range(self.depth + 1)]
        self.offsets = [sum(sizes[:d]) for d in range(self.depth + 1)]
        self.leaves = self.offsets[-1]  # flat index of leaf 0
        self.tree_size = sum(sizes)
        self._dropped = branching ** (self.depth + 1)  # an item index that is out of range at every level

    def init(self, example: Pytree) -> ReplayState:
        return ReplayState(data=_alloc(self.capacity, example), tree=jnp.zeros(self.tree_size, jnp.float32),
                           max_priority=jnp.ones((), jnp.float32), insert=jnp.zeros((), jnp.int32),
                           size=jnp.zeros((), jnp.int32))

    def _children(self, tree: jax.Array, level: int, node: jax.Array) -> jax.Array:
        """(n, K) sums of the children (on level + 1) of nodes ``node`` of ``level``."""
        idx = self.offsets[level + 1] + node[:, None] * self.k + jnp.arange(self.k)
        return tree.at[idx].get(mode="fill", fill_value=0.0)

    @staticmethod
    def _sum(child: jax.Array) -> jax.Array:
        """Sum over the last axis in a fixed pairwise order with plain adds: the same bits
        eagerly and under jit (an XLA reduction may reassociate differently when fused)."""
        width = child.shape[-1]
        pad = (1 << (width - 1).bit_length()) - width
        x = jnp.pad(child, [(0, 0), (0, pad)]) if pad else child
        while x.shape[-1] > 1:
            x = x[:, 0::2] + x[:, 1::2]
        return x[:, 0]

    def _cumsum(self, child: jax.Array) -> jax.Array:
        """Running sum over the K children, left to right, with plain adds (deterministic)."""
        cols = [child[:, 0]]
        for j in range(1, self.k):
            cols.append(cols[-1] + child[:, j])
        return jnp.stack(cols, axis=-1)

    def _set_leaves(self, tree: jax.Array, idx: jax.Array, values: jax.Array) -> jax.Array:
        """Write leaves ``idx`` (out-of-range indices are dropped), then rebuild their ancestors."""
        tree = tree.at[self.leaves + idx].set(values, mode="drop")
        node = idx
        for level in range(self.depth - 1, -1, -1):  # D static steps (7 at 1e6), each vectorised
            node = node // self.k
            in_level = node < self.k ** level
            target = jnp.where(in_level, self.offsets[level] + node, self.tree_size)
            tree = tree.at[target].set(self._sum(self._children(tree, level, node)), mode="drop")
        return tree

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
        tree = state.tree
        total = tree[0]
        u = (jnp.arange(batch_size) + jax.random.uniform(key, (batch_size,))) / batch_size * total
        node = jnp.zeros((batch_size,), jnp.int32)
        rows = jnp.arange(batch_size)
        for level in range(self.depth):
            child = self._children(tree, level, node)  # (B, K)
            csum = self._cumsum(child)
            positive = child > 0
            hit = (u[:, None] < csum) & positive
            last_positive = self.k - 1 - jnp.argmax(positive[:, ::-1], axis=-1)
            c = jnp.where(hit.any(-1), jnp.argmax(hit, axis=-1), last_positive)
            u = jnp.maximum(u - (csum[rows, c] - child[rows, c]), 0.0)
            node = node * self.k + c
        p = tree[self.leaves + node]
        w = (state.size.astype(jnp.float32) * p / total) ** (-jnp.asarray(beta, jnp.float32))
        return _gather(state.data, node), node, w / jnp.max(w)

    def update_priorities(self, state: ReplayState, idx: jax.Array, td_errors: jax.Array) -> ReplayState:
        """Set priority (|td| + eps)^alpha; for an index given twice, the last value wins."""
        p = (jnp.abs(td_errors).astype(jnp.float32) + self.eps) ** self.alpha
        n = idx.shape[0]
        later_same = (idx[None, :] == idx[:, None]) & (jnp.arange(n)[None, :] > jnp.arange(n)[:, None])
        keep = ~jnp.any(later_same, axis=1)
        tree = self._set_leaves(state.tree, jnp.where(keep, idx, self._dropped), p)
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
