"""Every number of the pipeline, in one place, with the SPEC's defaults.

Config objects are frozen dataclasses (hashable, so jitted functions can close over them).
``validate()`` turns a bad value into one clear ``ConfigError``; presets live at the bottom.
"""

from __future__ import annotations

import dataclasses
import json
from dataclasses import dataclass, field
from typing import Any

from mjx_grasp import kinematics


class ConfigError(ValueError):
    """A configuration value out of range; the message names the field."""


def _check(cond: bool, msg: str) -> None:
    if not cond:
        raise ConfigError(msg)


# --------------------------------------------------------------------------------- scene ----
@dataclass(frozen=True)
class SceneConfig:
    """Geometry of the conveyor cell (SPEC 1), world frame, metres."""

    arm_bases: tuple[tuple[float, float, float], ...] = ((0.0, -0.5, 0.0), (0.0, 0.5, 0.0))
    platform_half: tuple[float, float, float] = (0.25, 0.75, 0.25)  # x, y, z half sizes; top at z=0
    belt_x: tuple[float, float] = (0.4, 0.9)
    belt_y: tuple[float, float] = (-0.75, 0.75)
    # Belt top height. Chosen by ``mjx_grasp.scene.reachable_fraction`` so that the most of each
    # arm's belt area is reachable with the tool down over the target-height band below.
    belt_top: float = -0.22
    belt_thickness: float = 0.05
    placement_x: tuple[float, float] = (-0.9, -0.4)
    placement_rim_height: float = 0.03
    max_reach: float = kinematics.MAX_REACH
    # Coal-lump slots of the reaching scene: (radius, half length) of capsules lying on the belt,
    # moved and turned per episode; an episode uses a random subset of them.
    coal_sizes: tuple[tuple[float, float], ...] = ((0.03, 0.03), (0.04, 0.05), (0.05, 0.04), (0.06, 0.06))
    coal_parking_z: float = -2.0  # inactive lumps wait here, far from every arm


# ------------------------------------------------------------------------------- reward -----
@dataclass(frozen=True)
class RewardConfig:
    """Multi-factor reward (SPEC 3, Eq. 14-19); each term can be switched off."""

    use_distance: bool = True
    use_collision: bool = True
    use_guidance: bool = True
    use_done: bool = True
    alpha: float = 1.0
    add_thresholds: tuple[float, ...] = (0.2, 0.1, 0.01)
    add_values: tuple[float, ...] = (0.1, 0.2, 0.3)
    collision_penalty: float = 1.0
    guidance_closer: float = 0.05
    guidance_farther: float = -0.1
    done_bonus: float = 10.0
    done_radius: float = 0.01
    done_hold_steps: int = 50

    def validate(self) -> None:
        _check(self.alpha >= 0, f"reward.alpha must be >= 0, got {self.alpha}")
        _check(len(self.add_thresholds) == len(self.add_values), "reward.add_thresholds and add_values differ in length")
        _check(self.done_radius > 0, f"reward.done_radius must be > 0, got {self.done_radius}")
        _check(self.done_hold_steps >= 1, f"reward.done_hold_steps must be >= 1, got {self.done_hold_steps}")


# ---------------------------------------------------------------------------------- env -----
@dataclass(frozen=True)
class EnvConfig:
    """The reaching MDP (SPEC 3)."""

    episode_length: int = 256
    # Target sampling (Eq. 1): coal boxes grown by this margin are forbidden.
    coal_margin: float = 0.03
    p_primary: float = 0.7
    # Primary region = the part of the arm's area within this horizontal distance of its base.
    primary_radius: float = 0.65
    target_height: tuple[float, float] = (0.08, 0.20)  # pre-grasp height above the belt top
    n_coal: tuple[int, int] = (2, 4)  # lumps per episode, inclusive range
    sample_candidates: int = 64  # rejection-sampling draws per target (vectorised)
    # Task mix: probability of a dual-arm (rod) task; single tasks pick either arm.
    p_dual: float = 0.5
    # Dual tasks: a rod lying across both areas; its two grasp points, one per arm.
    rod_grasp_separation: tuple[float, float] = (0.35, 0.7)
    rod_max_angle: float = 0.35  # rad, from the belt direction (y)
    # Actions (Eq. 5-6).
    action_low: float = -1.0
    action_high: float = 1.0
    step_size: float = 0.2  # rad per unit action per step; the trainer schedules it
    action_noise: float = 0.0  # sigma of Gaussian noise on the executed action (robustness)
    home_pose: tuple[float, ...] = (0.0, -0.6, -1.6, 0.0, 0.0, 0.0)  # r3, r4 from the constraint
    physics: str = "kinematic"  # "kinematic" (default, measured fastest) or "dynamic"
    dynamic_substeps: int = 10  # mjx.step calls per env step in the dynamic mode
    reward: RewardConfig = field(default_factory=RewardConfig)

    def validate(self) -> None:
        _check(self.episode_length >= 1, f"env.episode_length must be >= 1, got {self.episode_length}")
        _check(0.0 <= self.p_primary <= 1.0, f"env.p_primary must be in [0, 1], got {self.p_primary}")
        _check(0.0 <= self.p_dual <= 1.0, f"env.p_dual must be in [0, 1], got {self.p_dual}")
        _check(self.coal_margin >= 0, f"env.coal_margin must be >= 0, got {self.coal_margin}")
        _check(self.step_size > 0, f"env.step_size must be > 0, got {self.step_size}")
        _check(self.action_noise >= 0, f"env.action_noise must be >= 0, got {self.action_noise}")
        _check(self.action_low < self.action_high, "env.action_low must be below env.action_high")
        _check(self.physics in ("kinematic", "dynamic"), f"env.physics must be 'kinematic' or 'dynamic', got {self.physics!r}")
        _check(1 <= self.n_coal[0] <= self.n_coal[1], f"env.n_coal must be an increasing range >= 1, got {self.n_coal}")
        _check(self.sample_candidates >= 1, "env.sample_candidates must be >= 1")
        _check(len(self.home_pose) == 6, "env.home_pose needs 6 angles")
        self.reward.validate()


def to_dict(cfg: Any) -> dict[str, Any]:
    """Plain-JSON view of a config dataclass (tuples become lists)."""
    return json.loads(json.dumps(dataclasses.asdict(cfg)))
