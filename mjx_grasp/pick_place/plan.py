"""The scripted part of an episode, planned in full before anything moves.

From the reached pre-grasp pose, every waypoint is solved by the analytic tool-down IK of
``kinematics`` (``trajectory``):

  align     joint-space move from the reached pose to the grasp yaw (fingers across the object)
  descend   straight down to the grasp height
  grip      close until both fingers of every gripping arm hold the object
  lift      TCP height interpolated over N steps, x and y fixed (Eq. 27-33)
  transfer  to above the mirror of the belt position in the placement area (``transfer``;
            where it lands: ``landing``)
  place     lower over N steps, open (release: the fingers a little off the object, not the
            whole stroke), retreat upwards, let the object settle

A plan exists only if every waypoint is reachable inside the joint limits. ``sweep.plan_is_clear``
then sweeps it kinematically with the object attached; ``sampling.sample_pick_place_task``
redraws poses that fail either check.
"""

from __future__ import annotations

import itertools
import math

import numpy as np

from mjx_grasp import kinematics, objects
from mjx_grasp.config import SequenceConfig
from mjx_grasp.pick_place.landing import carry_options, landing_shift
from mjx_grasp.pick_place.script import PHASES, Plan, Script
from mjx_grasp.pick_place.sweep import plan_is_clear
from mjx_grasp.pick_place.task import PickPlaceTask, grip_width
from mjx_grasp.pick_place.trajectory import Unreachable, ik_path, lerp, raised, ramp, step_durations, wrist3_branches
from mjx_grasp.pick_place.transfer import TURNS, add_drop_turn, add_transfer, transfer_turns
from mjx_grasp.pick_place.world import FINGERS_CLOSED, FINGERS_OPEN, PickPlaceWorld

# the conveyor cell imports the planner's vocabulary from here
__all__ = [
    "PHASES", "Plan", "Unreachable",
    "carry_options", "finger_openings", "grasp_wrist3_options", "ik_path", "lerp", "make_carry_plan", "make_plan",
    "plan_is_clear", "release_fingers", "step_durations", "transfer_turns",
]


def grasp_wrist3_options(world: PickPlaceWorld, q: np.ndarray) -> dict[int, np.ndarray] | None:
    """Per gripping arm, the wrist3 angles that close the fingers along the grasp yaw at the
    pre-grasp pose, nearest to ``q``'s (2, 6) wrist3 first; None if a pre-grasp point is out of reach."""
    options = {}
    for a in world.task.arms:
        q_ik, ok = kinematics.ik_near(world.task.pregrasp[a] - world.bases[a], q[a], joints=(0,))
        if not ok:
            return None
        r5 = wrist3_branches(q_ik[0], world.task.finger_yaw)
        options[a] = r5[np.argsort(np.abs(r5 - q[a, 5]))]
    return options


def finger_openings(task: PickPlaceTask, seq: SequenceConfig) -> tuple[float, float]:
    """Finger targets (each finger's travel from the middle) as planned: where they stand
    holding the object (half its width) and how far the release opens them (``seq.finger_gap`` more)."""
    held = min(FINGERS_OPEN, grip_width(task) / 2)
    return held, min(FINGERS_OPEN, held + seq.finger_gap)


def release_fingers(plan: Plan, release: int, arms: tuple[int, ...], standing: np.ndarray,
                    seq: SequenceConfig) -> np.ndarray:
    """The plan's finger targets (K, 2) with the release from step ``release`` on opening
    the gripping ``arms``' fingers from where they stand (``standing``, per arm, measured) by
    ``seq.finger_gap``, at the planned pace, and kept there."""
    fingers = plan.fingers.copy()
    n = int(np.sum(plan.phase == PHASES.index("release")))
    for a, q in zip(arms, standing):
        opened = min(FINGERS_OPEN, float(q) + seq.finger_gap)
        fingers[release: release + n, a] = ramp(float(q), opened, n)
        fingers[release + n:, a] = opened
    return fingers


def make_plan(world: PickPlaceWorld, q_reached: np.ndarray, seq: SequenceConfig,
              footprint: np.ndarray | None = None, turn: str = TURNS[0], carry: bool = True,
              drop: np.ndarray | None = None, turn_descending: bool = False, lift: float | None = None,
              pre_close: bool = False, blend: bool = False) -> Plan | None:
    """The scripted sequence from the reached joint angles (2, 6), or None if infeasible.

    The wrist3 branch is chosen once, at the align move, nearest the reached angle among those
    that keep the whole sequence inside the joint limits. By default the object lands at the
    mirror of its grasp; with ``footprint`` (its points (n, 3) as the controller believes them)
    the landing moves as ``landing_shift`` keeps them inside the placement area. ``turn``: the
    one-arm transfer's way round (``TURNS``). Without ``carry`` the plan ends with the grip
    (on a moving belt, where the carry is planned at the grip: ``make_carry_plan``). ``drop``
    (3,): one arm's TCP point to let the object go from (over a chute) instead of a landing.
    ``turn_descending``: the fingers turn to the grasp yaw on the way down, over its upper
    ``TURN_DESCENDING_SHARE``, instead of by a joint move at the pre-grasp point before it (the
    conveyor cell's faster approach; the pick and place keeps the paper's align then descend).
    ``lift``: the carry's lift height (default ``seq.lift_height``). ``pre_close``: the fingers
    close on the way down to the release's opening about the object (``finger_openings``), so
    the grip closes only that gap. ``blend``: a carry into a bin climbs to its lift height while
    it already swings (``_carry``)."""
    by_arm = grasp_wrist3_options(world, q_reached)
    if by_arm is None:
        return None
    shift = (0.0, 0.0) if footprint is None or drop is not None else landing_shift(world, world.task.grasp, footprint, seq,
                                                                                   across=True)
    options = list(by_arm.values())
    for choice in itertools.product(*options):
        try:
            return _plan_with(world, q_reached, seq, dict(zip(world.task.arms, choice)), shift, turn, carry, drop,
                              turn_descending, lift, pre_close, blend)
        except Unreachable:
            continue
    return None


def _plan_with(world: PickPlaceWorld, q_reached: np.ndarray, seq: SequenceConfig, align_wrist3: dict[int, float],
               shift: tuple[float, float] = (0.0, 0.0), turn: str = TURNS[0], carry: bool = True,
               drop: np.ndarray | None = None, turn_descending: bool = False, lift: float | None = None,
               pre_close: bool = False, blend: bool = False) -> Plan:
    """The plan with the given wrist3 angle per gripping arm at the align move, landing moved
    by ``shift``; raises Unreachable."""
    task = world.task
    script = Script(world, q_reached, seq)
    grasp_yaw = dict.fromkeys(task.arms, task.finger_yaw)
    # fully open on the way down (the object may lie a little otherwise than planned), or with
    # ``pre_close`` closing to the release's opening about it over the descent's upper half
    n = seq.descend_steps
    down_to = finger_openings(task, seq)[1] if pre_close else FINGERS_OPEN
    fingers_down = np.r_[ramp(FINGERS_OPEN, down_to, n // 2), np.full(n - n // 2, down_to)]
    if turn_descending:
        script.add("descend", _turning_descent(script, align_wrist3, n), fingers_down)
    else:
        script.add("align", _align(script, align_wrist3, seq.align_steps), FINGERS_OPEN)
        script.line("descend", task.pregrasp, task.grasp, n, fingers_down, grasp_yaw)
    # the fingers close at finger_speed, then hold closed (shortest steps) until the timeout
    closing = abs(down_to - FINGERS_CLOSED) / seq.finger_speed
    waiting = max(1, math.ceil((seq.grip_timeout - closing) / seq.script_min_step))
    script.hold("grip", seq.grip_close_steps + waiting,
                np.r_[ramp(down_to, FINGERS_CLOSED, seq.grip_close_steps), np.full(waiting, FINGERS_CLOSED)])
    attached_from = script.steps
    attached_until = (_carry(script, task.grasp, grasp_yaw, seq, shift, turn, lift, drop, blend) if carry
                      else attached_from)
    return script.finish(attached_from, attached_until)


def _carry(script: Script, grasp: np.ndarray, yaw: dict[int, float], seq: SequenceConfig,
           place_shift: tuple[float, float] = (0.0, 0.0), turn: str = TURNS[0], lift: float | None = None,
           drop: np.ndarray | None = None, blend: bool = False) -> int:
    """Lift from the TCP points ``grasp`` (2, 3) by ``lift`` (default ``seq.lift_height``),
    transfer (to the mirror point, moved ``place_shift`` in x and y, one arm turning ``turn``
    round), place, release, retreat and settle; returns the first step after the release.
    With ``drop`` (3,), one arm swings to that TCP point and lowers to its height instead (over
    a chute: the release lets the object fall, and the plan ends with it); two arms turn the
    object along the trough and bring their TCPs' centre there (``add_drop_turn``). With
    ``blend`` and ``drop``, the lift and the swing are one move, timed as one: the object climbs
    to the lift height while the swing gathers way (``blend_profile``): it leaves the belt
    straight up and levels out without a stop or a corner."""
    n = seq.interp_steps
    lift = seq.lift_height if lift is None else lift
    top = raised(grasp, lift)
    # the paper's N steps for the usual lift; a drop into a chute moves shorter ways, in
    # proportionally fewer steps (each step takes at least ``seq.script_min_step``)
    scaled = (lambda metres: n) if drop is None else (lambda metres: max(4, math.ceil(n * metres / seq.lift_height)))
    progress = below = None  # a blended carry: per step, the share of the swing done and m still to climb
    if blend and drop is not None:
        progress, left = blend_profile(n)
        below = lift * left
    else:
        script.line("lift", grasp, top, scaled(lift), FINGERS_CLOSED, yaw)
    if drop is not None and script.world.task.dual:  # turned along the trough, towards the bases
        ends = add_drop_turn(script, top, yaw, n, drop, progress, below)
    else:
        if drop is not None:  # the base rotation's end moved from the mirror point to over the drop point
            a = script.arms[0]
            rel = top[a] - script.world.bases[a]
            to = np.asarray(drop, float) - script.world.bases[a]
            place_shift = (float(to[0] + rel[0]), float(to[1] - rel[1]))
        ends = add_transfer(script, top, yaw, n, place_shift, turn, progress, below)
    low = ends.copy()
    if drop is None:
        low[:, 2] = grasp[:, 2] + seq.place_clearance
    else:  # the drop point's height for its TCP (two arms: for their centre, each kept at its own)
        low[:, 2] = drop[2] + grasp[:, 2] - grasp[list(script.arms), 2].mean()
    # a base rotation turned the fingers with it: keep their yaw from here on
    place_yaw = {a: kinematics.finger_yaw(script.last(a)) for a in script.arms}
    script.line("place", ends, low, scaled(float(np.max(ends[:, 2] - low[:, 2]))), FINGERS_CLOSED, place_yaw)
    # a gripper told to open moves its fingers from where they stand on the object (planned at
    # the object's width; the episode starts the ramp where the fingers are: ``release_fingers``)
    held, around = finger_openings(script.world.task, seq)
    script.hold("release", seq.open_steps, ramp(held, around, seq.open_steps), fingers_from=held)
    attached_until = script.steps
    if drop is None:  # a placed object is let settle under the raised gripper; a dropped one falls away from it
        script.line("retreat", low, raised(low, seq.retreat_height), seq.retreat_steps, around, place_yaw)
        script.hold("settle", seq.settle_steps, around)
    return attached_until


def make_carry_plan(world: PickPlaceWorld, q_now: np.ndarray, seq: SequenceConfig, offset: float = 0.0,
                    footprint: np.ndarray | None = None, turn: str = TURNS[0], lift: float | None = None,
                    drop: np.ndarray | None = None, blend: bool = False) -> Plan | None:
    """The carry from where the gripping arms hold the object now (joint angles (2, 6), fingers
    closed): lift, transfer to the mirror of the current position moved ``offset`` m along y,
    place and release; None if infeasible. On a moving belt the object is gripped where the
    belt took it, so the carry is planned then, not at the reach's end (``seq.landing_offsets``
    are the landings tried in turn). ``footprint``: the held object's points (n, 3) as the
    controller believes them (default: its hull where the world has it); given, the landing is
    also moved across (``landing_shift``). ``turn``: the one-arm transfer's way round;
    ``lift``: its height (default ``seq.lift_height``); ``drop`` and ``blend``: as ``make_plan``'s."""
    script = Script(world, q_now, seq, fingers_start=FINGERS_CLOSED)
    grasp = world.tcp_points(q_now)
    yaw = {a: kinematics.finger_yaw(q_now[a]) for a in script.arms}
    # the belt may have carried the object past the placement area's ends: land it inside them
    d = world.data
    points = footprint if footprint is not None else objects.posed(
        world.task.target.obj.mesh.vertices, d.xmat[world.object_body].reshape(3, 3), d.xpos[world.object_body])
    try:
        shift = (0.0, 0.0) if drop is not None else landing_shift(world, grasp, points, seq, offset, footprint is not None)
        attached_until = _carry(script, grasp, yaw, seq, shift, turn, lift, drop, blend)
    except Unreachable:
        return None
    return script.finish(0, attached_until)


# share of a blended carry's steps (from its start) over which the object climbs to the lift
# height while the swing gathers way (by then the swing has gone a sixth of its way: some 10 cm
# of a block's)
BLEND_CLIMB_SHARE = 0.3


def blend_profile(n: int) -> tuple[np.ndarray, np.ndarray]:
    """Per step of an n-step blended carry, the share of the swing done (n,) and the share of
    the lift still to climb (n,). Over the first ``BLEND_CLIMB_SHARE`` of the steps the climb
    falls from 1 to 0 and the swing grows from rest, both as parabolas, so the object leaves the
    belt straight up (the swing starts with no slope: nothing is dragged over the belt) and
    levels out with no kink; the swing then goes on evenly."""
    u = np.arange(1, n + 1) / n
    c = BLEND_CLIMB_SHARE
    gain = 1.0 / (c * (2.0 - c))  # the swing's parabola and its straight part meet smoothly and end at 1
    swing = np.where(u < c, gain * u * u, gain * c * c + 2.0 * gain * c * (u - c))
    return swing, np.clip(1.0 - u / c, 0.0, None) ** 2


# share of a turning descent (from its top) over which the fingers turn to the grasp yaw: they
# have turned while still well above the object
TURN_DESCENDING_SHARE = 0.4


def _turning_descent(script: Script, wrist3: dict[int, float], n: int) -> dict[int, np.ndarray]:
    """Joint targets in n steps from the reached pose straight down to the grasp point, the
    fingers turning from their reached yaw to the grasp yaw (on the wrist3 branch of
    ``wrist3[arm]``) over the descent's upper ``TURN_DESCENDING_SHARE``, fully open."""
    task, moves = script.world.task, {}
    s = np.arange(1, n + 1) / n
    share = np.minimum(1.0, s / TURN_DESCENDING_SHARE)[:, None]
    for a in script.arms:
        q0 = script.last(a)
        start = script.world.tcp_of(a, q0)
        q_branch = q0.copy()
        q_branch[5] = wrist3[a]
        turned = ik_path(lerp(start, task.grasp[a], n), script.world.bases[a], q_branch, task.finger_yaw)
        kept = turned.copy()  # the reached finger yaw held: wrist3 follows the base's turn
        kept[:, 5] = q0[5] + (turned[:, 0] - q0[0])
        moves[a] = kept + share * (turned - kept)
        if np.any(moves[a] < kinematics.JOINT_LIMITS[:, 0]) or np.any(moves[a] > kinematics.JOINT_LIMITS[:, 1]):
            raise Unreachable("the turning descent leaves the joint limits")
    return moves


def _align(script: Script, wrist3: dict[int, float], n: int) -> dict[int, np.ndarray]:
    """Joint-space moves in n steps from the reached pose to the pre-grasp pose with the grasp
    yaw, on the wrist3 branch of ``wrist3[arm]``."""
    task, moves = script.world.task, {}
    for a in script.arms:
        q_branch = script.last(a).copy()
        q_branch[5] = wrist3[a]  # picks the branch; the move itself starts at the reached pose
        goal = ik_path(task.pregrasp[a][None], script.world.bases[a], q_branch, task.finger_yaw)[0]
        moves[a] = lerp(script.last(a), goal, n)
    return moves
