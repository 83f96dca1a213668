"""Per-episode tasks: coal lumps on the belt and each arm's target (SPEC 3, Eq. 1).

Everything is jax.numpy and batched: rejection sampling draws a fixed number of candidates at
once and keeps the first valid one, so a reset costs the same in every environment of a vmap;
all of a task's random numbers come from one PRNG call (``Uniforms``).
"""

from __future__ import annotations

from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

from mjx_grasp import kinematics
from mjx_grasp.config import EnvConfig, SceneConfig
from mjx_grasp.modes import Mode


@struct.dataclass
class Task:
    targets: jax.Array  # (2, 3) world positions of the pre-grasp points
    has_target: jax.Array  # (2,) bool
    mode: jax.Array  # () int: Mode.SINGLE or Mode.DUAL
    coal_pos: jax.Array  # (K, 3) mocap positions
    coal_quat: jax.Array  # (K, 4)
    coal_lo: jax.Array  # (K, 3) axis-aligned box of each lump (parked lumps far below)
    coal_hi: jax.Array  # (K, 3)
    valid: jax.Array  # () bool: every target met every constraint (False only if sampling failed)


class Uniforms:
    """One block of U(0, 1) draws handed out slice by slice, so a whole reset costs one PRNG call.

    Each jax.random call compiles to its own threefry loop, and the reset runs inside every
    environment step (auto-reset); docs/measurements.md has the compile times."""

    def __init__(self, key: jax.Array, n: int) -> None:
        self.u, self.n, self.used = jax.random.uniform(key, (n,)), n, 0

    def take(self, shape: tuple[int, ...] = (), low: Any = 0.0, high: Any = 1.0) -> jax.Array:
        size = int(np.prod(shape))
        if self.used + size > self.n:
            raise ValueError(f"asked for more than the {self.n} uniforms drawn")
        x = self.u[self.used:self.used + size].reshape(shape)
        self.used += size
        return low + x * (high - low)

    def integer(self, low: Any, high: Any) -> jax.Array:
        """An integer in [low, high) (high exclusive), uniform."""
        return jnp.minimum(low + jnp.floor(self.take() * (high - low)).astype(jnp.int32), high - 1)


def draws_per_task(scene: SceneConfig, env: EnvConfig) -> int:
    """How many uniforms sample_task uses: coal (count, order, x, y, yaw per lump), mode and
    arm, the single target (region, x, y, z per candidate), the rod (5 per candidate)."""
    k, m = len(scene.coal_sizes), env.sample_candidates
    return (1 + 4 * k) + 2 + (1 + 3 * m) + 5 * m


def reachable(p: jax.Array, base: jax.Array, scene: SceneConfig, xp: Any = jnp) -> jax.Array:
    """Where ``kinematics.tool_down_ik`` would succeed and the reach bound holds, with no trig.

    The IK's elbow angle is r2 = -arccos(c), so its limit check is a bound on c itself:
    r2 >= lower <=> c >= cos(-lower) (arccos falls on [-1, 1]); r2 <= upper always holds for
    upper >= 0. tests/test_env.py holds this equal to the IK's own ``ok``. numpy or jax.numpy (``xp``)."""
    rel = p - base
    x, y, z = rel[..., 0], rel[..., 1], rel[..., 2]
    u2 = x * x + y * y - kinematics.D4 ** 2
    uw = xp.sqrt(xp.maximum(u2, 0.0)) - kinematics.TCP_FORWARD_OF_WRIST
    zw = z + kinematics.TCP_BELOW_WRIST - kinematics.D1
    l2, l3 = -kinematics.A2, -kinematics.A3
    c = (uw * uw + zw * zw - l2 * l2 - l3 * l3) / (2 * l2 * l3)
    lower, upper = kinematics.JOINT_LIMITS[2]
    assert upper >= 0 and -lower <= np.pi, "the elbow limits no longer fit this closed form"
    c_min = max(-1.0, float(np.cos(-lower)))
    return (u2 > 0) & (c <= 1.0) & (c >= c_min) & (xp.sum(rel * rel, axis=-1) <= scene.max_reach ** 2)


def outside_coal(p: jax.Array, lo: jax.Array, hi: jax.Array, margin: float) -> jax.Array:
    """True where the (x, y) of ``p`` (..., 3) lies outside every lump's box grown by ``margin``."""
    xy = p[..., None, :2]
    inside = jnp.all((xy >= lo[:, :2] - margin) & (xy <= hi[:, :2] + margin), axis=-1)
    return ~jnp.any(inside, axis=-1)


def sample_coal(draw: Uniforms, scene: SceneConfig, env: EnvConfig) -> tuple[jax.Array, ...]:
    sizes = jnp.asarray(scene.coal_sizes)
    k = sizes.shape[0]
    n = draw.integer(env.n_coal[0], min(env.n_coal[1], k) + 1)
    order = draw.take((k,))
    rank = jnp.sum(order[None, :] < order[:, None], axis=1)  # a random permutation of 0..k-1
    active = rank < n  # a random subset of n lumps
    radius, half_len = sizes[:, 0], sizes[:, 1]
    x0, x1 = scene.belt_x
    y0, y1 = scene.belt_y
    ext = radius + half_len
    x = x0 + ext + draw.take((k,)) * (x1 - x0 - 2 * ext)
    y = y0 + ext + draw.take((k,)) * (y1 - y0 - 2 * ext)
    yaw = draw.take((k,), -jnp.pi, jnp.pi)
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


def sample_single_target(draw: Uniforms, arm: jax.Array, lo: jax.Array, hi: jax.Array,
                         scene: SceneConfig, env: EnvConfig) -> tuple[jax.Array, jax.Array]:
    """One target in arm ``arm``'s half of the belt; primary region with probability p_primary."""
    m = env.sample_candidates
    bases = jnp.asarray(scene.arm_bases)
    base = bases[arm]
    y_mid = 0.5 * (scene.belt_y[0] + scene.belt_y[1])
    ylo = jnp.where(arm == 0, scene.belt_y[0], y_mid)
    yhi = jnp.where(arm == 0, y_mid, scene.belt_y[1])
    want_primary = draw.take() < env.p_primary
    x = draw.take((m,), scene.belt_x[0], scene.belt_x[1])
    y = draw.take((m,), ylo, yhi)
    z = scene.belt_top + draw.take((m,), env.target_height[0], env.target_height[1])
    p = jnp.stack([x, y, z], -1)
    horizontal = jnp.linalg.norm(p[:, :2] - base[:2], axis=-1)
    primary = horizontal <= env.primary_radius
    ok = reachable(p, base, scene) & outside_coal(p, lo, hi, env.coal_margin)
    in_region = jnp.where(want_primary, primary, ~primary)
    # the asked-for region first; the other region only if no candidate fell in it
    target, valid = _first_valid(ok & in_region, p)
    fallback, fallback_ok = _first_valid(ok, p)
    return jnp.where(valid, target, fallback), valid | fallback_ok


def sample_rod_targets(draw: Uniforms, lo: jax.Array, hi: jax.Array, scene: SceneConfig,
                       env: EnvConfig) -> tuple[jax.Array, jax.Array]:
    """The two grasp points of a rod lying across both areas: arm 1's at y < 0, arm 2's at y > 0."""
    m = env.sample_candidates
    cx = draw.take((m,), scene.belt_x[0] + 0.05, scene.belt_x[1] - 0.05)
    cy = draw.take((m,), -0.1, 0.1)
    ang = draw.take((m,), -env.rod_max_angle, env.rod_max_angle)
    sep = draw.take((m,), env.rod_grasp_separation[0], env.rod_grasp_separation[1])
    z = scene.belt_top + draw.take((m,), env.target_height[0], env.target_height[1])
    d = jnp.stack([jnp.sin(ang), jnp.cos(ang)], -1) * (sep / 2)[:, None]
    p1 = jnp.stack([cx - d[:, 0], cy - d[:, 1], z], -1)
    p2 = jnp.stack([cx + d[:, 0], cy + d[:, 1], z], -1)
    bases = jnp.asarray(scene.arm_bases)
    in_belt = lambda p: (p[:, 0] >= scene.belt_x[0]) & (p[:, 0] <= scene.belt_x[1])
    ok = (in_belt(p1) & in_belt(p2) & (p1[:, 1] < 0) & (p2[:, 1] > 0)
          & reachable(p1, bases[0], scene) & reachable(p2, bases[1], scene)
          & outside_coal(p1, lo, hi, env.coal_margin) & outside_coal(p2, lo, hi, env.coal_margin))
    i = jnp.argmax(ok)
    return jnp.stack([p1[i], p2[i]]), ok[i]


def sample_task(key: jax.Array, scene: SceneConfig, env: EnvConfig, mode: jax.Array | int | None = None) -> Task:
    """A random task of ``mode`` (Mode.SINGLE or Mode.DUAL, or an int array of them under
    vmap); None draws the training mix, DUAL with probability p_dual."""
    draw = Uniforms(key, draws_per_task(scene, env))
    pos, quat, lo, hi = sample_coal(draw, scene, env)
    drawn = jnp.where(draw.take() < env.p_dual, Mode.DUAL, Mode.SINGLE)
    mode = (drawn if mode is None else jnp.asarray(mode)).astype(jnp.int32)
    arm = draw.integer(0, 2)
    single_p, single_ok = sample_single_target(draw, arm, lo, hi, scene, env)
    dual_p, dual_ok = sample_rod_targets(draw, lo, hi, scene, env)
    assert draw.used == draw.n, "draws_per_task is out of step with the sampler"
    is_dual = mode == Mode.DUAL
    # the idle arm's "target" is its own home TCP (never used: it has no target)
    single_targets = jnp.where(jnp.arange(2)[:, None] == arm, single_p, 0.0)
    targets = jnp.where(is_dual, dual_p, single_targets)
    has_target = jnp.where(is_dual, jnp.ones(2, bool), jnp.arange(2) == arm)
    return Task(targets=targets, has_target=has_target, mode=mode, coal_pos=pos, coal_quat=quat,
                coal_lo=lo, coal_hi=hi, valid=jnp.where(is_dual, dual_ok, single_ok))


def to_numpy(task: Task) -> Task:
    return jax.tree_util.tree_map(np.asarray, task)
