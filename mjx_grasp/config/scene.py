"""The reaching MDP's numbers: cell geometry, reward, disturbances, the state estimator and
the environment (SPEC 1-3)."""

from __future__ import annotations

import math
from dataclasses import dataclass, field

from mjx_grasp import kinematics
from mjx_grasp.config.base import COMPLETION_RULES, SERVO_CYCLE, check


# --------------------------------------------------------------------------------- scene ----
@dataclass(frozen=True)
class SceneConfig:
    """Geometry of the conveyor cell (SPEC 1), world frame, metres."""

    arm_bases: tuple[tuple[float, float, float], ...] = ((0.0, -0.5, 0.0), (0.0, 0.5, 0.0))  # arm 1, arm 2
    platform_half: tuple[float, float, float] = (0.25, 0.75, 0.25)  # x, y, z half sizes; top at z=0
    belt_x: tuple[float, float] = (0.4, 0.9)  # belt extent across (x), from the arms' base axes
    belt_y: tuple[float, float] = (-0.75, 0.75)  # belt extent along its length (y)
    # Belt top height: the one that makes most of each arm's belt area reachable with the tool
    # down over the target-height band (``scene.reachable_fraction``).
    belt_top: float = -0.22
    belt_thickness: float = 0.05  # slab under the belt top
    placement_x: tuple[float, float] = (-0.9, -0.4)  # placement area behind the arms, the belt's mirror
    placement_rim_height: float = 0.03  # low rim around the placement table
    max_reach: float = kinematics.MAX_REACH  # workspace bound of target sampling, from the base origin
    # Coal-lump slots of the reaching scene: (radius, half length) of capsules lying on the belt,
    # moved and turned per episode; an episode uses a random subset of them.
    coal_sizes: tuple[tuple[float, float], ...] = ((0.03, 0.03), (0.04, 0.05), (0.05, 0.04), (0.06, 0.06))
    coal_parking_z: float = -2.0  # inactive lumps wait here, far from every arm


# ------------------------------------------------------------------------------- reward -----
@dataclass(frozen=True)
class RewardConfig:
    """Multi-factor reward (SPEC 3, Eq. 14-19); each term can be switched off."""

    use_distance: bool = True  # -alpha * d and the R_add staircase
    use_collision: bool = True  # -collision_penalty on any contact of the arm
    use_guidance: bool = True  # the "L" of the ablation's names
    use_done: bool = True  # +done_bonus once the target is held
    alpha: float = 1.0  # weight of the distance d = |target - TCP| (m)
    add_thresholds: tuple[float, ...] = (0.2, 0.1, 0.01)  # m: R_add pays each threshold the TCP is inside
    add_values: tuple[float, ...] = (0.1, 0.2, 0.3)  # R_add per threshold (they accumulate)
    collision_penalty: float = 1.0  # per step with a contact
    guidance_closer: float = 0.05  # the distance shrank this step
    guidance_farther: float = -0.1  # the distance grew this step
    done_bonus: float = 10.0  # the step the hold completes
    # the step a target leaves its arm's reachable area (moving belt); 0 leaves the term out,
    # as on the stopped belt, where no target moves
    missed_penalty: float = 0.0
    done_radius: float = 0.01  # m: the TCP holds while strictly inside it
    done_hold_steps: int = 50  # steps inside the radius that complete the task (see completion_rule)
    # "hold": done_hold_steps consecutive steps inside (the paper's text, the default);
    # "count": done_hold_steps steps inside in the episode, not necessarily in a row (its Eq. 19)
    completion_rule: str = "hold"

    def validate(self) -> None:
        check(self.alpha >= 0, f"reward.alpha must be >= 0, got {self.alpha}")
        check(len(self.add_thresholds) == len(self.add_values), "reward.add_thresholds and add_values differ in length")
        check(self.done_radius > 0, f"reward.done_radius must be > 0, got {self.done_radius}")
        check(self.done_hold_steps >= 1, f"reward.done_hold_steps must be >= 1, got {self.done_hold_steps}")
        check(self.missed_penalty >= 0, f"reward.missed_penalty must be >= 0, got {self.missed_penalty}")
        check(self.completion_rule in COMPLETION_RULES,
               f"reward.completion_rule must be one of {COMPLETION_RULES}, got {self.completion_rule!r}")


# ---------------------------------------------------------------------------- disturbance ----
@dataclass(frozen=True)
class DisturbanceConfig:
    """Errors of a real cell, beyond the paper's action noise (its Sec. 5.2): each episode draws
    its levels uniformly from these ranges, so (x, x) fixes a level and (0, 0) turns it off."""

    action_noise: tuple[float, float] = (0.0, 0.0)  # sigma of Gaussian noise on the normalised executed action
    target_noise: tuple[float, float] = (0.0, 0.0)  # m: sigma of each observation's target error (camera jitter)
    target_bias: tuple[float, float] = (0.0, 0.0)  # m: sigma of an episode's fixed target offset (calibration)
    delay_prob: float = 0.0  # probability that an episode executes each action one step late (latency)

    def validate(self) -> None:
        for name in ("action_noise", "target_noise", "target_bias"):
            lo, hi = getattr(self, name)
            check(0.0 <= lo <= hi and math.isfinite(hi),
                   f"env.disturbance.{name} must be a finite range 0 <= low <= high, got {(lo, hi)}")
        check(0.0 <= self.delay_prob <= 1.0, f"env.disturbance.delay_prob must be in [0, 1], got {self.delay_prob}")


@dataclass(frozen=True)
class EstimatorConfig:
    """What the controller makes of its sensors before the policy sees them
    (``mjx_grasp.estimator``); each part changes nothing without the disturbance it answers."""

    filter_camera: bool = True  # average each target's camera frames since its task began (belt frame)
    predict_latency: bool = True  # in a delayed episode, show the arm where the pending action leaves it

    def needed(self, disturbance: DisturbanceConfig) -> EstimatorConfig:
        """The parts that can change an observation of episodes drawn from ``disturbance`` (the
        others are exact identities there): training leaves the rest out of its jitted step."""
        return EstimatorConfig(filter_camera=self.filter_camera and disturbance.target_noise[1] > 0,
                               predict_latency=self.predict_latency and disturbance.delay_prob > 0)


# ---------------------------------------------------------------------------------- env -----
@dataclass(frozen=True)
class EnvConfig:
    """The reaching MDP (SPEC 3)."""

    episode_length: int = 256  # steps; reaching it truncates (not a terminal state)
    coal_margin: float = 0.03  # m: targets avoid every coal box grown by this (Eq. 1)
    p_primary: float = 0.7  # probability of a target in the arm's primary region
    primary_radius: float = 0.65  # m: the primary region lies this close to the arm's base (horizontally)
    target_height: tuple[float, float] = (0.08, 0.20)  # m: pre-grasp height above the belt top
    n_coal: tuple[int, int] = (2, 4)  # lumps per episode, inclusive range
    sample_candidates: int = 64  # rejection-sampling draws per target (vectorised)
    p_dual: float = 0.5  # probability of a dual-arm (rod) task; single tasks pick either arm
    rod_grasp_separation: tuple[float, float] = (0.35, 0.7)  # m between a rod's two grasp points
    rod_max_angle: float = 0.35  # rad: a rod lies at most this far from the belt direction (y)
    action_low: float = -1.0  # actions are clipped to [action_low, action_high] (Eq. 5-6)
    action_high: float = 1.0
    step_size: float = 0.2  # rad per unit action per step; the trainer schedules it
    home_pose: tuple[float, ...] = (0.0, -0.6, -1.6, 0.0, 0.0, 0.0)  # r3, r4 from the constraint
    physics: str = "kinematic"  # "kinematic" (set the joints; the default) or "dynamic" (servos)
    # The moving belt (off by default: the paper's stopped belt). Each episode's belt runs at a
    # speed drawn uniformly from ``belt_speed`` (m/s, along +y); targets and coal ride it, moving
    # belt speed x the step's duration, the time the CR5 needs for the step's joint move from
    # rest to rest at its speed and acceleration limits, at least ``min_step_time``
    # (``reach.step_time``). A target that leaves its arm's
    # reachable area ends that arm's task as a miss. ``observe_belt`` appends the target's
    # velocity (3 floats, m/s) to the observation, so the policy can anticipate.
    belt_speed: tuple[float, float] = (0.0, 0.0)
    observe_belt: bool = False
    # The controller's conveyor tracking (``reach.track_belt``): every arm with a target rides
    # the belt, its TCP moved with it each step, so the policy's moves act relative to the belt.
    # False: the arm moves only as commanded and the policy must chase the target itself.
    belt_tracking: bool = True
    # A moving belt's task starts this long upstream of its drawn pose, about the time the arms
    # take to reach and hold, so they meet the object near it; never further up than where the
    # object enters its arms' reach (``reach.upstream_shift``).
    belt_lead_time: float = 3.0  # s
    min_step_time: float = SERVO_CYCLE  # s: the shortest env step (a servo cycle)
    dynamic_substeps: int = 10  # mjx.step calls per env step in the dynamic mode
    reward: RewardConfig = field(default_factory=RewardConfig)  # the reward terms
    disturbance: DisturbanceConfig = field(default_factory=DisturbanceConfig)  # noise and latency, per episode
    estimator: EstimatorConfig = field(default_factory=EstimatorConfig)  # the controller's answer to them

    def validate(self) -> None:
        check(self.episode_length >= 1, f"env.episode_length must be >= 1, got {self.episode_length}")
        check(0.0 <= self.p_primary <= 1.0, f"env.p_primary must be in [0, 1], got {self.p_primary}")
        check(0.0 <= self.p_dual <= 1.0, f"env.p_dual must be in [0, 1], got {self.p_dual}")
        check(self.coal_margin >= 0, f"env.coal_margin must be >= 0, got {self.coal_margin}")
        check(self.step_size > 0, f"env.step_size must be > 0, got {self.step_size}")
        check(self.action_low < self.action_high, "env.action_low must be below env.action_high")
        check(self.physics in ("kinematic", "dynamic"), f"env.physics must be 'kinematic' or 'dynamic', got {self.physics!r}")
        check(1 <= self.n_coal[0] <= self.n_coal[1], f"env.n_coal must be an increasing range >= 1, got {self.n_coal}")
        check(self.sample_candidates >= 1, "env.sample_candidates must be >= 1")
        check(len(self.home_pose) == 6, "env.home_pose needs 6 angles")
        lo, hi = self.belt_speed
        check(0.0 <= lo <= hi and math.isfinite(hi), f"env.belt_speed must be a finite range 0 <= low <= high, got {(lo, hi)}")
        check(hi == 0.0 or self.observe_belt,
               "env.belt_speed > 0 needs env.observe_belt: a policy that cannot see the belt cannot anticipate it")
        check(self.belt_lead_time >= 0, f"env.belt_lead_time must be >= 0, got {self.belt_lead_time}")
        check(self.min_step_time > 0, f"env.min_step_time must be > 0, got {self.min_step_time}")
        self.reward.validate()
        self.disturbance.validate()

