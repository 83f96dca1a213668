"""Replay buffers held in JAX arrays: a sum-tree prioritized buffer and a uniform one.

Both share one functional API over any pytree of transitions (Flashbax-style):
``init(example) -> state``, ``add(state, batch) -> state``,
``sample(state, key, batch_size, beta) -> (batch, indices, weights)``,
``update_priorities(state, indices, td_errors) -> state``. Everything jits, nothing loops in
Python over items or tree nodes, and the state is plain arrays (checkpoint it as it is).
Donate the state to jitted callers (``donate_argnums``) so adds write in place.

Storage: the transitions' leaves are packed side by side into one (capacity, width) matrix
per dtype (a ``Layout``, static, travels in the state), so an add is one row write and a
sample one row gather per dtype, whatever the pytree. Measured on 2 cores: gathering 256 rows
of five separate leaves cost three times one gather of the same floats packed, and every
extra leaf is an extra buffer for each jitted call to pass.

Sum tree: a K-ary tree (K = 8 by default) flattened level by level into one array ``tree``:
the root first, then its K children, and so on down to the K^D >= capacity leaves. Node j of
level d holds the sum of its K children. Wide nodes keep the tree shallow (7 levels at 1e6
items against 20 for a binary tree). After every write the ancestors of the written leaves
are recomputed *from their children* (never updated by deltas), so the sums cannot drift:
each node is always the float32 sum of its K children, and the root's error against the
exact sum is bounded by D log2(K) roundings (about 1.3e-6 relative at 1e6 items), whatever
the history. Sampling only ever enters a child whose sum is positive, so a leaf of priority
zero (an empty slot or a zero priority) can never be drawn, even when rounding puts the
sampled mass past the last positive child.

Two ways to write leaves, the same bits either way (a test holds them equal):
``"scan"`` visits the written leaves one after another, each rebuilding its D ancestors; a
later write of the same index simply overwrites an earlier one. On a CPU a loop step costs
nanoseconds and this is the fastest (3x the vectorised form at 256 writes, measured here).
``"vector"`` writes all leaves at once and rebuilds each level for all of them in one
gather and one scatter, D steps in all, keeping only the last of duplicate indices; on a
GPU or TPU, where every loop step is a kernel launch, this is the one to use.
``"auto"`` (default) picks scan on the CPU backend and vector elsewhere.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

Pytree = Any


@dataclasses.dataclass(frozen=True)
class Layout:
    """Where each leaf of a transition lives in the packed storage (static and hashable).

    Leaf i of the pytree occupies columns ``start[i]:start[i] + width[i]`` of storage matrix
    ``group[i]``; the matrices are one per distinct leaf dtype, in first-seen order."""

    treedef: Any
    shapes: tuple[tuple[int, ...], ...]  # per leaf, the shape of one item
    dtypes: tuple[str, ...]  # per leaf
    group: tuple[int, ...]  # per leaf, which storage matrix
    start: tuple[int, ...]  # per leaf, first column
    group_dtypes: tuple[str, ...]  # per storage matrix
    group_widths: tuple[int, ...]  # per storage matrix

    @classmethod
    def of(cls, example: Pytree) -> Layout:
        leaves, treedef = jax.tree_util.tree_flatten(example)
        if not leaves:
            raise ValueError("the example transition has no array leaves")
        shapes = tuple(tuple(int(d) for d in np.shape(x)) for x in leaves)
        dtypes = tuple(str(jnp.asarray(x).dtype) for x in leaves)
        group_dtypes = tuple(dict.fromkeys(dtypes))
        widths = [0] * len(group_dtypes)
        group, start = [], []
        for shape, dtype in zip(shapes, dtypes):
            g = group_dtypes.index(dtype)
            group.append(g)
            start.append(widths[g])
            widths[g] += math.prod(shape)
        return cls(treedef, shapes, dtypes, tuple(group), tuple(start), group_dtypes, tuple(widths))

    def alloc(self, capacity: int) -> tuple[jax.Array, ...]:
        return tuple(jnp.zeros((capacity, w), dt) for dt, w in zip(self.group_dtypes, self.group_widths))

    def pack(self, batch: Pytree) -> tuple[jax.Array, ...]:
        """(n, width) rows per storage matrix from a batch with leading axis n."""
        leaves = self.treedef.flatten_up_to(batch)
        n = leaves[0].shape[0]
        cols: list[list[jax.Array]] = [[] for _ in self.group_dtypes]
        for x, g, shape in zip(leaves, self.group, self.shapes):
            x = jnp.asarray(x)
            if x.shape[1:] != shape:
                raise ValueError(f"a transition leaf has item shape {x.shape[1:]}, the buffer stores {shape}")
            cols[g].append(x.reshape(n, -1).astype(self.group_dtypes[g]))
        return tuple(jnp.concatenate(c, axis=1) if len(c) > 1 else c[0] for c in cols)

    def unpack(self, rows: tuple[jax.Array, ...]) -> Pytree:
        """The pytree back from rows (n, width) of every storage matrix."""
        n = rows[0].shape[0]
        leaves = [rows[g][:, s:s + math.prod(shape)].reshape(n, *shape)
                  for g, s, shape in zip(self.group, self.start, self.shapes)]
        return jax.tree_util.tree_unflatten(self.treedef, leaves)


@struct.dataclass
class ReplayState:
    storage: tuple[jax.Array, ...]  # one (capacity, width) matrix per dtype, see Layout
    tree: jax.Array  # (tree_size,) float32 sum tree of priorities (unused, size 2, when uniform)
    max_priority: jax.Array  # () float32, priority given to new items
    insert: jax.Array  # () int32, next slot written
    size: jax.Array  # () int32, filled slots
    layout: Layout = struct.field(pytree_node=False)


def _ring_slots(state: ReplayState, n: int, capacity: int) -> jax.Array:
    return (state.insert + jnp.arange(n, dtype=jnp.int32)) % capacity


def _store(state: ReplayState, idx: jax.Array, batch: Pytree, capacity: int) -> ReplayState:
    """Rows written at ``idx``; the ring position and fill count moved on by the batch."""
    rows = state.layout.pack(batch)
    storage = tuple(m.at[idx].set(r, mode="promise_in_bounds", unique_indices=True) for m, r in zip(state.storage, rows))
    n = idx.shape[0]
    return state.replace(storage=storage, insert=(state.insert + n) % capacity, size=jnp.minimum(state.size + n, capacity))


def _load(state: ReplayState, idx: jax.Array) -> Pytree:
    return state.layout.unpack(tuple(m.at[idx].get(mode="promise_in_bounds") for m in state.storage))


def _check_batch(batch: Pytree, capacity: int) -> int:
    n = jax.tree_util.tree_leaves(batch)[0].shape[0]
    if n > capacity:
        raise ValueError(f"cannot add {n} items at once to a buffer of capacity {capacity}")
    return n


class PrioritizedReplay:
    """Proportional prioritized replay (Schaul et al.) on a K-ary sum tree; config is static."""

    def __init__(self, capacity: int, alpha: float = 0.4, eps: float = 1e-6, branching: int = 8,
                 method: str = "auto") -> None:
        if capacity < 1:
            raise ValueError(f"replay capacity must be >= 1, got {capacity}")
        if alpha < 0 or eps <= 0:
            raise ValueError(f"PER needs alpha >= 0 and eps > 0, got alpha={alpha}, eps={eps}")
        if branching < 2:
            raise ValueError(f"sum-tree branching must be >= 2, got {branching}")
        if method not in ("auto", "scan", "vector"):
            raise ValueError(f"sum-tree write method must be auto, scan or vector, got {method!r}")
        self.capacity, self.alpha, self.eps, self.k = capacity, alpha, eps, branching
        self.method = method if method != "auto" else ("scan" if jax.default_backend() == "cpu" else "vector")
        self.depth = max(1, math.ceil(math.log(capacity, branching) - 1e-9))
        sizes = [branching ** d for d in range(self.depth + 1)]
        self.offsets = [sum(sizes[:d]) for d in range(self.depth + 1)]
        self.leaves = self.offsets[-1]  # flat index of leaf 0
        self.tree_size = sum(sizes)
        self._dropped = branching ** (self.depth + 1)  # an item index that is out of range at every level

    def init(self, example: Pytree) -> ReplayState:
        layout = Layout.of(example)
        return ReplayState(storage=layout.alloc(self.capacity), tree=jnp.zeros(self.tree_size, jnp.float32),
                           max_priority=jnp.ones((), jnp.float32), insert=jnp.zeros((), jnp.int32),
                           size=jnp.zeros((), jnp.int32), layout=layout)

    def items(self, state: ReplayState) -> Pytree:
        """Every stored slot as the transition pytree (leading axis capacity), for inspection."""
        return state.layout.unpack(state.storage)

    @staticmethod
    def _sum(child: jax.Array) -> jax.Array:
        """Sum over the last axis in a fixed pairwise order with plain adds: the same bits
        eagerly, under jit, and in both write methods (a reduction may reassociate)."""
        width = child.shape[-1]
        pad = (1 << (width - 1).bit_length()) - width
        x = jnp.pad(child, [(0, 0)] * (child.ndim - 1) + [(0, pad)]) if pad else child
        while x.shape[-1] > 1:
            x = x[..., 0::2] + x[..., 1::2]
        return x[..., 0]

    def _set_leaves(self, tree: jax.Array, idx: jax.Array, values: jax.Array) -> jax.Array:
        """Write leaves ``idx`` (indices outside [0, capacity) are ignored; of duplicates the
        last wins), then rebuild their ancestors from their children."""
        if self.method == "scan":
            return self._set_leaves_scan(tree, idx, values)
        return self._set_leaves_vector(tree, idx, values)

    def _set_leaves_scan(self, tree: jax.Array, idx: jax.Array, values: jax.Array) -> jax.Array:
        k = self.k

        def write_one(tree: jax.Array, item: tuple[jax.Array, jax.Array]) -> tuple[jax.Array, None]:
            i, v = item
            valid = (i >= 0) & (i < self.capacity)
            i = jnp.where(valid, i, 0)  # an ignored index rewrites leaf 0 with its own value
            v = jnp.where(valid, v, tree[self.leaves])
            tree = jax.lax.dynamic_update_slice(tree, v[None], (self.leaves + i,))
            node = i
            for level in range(self.depth - 1, -1, -1):  # D static steps, each K reads and a write
                node = node // k
                child = jax.lax.dynamic_slice(tree, (self.offsets[level + 1] + node * k,), (k,))
                tree = jax.lax.dynamic_update_slice(tree, self._sum(child)[None], (self.offsets[level] + node,))
            return tree, None

        return jax.lax.scan(write_one, tree, (idx.astype(jnp.int32), values.astype(jnp.float32)))[0]

    def _set_leaves_vector(self, tree: jax.Array, idx: jax.Array, values: jax.Array) -> jax.Array:
        n = idx.shape[0]
        idx = jnp.where((idx >= 0) & (idx < self.capacity), idx, self._dropped)
        later_same = (idx[None, :] == idx[:, None]) & (jnp.arange(n)[None, :] > jnp.arange(n)[:, None])
        idx = jnp.where(jnp.any(later_same, axis=1), self._dropped, idx)  # of duplicates, the last wins
        tree = tree.at[self.leaves + idx].set(values.astype(jnp.float32), mode="drop")
        node = idx
        for level in range(self.depth - 1, -1, -1):  # D static steps (7 at 1e6), each vectorised
            node = node // self.k
            in_level = node < self.k ** level
            target = jnp.where(in_level, self.offsets[level] + node, self.tree_size)
            child_idx = self.offsets[level + 1] + node[:, None] * self.k + jnp.arange(self.k)
            child = tree.at[child_idx].get(mode="fill", fill_value=0.0)
            tree = tree.at[target].set(self._sum(child), mode="drop")
        return tree

    def add(self, state: ReplayState, batch: Pytree) -> ReplayState:
        """Write a batch (leading axis n <= capacity) at the ring position, max priority each."""
        n = _check_batch(batch, self.capacity)
        idx = _ring_slots(state, n, self.capacity)
        tree = self._set_leaves(state.tree, idx, jnp.full((n,), state.max_priority))
        return _store(state, idx, batch, self.capacity).replace(tree=tree)

    def priorities(self, state: ReplayState) -> jax.Array:
        return state.tree[self.leaves:self.leaves + self.capacity]

    def _descend(self, tree: jax.Array, u: jax.Array) -> jax.Array:
        """Leaf index for each mass ``u`` in [0, total), all descents at once, level by level."""
        k, cols = self.k, jnp.arange(self.k)
        node = jnp.zeros(u.shape, jnp.int32)
        for level in range(self.depth):
            child = tree.at[self.offsets[level + 1] + node[:, None] * k + cols].get(mode="promise_in_bounds")
            running = [child[:, 0]]
            for j in range(1, k):  # left-to-right running sum with plain adds (deterministic)
                running.append(running[-1] + child[:, j])
            csum = jnp.stack(running, axis=-1)
            # the first child whose running sum passes u, where the sum rises, so its mass is
            # positive; past the end (rounding), the last child where it rises; child 0 of an
            # empty tree. (A child too light to move the float32 sum is skipped: its share is
            # below 2^-24 of its siblings'.) Every test is on csum alone, which lets XLA fuse
            # the level into fewer loops: 1.8x faster descents than testing child > 0.
            passed = jnp.sum(csum <= u[:, None], axis=-1)
            last_rise = jnp.sum(csum < csum[:, -1:], axis=-1)
            c = jnp.minimum(passed, last_rise)
            before = jnp.sum(jnp.where(cols == (c - 1)[:, None], csum, 0.0), axis=-1)  # one nonzero term: exact
            u = jnp.maximum(u - before, 0.0)
            node = node * k + c
        return node

    def sample(self, state: ReplayState, key: jax.Array, batch_size: int, beta: jax.Array | float
               ) -> tuple[Pytree, jax.Array, jax.Array]:
        """Stratified proportional sampling: one draw in each of ``batch_size`` equal slices of
        the total priority, all descents of the tree at once."""
        tree = state.tree
        total = tree[0]
        u = (jnp.arange(batch_size) + jax.random.uniform(key, (batch_size,))) / batch_size * total
        node = self._descend(tree, u)
        p = tree[self.leaves + node]
        w = (state.size.astype(jnp.float32) * p / total) ** (-jnp.asarray(beta, jnp.float32))
        return _load(state, node), node, w / jnp.max(w)

    def update_priorities(self, state: ReplayState, idx: jax.Array, td_errors: jax.Array) -> ReplayState:
        """Set priority (|td| + eps)^alpha; for an index given twice, the last value wins."""
        p = (jnp.abs(td_errors).astype(jnp.float32) + self.eps) ** self.alpha
        tree = self._set_leaves(state.tree, idx, p)
        return state.replace(tree=tree, max_priority=jnp.maximum(state.max_priority, jnp.max(p)))


class UniformReplay:
    """Same API, uniform sampling over the filled slots, weights all ones."""

    def __init__(self, capacity: int, **_: Any) -> None:
        if capacity < 1:
            raise ValueError(f"replay capacity must be >= 1, got {capacity}")
        self.capacity = capacity

    def init(self, example: Pytree) -> ReplayState:
        layout = Layout.of(example)
        return ReplayState(storage=layout.alloc(self.capacity), tree=jnp.zeros((2,), jnp.float32),
                           max_priority=jnp.ones((), jnp.float32), insert=jnp.zeros((), jnp.int32),
                           size=jnp.zeros((), jnp.int32), layout=layout)

    def items(self, state: ReplayState) -> Pytree:
        return state.layout.unpack(state.storage)

    def add(self, state: ReplayState, batch: Pytree) -> ReplayState:
        n = _check_batch(batch, self.capacity)
        return _store(state, _ring_slots(state, n, self.capacity), batch, self.capacity)

    def sample(self, state: ReplayState, key: jax.Array, batch_size: int, beta: jax.Array | float
               ) -> tuple[Pytree, jax.Array, jax.Array]:
        idx = jax.random.randint(key, (batch_size,), 0, jnp.maximum(state.size, 1))
        return _load(state, idx), idx, jnp.ones((batch_size,), jnp.float32)

    def update_priorities(self, state: ReplayState, idx: jax.Array, td_errors: jax.Array) -> ReplayState:
        return state


def beta_schedule(frames_sampled: jax.Array, beta0: float, beta1: float, frames: float) -> jax.Array:
    """Importance-sampling exponent annealed linearly from beta0 to beta1 over ``frames``."""
    frac = jnp.clip(jnp.asarray(frames_sampled, jnp.float32) / frames, 0.0, 1.0)
    return beta0 + frac * (beta1 - beta0)
