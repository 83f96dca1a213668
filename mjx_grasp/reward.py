"""The multi-factor reaching reward (SPEC 3, the paper's Eq. 14-19), as named terms.

Written once for numpy and jax.numpy (the ``xp`` argument), so the MJX environment, the
classic twin and the pick and place compute the same numbers from the same code. ``reward_terms``
returns every term by name (a switched-off term is zero) and ``total_reward`` is the one
place that sums them; the trainer logs each term per arm.
"""

from __future__ import annotations

from typing import Any

from mjx_grasp.config import RewardConfig


def add_term_names(cfg: RewardConfig) -> tuple[str, ...]:
    """R_add is a staircase: one term per distance threshold (``add_0.2``, ``add_0.1``, ...)."""
    return tuple(f"add_{t:g}" for t in cfg.add_thresholds)


def term_names(cfg: RewardConfig) -> tuple[str, ...]:
    """The terms in the order ``total_reward`` adds them (``missed`` only where it can pay)."""
    return ("distance", *add_term_names(cfg), "collision", "guidance", "done") + (
        ("missed",) if cfg.missed_penalty > 0 else ())


def distance_term(dist: Any, cfg: RewardConfig, xp: Any) -> Any:
    """-alpha * d plus R_add: each threshold passed adds its value (they accumulate)."""
    r = -cfg.alpha * dist
    for threshold, value in zip(cfg.add_thresholds, cfg.add_values):
        r = r + value * (dist < threshold)
    return r


def guidance_term(dist: Any, prev_dist: Any, cfg: RewardConfig, xp: Any) -> Any:
    """+0.05 when the TCP came closer this step, -0.1 when it moved away, 0 when unchanged."""
    return xp.where(dist < prev_dist, cfg.guidance_closer, xp.where(dist > prev_dist, cfg.guidance_farther, 0.0))


def reward_terms(dist: Any, prev_dist: Any, collided: Any, newly_done: Any, active: Any, cfg: RewardConfig,
                 xp: Any, missed: Any = None) -> dict[str, Any]:
    """Every term per agent, zero for agents without a live target (``active`` False) and for
    terms the config switches off; ``missed`` (2,) flags targets that left the reachable area."""
    zero = xp.zeros_like(dist)
    terms = {"distance": -cfg.alpha * dist if cfg.use_distance else zero}
    for name, threshold, value in zip(add_term_names(cfg), cfg.add_thresholds, cfg.add_values):
        terms[name] = value * (dist < threshold) if cfg.use_distance else zero
    terms["collision"] = -(cfg.collision_penalty * collided) if cfg.use_collision else zero
    terms["guidance"] = guidance_term(dist, prev_dist, cfg, xp) if cfg.use_guidance else zero
    terms["done"] = cfg.done_bonus * newly_done if cfg.use_done else zero
    if cfg.missed_penalty > 0:
        terms["missed"] = -(cfg.missed_penalty * missed) if missed is not None else zero
    return {k: xp.where(active, v, 0.0) for k, v in terms.items()}


def total_reward(terms: dict[str, Any], cfg: RewardConfig, xp: Any) -> Any:
    """The reward: the switched-on terms added in ``term_names`` order (one fixed order, so
    every backend gets the same floats)."""
    on = {"distance": cfg.use_distance, "collision": cfg.use_collision, "guidance": cfg.use_guidance,
          "done": cfg.use_done, "missed": True}
    r = xp.zeros_like(terms["distance"])
    for name in term_names(cfg):
        if on.get(name, cfg.use_distance):  # the add_* terms go with the distance term
            r = r + terms[name]
    return r
