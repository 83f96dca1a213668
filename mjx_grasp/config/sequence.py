"""The scripted grasp, lift, transfer and place of the classic-MuJoCo pick and place (SPEC 5)."""

from __future__ import annotations

from dataclasses import dataclass

from mjx_grasp import kinematics
from mjx_grasp.config.base import BELT_REACHES, SERVO_CYCLE, check


@dataclass(frozen=True)
class SequenceConfig:
    """The scripted grasp, lift, transfer and place of the classic-MuJoCo pick and place (SPEC 5)."""

    # A policy step of the reach is a blocking joint move, like the CR5 controller's own MovJ:
    # the set-point follows the env's step (``reach.step_time``: the move from rest to rest at
    # the CR5's speed and acceleration limits, at least a servo cycle), then physics runs (2 ms
    # steps) until every arm joint is within ``settle_tolerance`` of it, for at most
    # ``max_substeps`` physics steps in all. Why these values: docs/pick_place_physics.md, "Settling".
    max_substeps: int = 200  # a policy step gives up settling after this many physics steps
    settle_tolerance: float = 5e-4  # rad: well inside the 1 cm hold radius at full stretch
    # The scripted phases: each segment follows a trapezoidal velocity profile at the CR5's limits
    # (pi rad/s on every joint) and starts and ends at rest (docs/pick_place_physics.md, "Cycle time").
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
    carry_accel: float = 2.5  # m/s^2 along the carried path: what the grip holds (docs/pick_place_physics.md)
    integral_rate: float = 12.5  # 1/s: the joint controller's integral action (0.5 per 40 ms step)
    # ... its correction is at most ``integral_limit`` rad, and one control step adds at most
    # ``integral_step_max`` of the joint error (more than all of it overshoots after a long settle)
    integral_limit: float = 0.05  # rad
    integral_step_max: float = 0.5  # of the joint error per control step
    interp_steps: int = 100  # N of the paper's Eq. 27-41 (lift, transfer, place)
    align_steps: int = 25  # joint-space move from the reached pose to the grasp yaw
    descend_steps: int = 50  # straight down from the pre-grasp point to the grasp height
    grip_timeout: float = 2.0  # s: close until both fingers hold, at most this long
    grip_close_steps: int = 10  # the grip closes the fingers over this many steps, then holds them closed
    grip_settle_time: float = 0.2  # s both fingers must keep contact before lifting
    open_steps: int = 25  # opening the fingers at the placement
    retreat_steps: int = 50  # straight up after the release
    settle_steps: int = 50  # after retreating: the object must come to rest
    lift_height: float = 0.30  # m above the grasp: the object clears the platform top by ~8 cm
    # A carry planned at the grip whose sweep touches something at lift_height is tried this
    # high too (a long object gripped low over an upper arm as the two arms cross)
    high_lift_height: float = 0.40
    # m along y: where a carry planned at the grip may land, tried in turn until one is feasible
    # and clear (the mirror of where the belt took the object first)
    landing_offsets: tuple[float, ...] = (0.0, -0.1, 0.1, -0.2, 0.2, -0.3, 0.3)
    landing_slack: float = 0.01  # m inside the sweep's margin that a landing moved across the belt keeps
    retreat_height: float = 0.12  # m the gripper rises after the release
    fingertip_clearance: float = 0.005  # m: fingertips above the belt at the grasp
    palm_clearance: float = 0.012  # m: object top below the palm at the grasp
    pregrasp_clearance: float = 0.08  # m: fingertips above the object at the pre-grasp point (the policy never sees the object)
    place_clearance: float = 0.008  # m: release this far above the table
    # m: the planned landing footprint this far inside the placement rim (objects shift a little in the grip)
    placement_plan_margin: float = 0.03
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
    # (measured: docs/moving_belt.md); the object starts that much further upstream than the
    # reach's lead, so it is gripped about at its drawn pose, the one planned and swept.
    approach_lead_time: float = 1.4  # s
    # Two arms' reach takes longer than the env's belt_lead_time (both must hold; docs/moving_belt.md):
    # a two-arm task starts this much reach further upstream, and is gripped about at its drawn pose too.
    dual_reach_time: float = 4.0  # s
    # How the reach meets an object on a moving belt: "intercept" sends the arms to where its
    # pre-grasp points will be when the approach starts (a still target, the belt's lead ahead)
    # and has them wait there; "track" chases the moving points under conveyor tracking from
    # the start (docs/moving_belt.md, "The intercept"). Either way tracking takes over if the object
    # arrives before the arms hold.
    belt_reach: str = "intercept"
    meet_wait_step: float = 0.1  # s: the longest held step while the arms wait at the intercept
    ik_track_step: float = 0.04  # s: a step of the IK reach's tracking on a moving belt (not blocking)
    # s a grip on a moving belt may ride on with the object while no clear carry exists from it
    carry_search_time: float = 2.0
    ride_step: float = 0.2  # s: a gripping arm rides the belt this long between looks for a clear carry

    def validate(self) -> None:
        check(self.belt_reach in BELT_REACHES,
               f"sequence.belt_reach must be one of {BELT_REACHES}, got {self.belt_reach!r}")
        for name in ("interp_steps", "align_steps", "descend_steps", "grip_close_steps",
                     "open_steps", "retreat_steps", "settle_steps", "plan_tries"):
            check(getattr(self, name) >= 1, f"sequence.{name} must be >= 1, got {getattr(self, name)}")
        for name in ("script_joint_speed", "script_joint_accel", "script_min_step", "finger_speed", "grip_timeout",
                     "grip_settle_time", "lost_contact_time", "carry_speed", "finger_gap",
                     "carry_accel", "shared_carry_stiffness", "ride_step", "meet_wait_step", "ik_track_step"):
            check(getattr(self, name) > 0, f"sequence.{name} must be > 0, got {getattr(self, name)}")
        check(self.approach_lead_time >= 0, f"sequence.approach_lead_time must be >= 0, got {self.approach_lead_time}")
        check(self.dual_reach_time >= 0, f"sequence.dual_reach_time must be >= 0, got {self.dual_reach_time}")
        check(self.carry_search_time >= 0, f"sequence.carry_search_time must be >= 0, got {self.carry_search_time}")
        check(self.lift_height > 0, f"sequence.lift_height must be > 0, got {self.lift_height}")
        check(self.high_lift_height >= self.lift_height,
               f"sequence.high_lift_height ({self.high_lift_height}) must be >= lift_height ({self.lift_height})")
        check(self.fence_margin >= 0, f"sequence.fence_margin must be >= 0, got {self.fence_margin}")
        check(len(self.rod_separations) >= 1 and all(s > 0 for s in self.rod_separations),
               "sequence.rod_separations needs positive values")
        for name in ("placement_plan_margin", "landing_slack", "integral_limit"):
            check(getattr(self, name) >= 0, f"sequence.{name} must be >= 0, got {getattr(self, name)}")
        check(0 <= self.integral_step_max <= 1,
               f"sequence.integral_step_max must be in [0, 1], got {self.integral_step_max}")
        check(len(self.landing_offsets) >= 1, "sequence.landing_offsets needs at least one offset")

