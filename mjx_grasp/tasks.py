"""Per-episode tasks: coal lumps on the belt and each arm's target (SPEC 3, Eq. 1).

Everything is jax.numpy and batched: rejection sampling draws a fixed number of candidates at
once and keeps the first valid one, so a reset costs the same in every environment of a vmap.
"""

from __future__ import annotations

from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

from mjx_grasp import kinematics
from mjx_grasp.config import EnvConfig, SceneConfig

SINGLE, DUAL = 0, 1


@struct.dataclass
class Task:
    targets: jax.Array  # (2, 3) world positions of the pre-grasp points
    has_target: jax.Array  # (2,) bool
    mode: jax.Array  # () int: SINGLE or DUAL
    coal_pos: jax.Array  # (K, 3) mocap positions
    coal_quat: jax.Array  # (K, 4)
    coal_lo: jax.Array  # (K, 3) axis-aligned box of each lump (parked lumps far below)
    coal_hi: jax.Array  # (K, 3)
    valid: jax.Array  # () bool: every target met every constraint (False only if sampling failed)


def _reachable(p: jax.Array, base: jax.Array, scene: SceneConfig) -> jax.Array:
    rel = p - base
    _, ok = kinematics.tool_down_ik(rel, xp=jnp)
    return ok & (jnp.linalg.norm(rel, axis=-1) <= scene.max_reach)


def outside_coal(p: jax.Array, lo: jax.Array, hi: jax.Array, margin: float) -> jax.Array:
    """True where the (x, y) of ``p`` (..., 3) lies outside every lump's box grown by ``margin``."""
    xy = p[..., None, :2]
    inside = jnp.all((xy >= lo[:, :2] - margin) & (xy <= hi[:, :2] + margin), axis=-1)
    return ~jnp.any(inside, axis=-1)


def sample_coal(key: jax.Array, scene: SceneConfig, env: EnvConfig) -> tuple[jax.Array, ...]:
    sizes = jnp.asarray(scene.coal_sizes)
    k = sizes.shape[0]
    k_n, k_perm, k_x, k_y, k_yaw = jax.random.split(key, 5)
    n = jax.random.randint(k_n, (), env.n_coal[0], min(env.n_coal[1], k) + 1)
    rank = jnp.argsort(jax.random.uniform(k_perm, (k,)))
    active = rank < n
    radius, half_len = sizes[:, 0], sizes[:, 1]
    x0, x1 = scene.belt_x
    y0, y1 = scene.belt_y
    ext = radius + half_len
    x = x0 + ext + jax.random.uniform(k_x, (k,)) * (x1 - x0 - 2 * ext)
    y = y0 + ext + jax.random.uniform(k_y, (k,)) * (y1 - y0 - 2 * ext)
    yaw = jax.random.uniform(k_yaw, (k,), minval=-jnp.pi, maxval=jnp.pi)
    parked = jnp.stack([jnp.zeros(k), jnp.zeros(k), scene.coal_parking_z - jnp.arange(k)], -1)
    pos = jnp.where(active[:, None], jnp.stack([x, y, scene.belt_top + radius], -1), parked)
    quat = jnp.stack([jnp.cos(yaw / 2), jnp.zeros(k), jnp.zeros(k), jnp.sin(yaw / 2)], -1)
    quat = jnp.where(active[:, None], quat, jnp.array([1.0, 0, 0, 0]))
    axis = jnp.stack([jnp.cos(yaw), jnp.sin(yaw), jnp.zeros(k)], -1) * half_len[:, None]
    axis = jnp.where(active[:, None], axis, 0.0)
    lo = jnp.minimum(pos - axis, pos + axis) - radius[:, None]
    hi = jnp.maximum(pos - axis, pos + axis) + radius[:, None]
    return pos, quat, lo, hi


def _first_valid(valid: jax.Array, points: jax.Array) -> tuple[jax.Array, jax.Array]:
    i = jnp.argmax(valid)
    return points[i], valid[i]


def sample_single_target(key: jax.Array, arm: jax.Array, lo: jax.Array, hi: jax.Array,
                         scene: SceneConfig, env: EnvConfig) -> tuple[jax.Array, jax.Array]:
    """One target in arm ``arm``'s half of the belt; primary region with probability p_primary."""
    m = env.sample_candidates
    k_r, k_x, k_y, k_z = jax.random.split(key, 4)
    bases = jnp.asarray(scene.arm_bases)
    base = bases[arm]
    y_mid = 0.5 * (scene.belt_y[0] + scene.belt_y[1])
    ylo = jnp.where(arm == 0, scene.belt_y[0], y_mid)
    yhi = jnp.where(arm == 0, y_mid, scene.belt_y[1])
    x = jax.random.uniform(k_x, (m,), minval=scene.belt_x[0], maxval=scene.belt_x[1])
    y = ylo + jax.random.uniform(k_y, (m,)) * (yhi - ylo)
    z = scene.belt_top + jax.random.uniform(k_z, (m,), minval=env.target_height[0], maxval=env.target_height[1])
    p = jnp.stack([x, y, z], -1)
    horizontal = jnp.linalg.norm(p[:, :2] - base[:2], axis=-1)
    primary = horizontal <= env.primary_radius
    want_primary = jax.random.uniform(k_r) < env.p_primary
    ok = _reachable(p, base, scene) & outside_coal(p, lo, hi, env.coal_margin)
    in_region = jnp.where(want_primary, primary, ~primary)
    # the asked-for region first; the other region only if no candidate fell in it
    target, valid = _first_valid(ok & in_region, p)
    fallback, fallback_ok = _first_valid(ok, p)
    return jnp.where(valid, target, fallback), valid | fallback_ok


def sample_rod_targets(key: jax.Array, lo: jax.Array, hi: jax.Array, scene: SceneConfig,
                       env: EnvConfig) -> tuple[jax.Array, jax.Array]:
    """The two grasp points of a rod lying across both areas: arm 1's at y < 0, arm 2's at y > 0."""
    m = env.sample_candidates
    k_c, k_a, k_s, k_z, k_x = jax.random.split(key, 5)
    cx = jax.random.uniform(k_x, (m,), minval=scene.belt_x[0] + 0.05, maxval=scene.belt_x[1] - 0.05)
    cy = jax.random.uniform(k_c, (m,), minval=-0.1, maxval=0.1)
    ang = jax.random.uniform(k_a, (m,), minval=-env.rod_max_angle, maxval=env.rod_max_angle)
    sep = jax.random.uniform(k_s, (m,), minval=env.rod_grasp_separation[0], maxval=env.rod_grasp_separation[1])
    z = scene.belt_top + jax.random.uniform(k_z, (m,), minval=env.target_height[0], maxval=env.target_height[1])
    d = jnp.stack([jnp.sin(ang), jnp.cos(ang)], -1) * (sep / 2)[:, None]
    p1 = jnp.stack([cx - d[:, 0], cy - d[:, 1], z], -1)
    p2 = jnp.stack([cx + d[:, 0], cy + d[:, 1], z], -1)
    bases = jnp.asarray(scene.arm_bases)
    in_belt = lambda p: (p[:, 0] >= scene.belt_x[0]) & (p[:, 0] <= scene.belt_x[1])  # noqa: E731
    ok = (in_belt(p1) & in_belt(p2) & (p1[:, 1] < 0) & (p2[:, 1] > 0)
          & _reachable(p1, bases[0], scene) & _reachable(p2, bases[1], scene)
          & outside_coal(p1, lo, hi, env.coal_margin) & outside_coal(p2, lo, hi, env.coal_margin))
    i = jnp.argmax(ok)
    return jnp.stack([p1[i], p2[i]]), ok[i]


def sample_task(key: jax.Array, scene: SceneConfig, env: EnvConfig, mode: Any = -1) -> Task:
    """A random task. ``mode`` SINGLE or DUAL fixes it; -1 draws DUAL with probability p_dual."""
    k_coal, k_mode, k_arm, k_single, k_dual = jax.random.split(key, 5)
    pos, quat, lo, hi = sample_coal(k_coal, scene, env)
    drawn = jnp.where(jax.random.uniform(k_mode) < env.p_dual, DUAL, SINGLE)
    mode = jnp.where(jnp.asarray(mode) < 0, drawn, mode).astype(jnp.int32)
    arm = jax.random.randint(k_arm, (), 0, 2)
    single_p, single_ok = sample_single_target(k_single, arm, lo, hi, scene, env)
    dual_p, dual_ok = sample_rod_targets(k_dual, lo, hi, scene, env)
    is_dual = mode == DUAL
    # the idle arm's "target" is its own home TCP (never used: it has no target)
    single_targets = jnp.where(jnp.arange(2)[:, None] == arm, single_p, 0.0)
    targets = jnp.where(is_dual, dual_p, single_targets)
    has_target = jnp.where(is_dual, jnp.ones(2, bool), jnp.arange(2) == arm)
    return Task(targets=targets, has_target=has_target, mode=mode, coal_pos=pos, coal_quat=quat,
                coal_lo=lo, coal_hi=hi, valid=jnp.where(is_dual, dual_ok, single_ok))


def to_numpy(task: Task) -> Task:
    return jax.tree_util.tree_map(np.asarray, task)
