"""Every number of the pipeline, in one place, with the SPEC's defaults.

Config objects are frozen dataclasses (hashable, so jitted functions can close over them).
``validate()`` turns a bad value into one clear ``ConfigError``; presets live at the bottom.
"""

from __future__ import annotations

import dataclasses
import json
import math
import types
import typing
from dataclasses import dataclass, field
from typing import Any

from mjx_grasp import kinematics

COMPLETION_RULES = ("hold", "count")
SERVO_CYCLE = 0.006  # s: the controller's shortest joint move (3 physics steps of the replay)
EVAL_ACTORS = ("online", "target")
BELT_REACHES = ("intercept", "track")  # how the replay's reach meets an object on a moving belt


class ConfigError(ValueError):
    """A configuration value out of range; the message names the field."""


def _check(cond: bool, msg: str) -> None:
    if not cond:
        raise ConfigError(msg)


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
        _check(self.alpha >= 0, f"reward.alpha must be >= 0, got {self.alpha}")
        _check(len(self.add_thresholds) == len(self.add_values), "reward.add_thresholds and add_values differ in length")
        _check(self.done_radius > 0, f"reward.done_radius must be > 0, got {self.done_radius}")
        _check(self.done_hold_steps >= 1, f"reward.done_hold_steps must be >= 1, got {self.done_hold_steps}")
        _check(self.missed_penalty >= 0, f"reward.missed_penalty must be >= 0, got {self.missed_penalty}")
        _check(self.completion_rule in COMPLETION_RULES,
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
            _check(0.0 <= lo <= hi and math.isfinite(hi),
                   f"env.disturbance.{name} must be a finite range 0 <= low <= high, got {(lo, hi)}")
        _check(0.0 <= self.delay_prob <= 1.0, f"env.disturbance.delay_prob must be in [0, 1], got {self.delay_prob}")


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
        _check(self.episode_length >= 1, f"env.episode_length must be >= 1, got {self.episode_length}")
        _check(0.0 <= self.p_primary <= 1.0, f"env.p_primary must be in [0, 1], got {self.p_primary}")
        _check(0.0 <= self.p_dual <= 1.0, f"env.p_dual must be in [0, 1], got {self.p_dual}")
        _check(self.coal_margin >= 0, f"env.coal_margin must be >= 0, got {self.coal_margin}")
        _check(self.step_size > 0, f"env.step_size must be > 0, got {self.step_size}")
        _check(self.action_low < self.action_high, "env.action_low must be below env.action_high")
        _check(self.physics in ("kinematic", "dynamic"), f"env.physics must be 'kinematic' or 'dynamic', got {self.physics!r}")
        _check(1 <= self.n_coal[0] <= self.n_coal[1], f"env.n_coal must be an increasing range >= 1, got {self.n_coal}")
        _check(self.sample_candidates >= 1, "env.sample_candidates must be >= 1")
        _check(len(self.home_pose) == 6, "env.home_pose needs 6 angles")
        lo, hi = self.belt_speed
        _check(0.0 <= lo <= hi and math.isfinite(hi), f"env.belt_speed must be a finite range 0 <= low <= high, got {(lo, hi)}")
        _check(hi == 0.0 or self.observe_belt,
               "env.belt_speed > 0 needs env.observe_belt: a policy that cannot see the belt cannot anticipate it")
        _check(self.belt_lead_time >= 0, f"env.belt_lead_time must be >= 0, got {self.belt_lead_time}")
        _check(self.min_step_time > 0, f"env.min_step_time must be > 0, got {self.min_step_time}")
        self.reward.validate()
        self.disturbance.validate()


# ----------------------------------------------------------------------------- sequence -----
@dataclass(frozen=True)
class SequenceConfig:
    """The scripted grasp, lift, transfer and place of the classic-MuJoCo replay (SPEC 5)."""

    # A policy step of the reach is a blocking joint move, like the CR5 controller's own MovJ:
    # the set-point follows the env's step (``reach.step_time``: the move from rest to rest at
    # the CR5's speed and acceleration limits, at least a servo cycle), then physics runs (2 ms
    # steps) until every arm joint is within ``settle_tolerance`` of it, for at most
    # ``max_substeps`` physics steps in all. Why these values: docs/replay_physics.md, "Settling".
    max_substeps: int = 200  # a policy step gives up settling after this many physics steps
    settle_tolerance: float = 5e-4  # rad: well inside the 1 cm hold radius at full stretch
    # The scripted phases: each segment follows a trapezoidal velocity profile at the CR5's limits
    # (pi rad/s on every joint) and starts and ends at rest (docs/replay_physics.md, "Cycle time").
    script_joint_speed: float = kinematics.MAX_JOINT_SPEED  # rad/s (the CR5's pi): no joint moves faster
    script_joint_accel: float = kinematics.MAX_JOINT_ACCEL  # rad/s^2 along the path, up and down
    script_min_step: float = SERVO_CYCLE  # s: the shortest scripted step (2 physics steps let the TCP wander 2 mm)
    finger_speed: float = 0.2  # m/s of each finger (0.07 m stroke in 0.35 s)
    # The gripper opens only as far as the object needs: during the descent the fingers close to
    # this gap (m) off each side of the object's width, and the release opens them to it again
    # (a finger then starts moving at once instead of first travelling the stroke it never used).
    finger_gap: float = 0.02
    carry_speed: float = 1.2  # m/s: the TCPs at most this fast with the object in the fingers
    # Two arms holding one rigid rod form a closed chain: stiff servos would fight over every
    # millimetre of tracking error and squeeze the rod out of the fingers. From the grip to the
    # release of a dual-arm pick the servos run at this fraction of their stiffness.
    shared_carry_stiffness: float = 0.35
    carry_accel: float = 2.5  # m/s^2 along the carried path: what the grip holds (docs/replay_physics.md)
    integral_rate: float = 12.5  # 1/s: the joint controller's integral action (0.5 per 40 ms step)
    interp_steps: int = 100  # N of the paper's Eq. 27-41 (lift, transfer, place)
    align_steps: int = 25  # joint-space move from the reached pose to the grasp yaw
    descend_steps: int = 50  # straight down from the pre-grasp point to the grasp height
    grip_timeout: float = 2.0  # s: close until both fingers hold, at most this long
    grip_settle_time: float = 0.2  # s both fingers must keep contact before lifting
    open_steps: int = 25  # opening the fingers at the placement
    retreat_steps: int = 50  # straight up after the release
    settle_steps: int = 50  # after retreating: the object must come to rest
    lift_height: float = 0.30  # m above the grasp: the object clears the platform top by ~8 cm
    # A carry planned at the grip whose sweep touches something at lift_height is tried this
    # high too (a long object gripped low over an upper arm as the two arms cross)
    high_lift_height: float = 0.40
    retreat_height: float = 0.12  # m the gripper rises after the release
    fingertip_clearance: float = 0.005  # m: fingertips above the belt at the grasp
    palm_clearance: float = 0.012  # m: object top below the palm at the grasp
    pregrasp_clearance: float = 0.08  # m: fingertips above the object at the pre-grasp point (the policy never sees the object)
    place_clearance: float = 0.008  # m: release this far above the table
    rod_end_margin: float = 0.06  # m: dual grasp points at least this far in from the ends
    rod_separations: tuple[float, ...] = (0.7, 0.6, 0.5, 0.4)  # m: grasp separations tried, widest first
    fence_margin: float = 0.03  # m: the virtual fence's least distance between the two arms' links
    # Dropped = the fingers lost the object for ``lost_contact_time`` seconds, or it moved
    # ``drop_distance`` in the gripper frame; smaller shifts are slip (reported as max_slip_mm).
    lost_contact_time: float = 0.2  # s
    drop_distance: float = 0.05  # m
    rest_speed: float = 0.02  # m/s: the object is at rest below this speed
    plan_tries: int = 50  # object poses drawn before a task is declared infeasible
    # On a moving belt the align, descend and grip after the reach take about this long
    # (measured: docs/conveyor.md); the object starts that much further upstream than the
    # reach's lead, so it is gripped about at its drawn pose, the one planned and swept.
    approach_lead_time: float = 1.4  # s
    # Two arms' reach takes longer than the env's belt_lead_time (both must hold 50 steps; rods
    # at 0.1 m/s, seed 2027: 3.8-4.4 s against one arm's 2.5-3 s): a two-arm task starts this
    # much reach further upstream, and is gripped about at its drawn pose too.
    dual_reach_time: float = 4.0  # s
    # How the reach meets an object on a moving belt: "intercept" sends the arms to where its
    # pre-grasp points will be when the approach starts (a still target, the belt's lead ahead)
    # and has them wait there; "track" chases the moving points under conveyor tracking from
    # the start (docs/conveyor.md, "Intercept"). Either way tracking takes over if the object
    # arrives before the arms hold.
    belt_reach: str = "intercept"
    # s a grip on a moving belt may ride on with the object while no clear carry exists from it
    carry_search_time: float = 2.0

    def validate(self) -> None:
        _check(self.belt_reach in BELT_REACHES,
               f"sequence.belt_reach must be one of {BELT_REACHES}, got {self.belt_reach!r}")
        for name in ("interp_steps", "align_steps", "descend_steps",
                     "open_steps", "retreat_steps", "settle_steps", "plan_tries"):
            _check(getattr(self, name) >= 1, f"sequence.{name} must be >= 1, got {getattr(self, name)}")
        for name in ("script_joint_speed", "script_joint_accel", "script_min_step", "finger_speed", "grip_timeout",
                     "grip_settle_time", "lost_contact_time", "carry_speed", "finger_gap",
                     "carry_accel", "shared_carry_stiffness"):
            _check(getattr(self, name) > 0, f"sequence.{name} must be > 0, got {getattr(self, name)}")
        _check(self.approach_lead_time >= 0, f"sequence.approach_lead_time must be >= 0, got {self.approach_lead_time}")
        _check(self.dual_reach_time >= 0, f"sequence.dual_reach_time must be >= 0, got {self.dual_reach_time}")
        _check(self.carry_search_time >= 0, f"sequence.carry_search_time must be >= 0, got {self.carry_search_time}")
        _check(self.lift_height > 0, f"sequence.lift_height must be > 0, got {self.lift_height}")
        _check(self.high_lift_height >= self.lift_height,
               f"sequence.high_lift_height ({self.high_lift_height}) must be >= lift_height ({self.lift_height})")
        _check(self.fence_margin >= 0, f"sequence.fence_margin must be >= 0, got {self.fence_margin}")
        _check(len(self.rod_separations) >= 1 and all(s > 0 for s in self.rod_separations),
               "sequence.rod_separations needs positive values")


# ------------------------------------------------------------------------ conveyor cell -----
@dataclass(frozen=True)
class CameraConfig:
    """The cell's overhead camera (the paper's section 5.2: top centre of the cell, looking
    straight down). The image's width runs along the belt (y), its height across it (x)."""

    pos: tuple[float, float, float] = (0.65, 0.0, 1.8)  # m: above the belt's centre line, 2 m over its top
    fovy: float = 23.0  # deg across the belt: x from 0.24 to 1.06 m at the belt top
    width: int = 640  # pixels along the belt: y within +-1.32 m, about 4 mm a pixel
    height: int = 200
    fps: float = 5.0  # frames per simulated second
    depth_noise: float = 0.002  # m: sigma of each depth pixel's error (an industrial depth camera at 2 m)
    min_pixels: int = 40  # an object with fewer pixels in a frame is not seen in it

    def validate(self) -> None:
        _check(0 < self.fovy < 120, f"camera.fovy must be in (0, 120) degrees, got {self.fovy}")
        _check(self.width >= 16 and self.height >= 16, f"camera size must be >= 16 x 16, got {self.width} x {self.height}")
        _check(self.fps > 0, f"camera.fps must be > 0, got {self.fps}")
        _check(self.depth_noise >= 0, f"camera.depth_noise must be >= 0, got {self.depth_noise}")
        _check(self.min_pixels >= 3, f"camera.min_pixels must be >= 3, got {self.min_pixels}")


@dataclass(frozen=True)
class CellConfig:
    """Conveyor operation (the paper's section 5.2): a stream of foreign objects among coal on
    the running belt, the overhead camera, the two-arm dispatcher."""

    belt_speed: float = 0.1  # m/s
    rate: float = 4.0  # foreign objects per minute, arriving at random (a Poisson stream)
    minutes: float = 10.0  # simulated minutes of arrivals; the run then lets the last one pass
    mix: tuple[tuple[str, float], ...] = (("gangue", 1.0), ("wood", 1.0), ("long_wood", 1.0), ("rod", 1.0))
    feed_y: float = -1.2  # m: where objects come onto the belt, in the camera's view, upstream of the arms
    exit_y: float = 1.2  # m: an object past here has left the cell
    coal_per_metre: float = 3.0  # lumps per metre of belt
    coal_clearance: float = 0.1  # m: coal lies at least this far from a foreign object's footprint
    fence_wait: float = 3.0  # s an arm waits for the virtual fence before its pick is given up
    # the dispatcher's estimates (s), from the replay's measured cycles (docs/conveyor.md)
    # s an arm is taken by a pick, from its start until it is home again (the cell, 0.1 m/s,
    # 4 a minute, seed 6262, session 14: blocks median 9.9 s, 90 % within 12.5 s; rods 12.8 s,
    # 13.5 s, since their way home leaves the carry's path as soon as it can)
    block_busy: float = 11.0
    rod_busy: float = 13.0
    reach_lead: float = 4.0  # s from a block's pick start to its grip (replay: reach 2.8, approach 0.95)
    # s from a rod's pick start to its grip: both arms' reach and hold, then the align, descent
    # and grip (replay, 0.1 m/s, seed 2027: 4.0 + 1.4 s); a rod's window is the band of belt where
    # its whole sequence exists, so the grip must fall in it
    rod_reach_lead: float = 5.5
    camera: CameraConfig = CameraConfig()

    def validate(self) -> None:
        from mjx_grasp.objects import FOREIGN_KINDS

        _check(self.belt_speed > 0, f"cell.belt_speed must be > 0 m/s, got {self.belt_speed}")
        _check(self.rate > 0, f"cell.rate must be > 0 objects per minute, got {self.rate}")
        _check(self.minutes > 0, f"cell.minutes must be > 0, got {self.minutes}")
        _check(len(self.mix) > 0, "cell.mix must name at least one kind")
        kinds = [k for k, _ in self.mix]
        _check(len(set(kinds)) == len(kinds), f"cell.mix names a kind twice: {kinds}")
        for kind, weight in self.mix:
            _check(kind in FOREIGN_KINDS, f"cell.mix: unknown kind {kind!r}; choose from {FOREIGN_KINDS}")
            _check(weight >= 0, f"cell.mix: the weight of {kind} must be >= 0, got {weight}")
        _check(sum(w for _, w in self.mix) > 0, "cell.mix: the weights must not all be 0")
        _check(self.feed_y < self.exit_y, f"cell.feed_y ({self.feed_y}) must lie upstream of cell.exit_y ({self.exit_y})")
        _check(self.coal_per_metre >= 0, f"cell.coal_per_metre must be >= 0, got {self.coal_per_metre}")
        for name in ("coal_clearance", "fence_wait", "block_busy", "rod_busy", "reach_lead", "rod_reach_lead"):
            _check(getattr(self, name) >= 0, f"cell.{name} must be >= 0, got {getattr(self, name)}")
        self.camera.validate()


# -------------------------------------------------------------------------------- agent -----
@dataclass(frozen=True)
class AgentConfig:
    """MATD3 / MADDPG (SPEC 4, the paper's Tables 1-2)."""

    algo: str = "matd3"  # "matd3" (twin critics, smoothing, delay) or "maddpg"
    actor_hidden: tuple[int, ...] = (256, 128, 64)  # ReLU layers; 22 in, 6 tanh out
    critic_hidden: tuple[int, ...] = (256, 128, 64)  # ReLU layers; global state + both actions in, Q out
    actor_lr: float = 5e-4  # Adam
    critic_lr: float = 5e-4  # Adam
    gamma: float = 0.99  # discount
    tau: float = 0.0005  # soft target update per actor update
    policy_noise: float = 0.2  # target policy smoothing sigma (MATD3)
    noise_clip: float = 0.5  # ... clipped at this
    policy_delay: int = 2  # critic updates per actor and target update (MATD3)
    batch_size: int = 256  # transitions per update (the total over devices)
    per: bool = True  # prioritized replay (sum tree) instead of uniform
    per_alpha: float = 0.4  # priority exponent
    per_beta: tuple[float, float] = (0.4, 1.0)  # importance-weight exponent, start and end
    per_beta_frames: float = 1e5  # sampled frames over which beta reaches its final value
    per_eps: float = 1e-6  # added to |TD error| before the exponent
    priority_combine: str = "mean"  # how both agents' TD errors make one priority: mean | max

    def validate(self) -> None:
        _check(self.algo in ("matd3", "maddpg"), f"agent.algo must be 'matd3' or 'maddpg', got {self.algo!r}")
        _check(0 < self.gamma < 1, f"agent.gamma must be in (0, 1), got {self.gamma}")
        _check(0 < self.tau <= 1, f"agent.tau must be in (0, 1], got {self.tau}")
        _check(self.actor_lr > 0 and self.critic_lr > 0, "agent learning rates must be > 0")
        _check(self.batch_size >= 1, f"agent.batch_size must be >= 1, got {self.batch_size}")
        _check(self.policy_delay >= 1, f"agent.policy_delay must be >= 1, got {self.policy_delay}")
        _check(self.priority_combine in ("mean", "max"),
               f"agent.priority_combine must be mean or max, got {self.priority_combine!r}")
        _check(self.per_alpha >= 0 and self.per_eps > 0, "agent.per_alpha must be >= 0 and per_eps > 0")


# -------------------------------------------------------------------------------- train -----
@dataclass(frozen=True)
class TrainConfig:
    """The training schedule. One iteration = num_envs x steps_per_iter env steps, then
    updates_per_iter gradient updates, all in one jitted call."""

    total_env_steps: int = 1_500_000  # the run's length, over all envs
    num_envs: int = 32  # environments stepped together (the total over devices)
    steps_per_iter: int = 8  # env steps per environment per iteration
    updates_per_iter: int = 16  # gradient updates per iteration (the update-to-data ratio)
    replay_capacity: int = 20_000  # transitions (the total over devices)
    warmup_env_steps: int = 5_000  # uniform random actions first, no updates
    explore_noise: tuple[float, float] = (0.5, 0.2)  # exploration sigma, linear decay over the schedule
    step_size_schedule: tuple[float, float] = (0.2, 0.1)  # rad per unit action, before and after the switch
    step_size_switch: float = 0.5  # fraction of the schedule (the paper: episode 300 of 600)
    # The env steps over which the exploration noise decays and in which the step-size switch
    # lies (its fractions); the run's end if sooner, or if 0. Beyond it, training goes on at the
    # final values.
    schedule_env_steps: int = 0
    disturbance_start: float = 0.0  # fraction of training after which episodes draw env.disturbance
    # The moving belt's curriculum: between these fractions of training the top of the belt
    # speeds that new episodes draw rises linearly from env.belt_speed's low end to its high
    # end (before: the low end only). (0, 0): the whole range from the start.
    belt_ramp: tuple[float, float] = (0.0, 0.0)
    eval_every_env_steps: int = 50_000  # training-time evaluation interval
    eval_episodes: int = 50  # per mode
    eval_noise: float = 0.01  # action noise of the training-time evaluation
    eval_seed: int = 12345  # the training-time evaluation's fixed episodes (picks the best policy)
    # The best policy is the evaluation with the highest success at eval_noise; among those that
    # succeed in every episode (success no longer ranks them, and it saturates long before a
    # policy stops improving), the highest success under this harder action noise on the same
    # episodes (a second evaluation, columns select_*); among equals, the latest. 0: no second
    # evaluation, and the first of the best is kept (the rule before this one).
    select_noise: float = 0.05
    # The actor that the evaluation tests and the best policy keeps: "online" (the paper's), or
    # "target", its Polyak average (agent.tau) over the recent actor updates, which swings less
    # from one evaluation to the next (docs/measurements.md).
    eval_actor: str = "online"
    checkpoint_every_iters: int = 200  # iterations between checkpoints
    seed: int = 0  # the run's random seed
    # Data-parallel devices (Trainer): num_envs, replay_capacity and batch_size are totals,
    # split evenly across them. 1 = the plain single-device path.
    num_devices: int = 1
    env: EnvConfig = field(default_factory=EnvConfig)  # the reaching MDP
    agent: AgentConfig = field(default_factory=AgentConfig)  # the learner

    def validate(self) -> None:
        _check(self.total_env_steps >= 1, "train.total_env_steps must be >= 1")
        _check(self.total_env_steps + self.num_envs * self.steps_per_iter < 2**31,
               f"train.total_env_steps ({self.total_env_steps}) must stay below 2^31 (the env-step counter is int32)")
        for name in ("seed", "eval_seed"):
            _check(0 <= getattr(self, name) < 2**31, f"train.{name} must be in [0, 2^31), got {getattr(self, name)}")
        _check(self.num_envs >= 1 and self.steps_per_iter >= 1, "train.num_envs and steps_per_iter must be >= 1")
        _check(self.updates_per_iter >= 0, "train.updates_per_iter must be >= 0")
        _check(self.replay_capacity >= self.num_envs * self.steps_per_iter,
               f"train.replay_capacity ({self.replay_capacity}) must hold one iteration's "
               f"{self.num_envs * self.steps_per_iter} transitions")
        _check(0 <= self.step_size_switch <= 1, "train.step_size_switch must be in [0, 1]")
        _check(self.schedule_env_steps >= 0, f"train.schedule_env_steps must be >= 0, got {self.schedule_env_steps}")
        _check(0 <= self.disturbance_start <= 1, "train.disturbance_start must be in [0, 1]")
        _check(0 <= self.belt_ramp[0] <= self.belt_ramp[1] <= 1,
               f"train.belt_ramp must be fractions 0 <= start <= end <= 1, got {self.belt_ramp}")
        _check(self.eval_episodes >= 1, "train.eval_episodes must be >= 1")
        _check(0.0 <= self.select_noise <= 1.0, f"train.select_noise must be in [0, 1], got {self.select_noise}")
        _check(self.eval_every_env_steps >= 1, "train.eval_every_env_steps must be >= 1")
        _check(self.eval_actor in EVAL_ACTORS, f"train.eval_actor must be one of {EVAL_ACTORS}, got {self.eval_actor!r}")
        _check(self.num_devices >= 1, f"train.num_devices must be >= 1, got {self.num_devices}")
        for name in ("num_envs", "replay_capacity"):
            _check(getattr(self, name) % self.num_devices == 0,
                   f"train.{name} ({getattr(self, name)}) must split evenly over {self.num_devices} devices")
        _check(self.agent.batch_size % self.num_devices == 0,
               f"agent.batch_size ({self.agent.batch_size}) must split evenly over {self.num_devices} devices")
        self.env.validate()
        self.agent.validate()

    @property
    def env_steps_per_iter(self) -> int:
        return self.num_envs * self.steps_per_iter

    @property
    def schedule_steps(self) -> int:
        """The env steps of the exploration and step-size schedules (``schedule_env_steps``)."""
        return min(self.schedule_env_steps or self.total_env_steps, self.total_env_steps)

    @property
    def iterations(self) -> int:
        return -(-self.total_env_steps // self.env_steps_per_iter)


# Domain randomisation for ``train.py --disturbance``: each training episode draws its action
# noise, camera jitter and latency from these ranges (measured not to pay yet: docs/robustness.md).
TRAINING_DISTURBANCE = DisturbanceConfig(action_noise=(0.0, 0.1), target_noise=(0.0, 0.005), delay_prob=0.2)


PRESETS = ("cpu", "conveyor", "paper", "smoke")
CONVEYOR_MAX_SPEED = 0.2  # m/s: the conveyor preset's fastest belt
# The conveyor preset learns the stopped belt's reach first, then ever faster belts (a belt
# drawn from the whole range from the start never learns to hold: docs/conveyor.md).
CONVEYOR_ENV_STEPS = 800_000
CONVEYOR_RAMP = (0.25, 0.6)  # fractions of training over which the top belt speed rises to the max


def preset(name: str) -> TrainConfig:
    """The named schedules (docs/measurements.md, "Presets", says how they were chosen).

    cpu: the default, the fastest route to a good policy on a laptop CPU: data is cheap and
    updates are dear, so 32 envs x 8 steps feed 8 updates per iteration; a 2e5 replay; faster
    targets (tau 2e-3) and learning rates (1e-3), less exploration noise, the finer step size
    from 40 k env steps on, the schedules over 400 k env steps and 200 k more at their final
    values (where the policy keeps gaining under noise), the Polyak-averaged actor as the
    tested and kept policy, evaluated every 12,800 env steps (about 3 s), and more single-arm
    tasks in the training mix (p_dual 0.3: a lone arm's targets are the harder ones and the
    last to pass the bar).
    conveyor: the session-6 cpu schedule (16 updates per iteration, tau 5e-3, p_dual 0.5, the
    schedules over the whole run: its policy was found and measured on it) on a moving belt:
    each episode's belt runs at a speed drawn from [0, top], the top rising from 0 to
    CONVEYOR_MAX_SPEED over CONVEYOR_RAMP of a longer run; the policy sees the target's
    velocity; a target carried out of reach ends that arm's task, unpaid (docs/conveyor.md says
    why, and how the top speed was found).
    paper: Table 2's schedule, one environment, 600 episodes of 256 steps, one update per step.
    smoke: about a minute, for tests and CI: small networks and an easier hold (5 steps within
    5 cm); the task, reward terms and algorithm are otherwise the real ones."""
    if name == "cpu":
        return TrainConfig(total_env_steps=600_000, schedule_env_steps=400_000, updates_per_iter=8,
                           replay_capacity=200_000, explore_noise=(0.3, 0.1), step_size_switch=0.1,
                           eval_every_env_steps=12_800, eval_actor="target", env=EnvConfig(p_dual=0.3),
                           agent=AgentConfig(tau=0.002, actor_lr=1e-3, critic_lr=1e-3))
    if name == "conveyor":
        cpu = preset("cpu")
        moving = dataclasses.replace(cpu.env, belt_speed=(0.0, CONVEYOR_MAX_SPEED), observe_belt=True, p_dual=0.5)
        return dataclasses.replace(cpu, env=moving, total_env_steps=CONVEYOR_ENV_STEPS, belt_ramp=CONVEYOR_RAMP,
                                   schedule_env_steps=0, updates_per_iter=16,
                                   agent=dataclasses.replace(cpu.agent, tau=0.005))
    if name == "paper":
        return TrainConfig(total_env_steps=600 * 256, num_envs=1, steps_per_iter=256, updates_per_iter=256,
                           warmup_env_steps=256, eval_every_env_steps=5_000, checkpoint_every_iters=20)
    if name == "smoke":
        easy = RewardConfig(done_radius=0.05, done_hold_steps=5)
        return TrainConfig(total_env_steps=65_536, num_envs=32, steps_per_iter=8, updates_per_iter=16,
                           replay_capacity=65_536, warmup_env_steps=2_048, eval_every_env_steps=16_384,
                           eval_episodes=16, checkpoint_every_iters=64, step_size_switch=0.3,
                           env=EnvConfig(reward=easy),
                           agent=AgentConfig(batch_size=128, actor_hidden=(64, 64), critic_hidden=(64, 64)))
    raise ConfigError(f"unknown preset {name!r}; choose one of {PRESETS}")


def with_variant(cfg: TrainConfig, algo: str | None = None, per: bool | None = None, guidance: bool | None = None,
                 seed: int | None = None, total_env_steps: int | None = None,
                 disturbance: bool | None = None) -> TrainConfig:
    """``cfg`` with the flags that tell the paper's variants apart (None keeps a value), validated:
    the one place train.py's flags and the experiment suites' variants are applied."""
    agent = dataclasses.replace(cfg.agent, **{k: v for k, v in (("algo", algo), ("per", per)) if v is not None})
    reward = cfg.env.reward if guidance is None else dataclasses.replace(cfg.env.reward, use_guidance=guidance)
    top = {k: v for k, v in (("seed", seed), ("total_env_steps", total_env_steps)) if v is not None}
    env = dataclasses.replace(cfg.env, reward=reward)
    if disturbance is not None:  # True: the training ranges; False: exact actuators and targets
        env = dataclasses.replace(env, disturbance=TRAINING_DISTURBANCE if disturbance else DisturbanceConfig())
    out = dataclasses.replace(cfg, agent=agent, env=env, **top)
    out.validate()
    return out


# -------------------------------------------------------------------- (de)serialisation ----
def to_dict(cfg: Any) -> dict[str, Any]:
    """Plain-JSON view of a config dataclass (tuples become lists)."""
    return json.loads(json.dumps(dataclasses.asdict(cfg)))


def to_json(cfg: Any) -> str:
    """The config as JSON: what run directories store and run names hash."""
    return json.dumps(dataclasses.asdict(cfg), indent=2)


def _coerce(value: Any, tp: Any, where: str) -> Any:
    """``value`` read from JSON as type ``tp``; a ConfigError naming ``where`` otherwise."""
    if dataclasses.is_dataclass(tp):
        return from_dict(tp, value, where)
    origin, args = typing.get_origin(tp), typing.get_args(tp)
    if origin is tuple:
        if not isinstance(value, (list, tuple)):
            raise ConfigError(f"{where} must be a list, got {value!r}")
        if len(args) == 2 and args[1] is Ellipsis:
            return tuple(_coerce(v, args[0], f"{where}[{i}]") for i, v in enumerate(value))
        if len(value) != len(args):
            raise ConfigError(f"{where} must have {len(args)} entries, got {len(value)}")
        return tuple(_coerce(v, t, f"{where}[{i}]") for i, (v, t) in enumerate(zip(value, args)))
    if origin in (typing.Union, types.UnionType):
        raise ConfigError(f"{where}: union types are not supported in configs")
    ok = {bool: lambda v: isinstance(v, bool), int: lambda v: isinstance(v, int) and not isinstance(v, bool),
          float: lambda v: isinstance(v, (int, float)) and not isinstance(v, bool), str: lambda v: isinstance(v, str)}
    if tp not in ok:
        raise ConfigError(f"{where}: unsupported field type {tp}")
    if not ok[tp](value):
        raise ConfigError(f"{where} must be {tp.__name__}, got {value!r}")
    return float(value) if tp is float else value


def from_dict(cls: type, data: Any, where: str = "config") -> Any:
    """The config ``cls`` from a plain dict, strictly: every field present, no unknown key,
    every value of its type. The caller validates ranges (``validate()``)."""
    if not isinstance(data, dict):
        raise ConfigError(f"{where} must be a JSON object, got {type(data).__name__}")
    hints = typing.get_type_hints(cls)
    names = [f.name for f in dataclasses.fields(cls)]
    unknown = sorted(set(data) - set(names))
    if unknown:
        raise ConfigError(f"{where}: unknown field {unknown[0]!r}")
    missing = [n for n in names if n not in data]
    if missing:
        raise ConfigError(f"{where}: field {missing[0]!r} is missing")
    return cls(**{n: _coerce(data[n], hints[n], f"{where}.{n}") for n in names})


def from_json(cls: type, text: str, where: str = "config", upgrade: Any = None) -> Any:
    """``from_dict`` of a JSON text, after ``upgrade(data)`` if given (``migrate``); invalid
    JSON is a ConfigError too."""
    try:
        data = json.loads(text)
    except json.JSONDecodeError as e:
        raise ConfigError(f"{where} is not valid JSON ({e})") from None
    return from_dict(cls, data if upgrade is None else upgrade(data), where)


def migrate(data: dict[str, Any]) -> dict[str, Any]:
    """A TrainConfig dict written by an earlier mjx-grasp (a policy file's training_config),
    in today's fields: fields added since then get the value that reproduces the old behaviour,
    renamed ones move. Policy files and run directories (resume) are read through it."""
    d = json.loads(json.dumps(data))
    if isinstance(d, dict):
        d.setdefault("disturbance_start", 0.0)
        d.setdefault("eval_actor", "online")
        d.setdefault("belt_ramp", [0.0, 0.0])
        d.setdefault("select_noise", 0.0)  # before the tie-break: the first of the best evaluations
        d.setdefault("schedule_env_steps", 0)  # before it: the schedules spanned the whole run
    env = d.get("env", {}) if isinstance(d, dict) else {}
    if isinstance(env, dict):
        if "action_noise" in env and "disturbance" not in env:  # 0.1.0: one fixed action-noise level
            sigma = env.pop("action_noise")
            env["disturbance"] = {"action_noise": [sigma, sigma], "target_noise": [0.0, 0.0],
                                  "target_bias": [0.0, 0.0], "delay_prob": 0.0}
        env.setdefault("belt_speed", [0.0, 0.0])  # before the moving belt: a stopped one
        env.setdefault("observe_belt", False)
        env.setdefault("min_step_time", SERVO_CYCLE)
        env.setdefault("belt_lead_time", 1.0)
        env.setdefault("belt_tracking", False)  # before conveyor tracking: the policy chased the target
        env.setdefault("estimator", {"filter_camera": False, "predict_latency": False})  # raw sensors
        reward = env.get("reward", {})
        if isinstance(reward, dict):
            reward.setdefault("completion_rule", "hold")
            reward.setdefault("missed_penalty", 0.0)
    return d
