"""The multi-factor reaching reward (SPEC 3, the paper's Eq. 14-19).

Written once for numpy and jax.numpy (the ``xp`` argument), so the MJX environment and the
classic MuJoCo twin compute the same numbers from the same code.
"""

from __future__ import annotations

from typing import Any

from mjx_grasp.config import RewardConfig


def distance_term(dist: Any, cfg: RewardConfig, xp: Any) -> Any:
    """-alpha * d plus R_add: each threshold passed adds its value (they accumulate)."""
    r = -cfg.alpha * dist
    for threshold, value in zip(cfg.add_thresholds, cfg.add_values):
        r = r + value * (dist < threshold)
    return r


def guidance_term(dist: Any, prev_dist: Any, cfg: RewardConfig, xp: Any) -> Any:
    """+0.05 when the TCP came closer this step, -0.1 when it moved away, 0 when unchanged."""
    return xp.where(dist < prev_dist, cfg.guidance_closer, xp.where(dist > prev_dist, cfg.guidance_farther, 0.0))


def update_hold(hold: Any, dist: Any, cfg: RewardConfig, xp: Any) -> Any:
    """Consecutive steps within the done radius (reset to 0 on leaving it)."""
    return xp.where(dist < cfg.done_radius, hold + 1, 0)


def reward(dist: Any, prev_dist: Any, collided: Any, newly_done: Any, active: Any, cfg: RewardConfig, xp: Any) -> Any:
    """Per-agent reward; agents without a live target (``active`` False) get 0."""
    r = xp.zeros_like(dist)
    if cfg.use_distance:
        r = r + distance_term(dist, cfg, xp)
    if cfg.use_collision:
        r = r - cfg.collision_penalty * collided
    if cfg.use_guidance:
        r = r + guidance_term(dist, prev_dist, cfg, xp)
    if cfg.use_done:
        r = r + cfg.done_bonus * newly_done
    return xp.where(active, r, 0.0)
