"""The scripted part of an episode, planned in full before anything moves.

From the reached pre-grasp pose, every waypoint is solved by the analytic tool-down IK of
``kinematics``:

  align     joint-space move from the reached pose to the grasp yaw (fingers across the object)
  descend   straight down to the grasp height
  grip      close until both fingers of every gripping arm hold the object
  lift      TCP height interpolated over N steps, x and y fixed (Eq. 27-33)
  transfer  one arm: base rotation at constant radius and height, the shorter way round if
            that is clear, else away from the other arm;
            two arms: both TCPs moved in lock step along -x at constant y and height (Eq. 34-41),
            so the grasp points keep their distance; the object lands at the mirror of its
            belt position in the placement area
  place     lower over N steps, open (release: the fingers a little off the object, not the
            whole stroke), retreat upwards, let the object settle

A plan exists only if every waypoint is reachable inside the joint limits. ``plan_is_clear``
then sweeps it kinematically with the object attached: no contact between an arm and anything
but the object in its fingers. ``sample_pick_place_task`` redraws poses that fail either check.
"""

from __future__ import annotations

import dataclasses
import itertools
import math
from collections.abc import Callable
from dataclasses import dataclass

import mujoco
import numpy as np

from mjx_grasp import kinematics, objects
from mjx_grasp.config import EnvConfig, SceneConfig, SequenceConfig
from mjx_grasp.observation import N_AGENTS
from mjx_grasp.pick_place.task import (
    PickPlaceTask,
    draw_coal,
    grip_width,
    propose_task,
    rod_points,
    rod_separations,
    shift_task,
)
from mjx_grasp.pick_place.world import FINGERS_CLOSED, FINGERS_OPEN, PLACEMENT_RIM_WALL, PickPlaceWorld, site_pose

PHASES = ("reach", "align", "descend", "grip", "lift", "transfer", "place", "release", "retreat", "settle")
PLACEMENT_PLAN_MARGIN = 0.03  # planned landing footprint this far inside the rim (objects shift a little in the grip)
ROD_CENTRE_Y = 0.1  # m: a rod's grasp points straddle y = 0 at most this far off (the sampler's range)
# m along y: where a carry planned at the grip may land, tried in turn until one is feasible
# and clear (the mirror of where the belt took the object first)
LANDING_OFFSETS = (0.0, -0.1, 0.1, -0.2, 0.2, -0.3, 0.3)
CARRY_PHASES = ("lift", "transfer", "place")  # the object rides in the fingers (the carry speed limits)
GRIP_CLOSE_STEPS = 10  # the grip closes the fingers over this many steps, then holds them closed
LANDING_SLACK = 0.01  # m inside the sweep's margin that a landing moved across the belt keeps
# A one-arm transfer turns the base the shorter way round first; where that is not clear, the
# way away from the other arm (the only one before: about 0.4 s longer a block on average)
TURNS = ("shorter", "away")
SWEEP_HIDDEN_AT = (0.0, 0.0, -50.0)  # where a sweep puts the bodies it leaves out


@dataclass
class Plan:
    """Joint targets (K, 2, 6), finger targets (K, 2) and the phase of every control step of
    the scripted part, starting at the reached pre-grasp pose."""

    q: np.ndarray
    fingers: np.ndarray
    phase: np.ndarray  # (K,) index into PHASES
    tcp: np.ndarray  # (K, 2, 3) planned TCP positions
    attached_from: int  # first step with the object in the gripper (the lift's start)
    attached_until: int  # first step after the release
    duration: np.ndarray  # (K,) s: each step's share of its segment's time law (``step_durations``)


class Unreachable(Exception):
    """A waypoint is out of reach with the tool down, or a joint leaves its limits."""


# -------------------------------------------------------------------- IK and interpolation -----
def wrist3_branches(r0: float, yaw: float) -> np.ndarray:
    """Every wrist3 angle inside the joint limits that closes the fingers along ``yaw``."""
    lo, hi = kinematics.JOINT_LIMITS[5]
    base = kinematics.wrist3_base(r0, yaw)
    ks = np.arange(np.ceil((lo - base) / math.pi), np.floor((hi - base) / math.pi) + 1)
    return base + ks * math.pi


def ik_path(points: np.ndarray, base: np.ndarray, q_prev: np.ndarray, yaw: float | None = None) -> np.ndarray:
    """Tool-down IK along (K, 3) world points, continuous in every joint.

    ``yaw`` keeps the fingers' world direction fixed, on the wrist3 branch continuous with
    ``q_prev`` (a gripper never flips half a turn mid-move); without it wrist3 stays at
    ``q_prev``'s angle. Raises Unreachable if a point is out of reach or a joint leaves its limits."""
    out, ok = kinematics.tool_down_ik(np.asarray(points, float) - base)  # every point at once
    if not np.all(ok):
        raise Unreachable(f"TCP point {np.round(points[int(np.argmin(ok))], 3).tolist()} is out of reach")
    for j in (0, 3):  # each point's full turns nearest the one before it, the first nearest q_prev
        out[:, j] = np.unwrap(np.r_[q_prev[j], out[:, j]])[1:]
    if yaw is None:
        out[:, 5] = q_prev[5]
    else:
        branch = kinematics.wrist3_base(out[:, 0], yaw)
        out[:, 5] = branch + math.pi * np.round((q_prev[5] - branch[0]) / math.pi)
    if np.any(out < kinematics.JOINT_LIMITS[:, 0]) or np.any(out > kinematics.JOINT_LIMITS[:, 1]):
        raise Unreachable("the path leaves the joint limits")
    return out


def lerp(a: np.ndarray, b: np.ndarray, n: int) -> np.ndarray:
    """n points from a (exclusive) to b (inclusive): the paper's r_i = i / N, i = 1..N."""
    a, b = np.asarray(a, float), np.asarray(b, float)
    r = (np.arange(1, n + 1) / n).reshape((n,) + (1,) * max(a.ndim, 1))
    return (1 - r) * a + r * b


def _finger_ramp(start: float, end: float, n: int) -> np.ndarray:
    """n finger targets from ``start`` (exclusive) to ``end`` (inclusive)."""
    return lerp(np.array(start), np.array(end), n).ravel()


def _raised(points: np.ndarray, dz: float) -> np.ndarray:
    out = points.copy()
    out[:, 2] += dz
    return out


def time_law(s: np.ndarray, speed: float, accel: float) -> np.ndarray:
    """Seconds at which a trapezoidal velocity profile (top ``speed``, ``accel`` up and down,
    at rest at both ends) passes the path positions ``s``, from 0 to ``s[-1]`` = the length.
    Too short a path to reach the top speed gets the triangular profile."""
    s = np.asarray(s, float)
    length = float(s[-1]) if len(s) else 0.0
    if length <= 0.0:
        return np.zeros_like(s)
    s_acc = speed * speed / (2 * accel)
    if length >= 2 * s_acc:  # accelerate, cruise, brake
        total = length / speed + speed / accel
        cruise = (s - s_acc) / speed + speed / accel
    else:  # accelerate to the midpoint, brake
        total, s_acc, cruise = 2 * math.sqrt(length / accel), length / 2, np.zeros_like(s)
    up = np.sqrt(2 * np.clip(s, 0.0, None) / accel)
    down = total - np.sqrt(2 * np.clip(length - s, 0.0, None) / accel)
    return np.where(s <= s_acc, up, np.where(s >= length - s_acc, down, cruise))


def step_durations(q: np.ndarray, fingers: np.ndarray, q_before: np.ndarray, fingers_before: np.ndarray,
                   seq: SequenceConfig, tcp: np.ndarray | None = None) -> np.ndarray:
    """Seconds of each step of one segment, joint targets (K, 2, 6) and finger targets (K, 2).

    The joints follow the trapezoidal time law along the segment's path, measured by the
    largest joint move of each step, so no joint passes ``script_joint_speed`` or (along the
    path) ``script_joint_accel``. With the object in the fingers, ``tcp`` (K + 1, arms, 3: the
    segment's TCP points, its start first) adds the carry law: no gripping TCP faster than
    ``carry_speed`` or harder than ``carry_accel``. The fingers move at most at
    ``finger_speed``; no step is shorter than ``script_min_step``."""
    dq = np.abs(np.diff(np.concatenate([q_before[None], q]), axis=0)).max(axis=(1, 2))
    seconds = np.diff(np.r_[0.0, time_law(np.cumsum(dq), seq.script_joint_speed, seq.script_joint_accel)])
    if tcp is not None:
        dx = np.linalg.norm(np.diff(tcp, axis=0), axis=-1).max(axis=1)
        carry = np.diff(np.r_[0.0, time_law(np.cumsum(dx), seq.carry_speed, seq.carry_accel)])
        seconds = np.maximum(seconds, carry)
    df = np.abs(np.diff(np.concatenate([fingers_before[None], fingers]), axis=0)).max(axis=1)
    return np.maximum(seq.script_min_step, np.maximum(seconds, df / seq.finger_speed))


# ------------------------------------------------------------------------------ the plan -----
class _Script:
    """A plan under construction: segments of joint and finger targets, one phase each.

    A segment moves the gripping arms; the others hold their last targets with the fingers open."""

    def __init__(self, world: PickPlaceWorld, q_start: np.ndarray, seq: SequenceConfig,
                 fingers_start: float = FINGERS_OPEN) -> None:
        self.world, self.arms, self.q_start, self.seq = world, world.task.arms, q_start, seq
        self.fingers_start = np.full(N_AGENTS, FINGERS_OPEN)
        self.fingers_start[list(self.arms)] = fingers_start
        self.q: list[np.ndarray] = []
        self.fingers: list[np.ndarray] = []
        self.phase: list[int] = []
        self.duration: list[np.ndarray] = []
        self.tcp: list[np.ndarray] = []  # (K, 2, 3) per segment, by forward kinematics

    @property
    def steps(self) -> int:
        return sum(len(s) for s in self.q)

    def last(self, a: int) -> np.ndarray:
        """Arm ``a``'s last joint targets (6,)."""
        return self.q[-1][-1, a] if self.q else self.q_start[a]

    def add(self, phase: str, q_arms: dict[int, np.ndarray], fingers: float | np.ndarray,
            fingers_from: float | None = None) -> None:
        """A segment: joint targets (K, 6) per moving arm; fingers, one value or one per step.
        ``fingers_from``: where the gripping fingers stand at its start when that is not their
        last target (closed on an object, they stand at its width)."""
        k = len(next(iter(q_arms.values())))
        q = np.repeat((self.q[-1][-1] if self.q else self.q_start)[None], k, 0).copy()
        for a, qa in q_arms.items():
            q[:, a] = qa
        f = np.full((k, N_AGENTS), FINGERS_OPEN)
        f[:, list(self.arms)] = np.broadcast_to(np.asarray(fingers, float).reshape(-1), (k,))[:, None]
        f_before = (self.fingers[-1][-1] if self.fingers else self.fingers_start).copy()
        if fingers_from is not None:
            f_before[list(self.arms)] = fingers_from
        q_before = self.q[-1][-1] if self.q else self.q_start
        tcp = kinematics.chain_points(q)[1] + self.world.bases[None]  # (K, 2, 3), every step at once
        carried = None
        if phase in CARRY_PHASES:  # the segment's TCP path, its start first, for the carry law
            tcp_before = self.tcp[-1][-1] if self.tcp else np.array(
                [self.world.tcp_of(a, q_before[a]) for a in range(N_AGENTS)])
            carried = np.concatenate([tcp_before[None], tcp])[:, list(self.arms)]
        self.duration.append(step_durations(q, f, q_before, f_before, self.seq, carried))
        self.tcp.append(tcp)
        self.q.append(q)
        self.fingers.append(f)
        self.phase.extend([PHASES.index(phase)] * k)

    def line(self, phase: str, start: np.ndarray, end: np.ndarray, n: int, fingers: float,
             yaw: dict[int, float]) -> None:
        """Each gripping arm's TCP in n steps along a straight line from its row of ``start``
        (2, 3) to that of ``end``, the fingers along ``yaw[arm]``."""
        self.add(phase, {a: ik_path(lerp(start[a], end[a], n), self.world.bases[a], self.last(a), yaw[a])
                         for a in self.arms}, fingers)

    def hold(self, phase: str, n: int, fingers: float | np.ndarray, fingers_from: float | None = None) -> None:
        """n steps in place (the fingers may move)."""
        self.add(phase, {a: np.repeat(self.last(a)[None], n, 0) for a in self.arms}, fingers, fingers_from)

    def mark(self) -> tuple[int, int]:
        """Where the script stands: ``undo`` back to it drops what was added since."""
        return len(self.q), len(self.phase)

    def undo(self, mark: tuple[int, int]) -> None:
        segments, steps = mark
        for part in (self.q, self.fingers, self.duration, self.tcp):
            del part[segments:]
        del self.phase[steps:]

    def finish(self, attached_from: int, attached_until: int) -> Plan:
        q = np.concatenate(self.q)
        phase = np.array(self.phase)
        return Plan(q=q, fingers=np.concatenate(self.fingers), phase=phase, tcp=np.concatenate(self.tcp),
                    attached_from=attached_from, attached_until=attached_until,
                    duration=np.concatenate(self.duration))


def grasp_wrist3_options(world: PickPlaceWorld, q: np.ndarray) -> dict[int, np.ndarray] | None:
    """Per gripping arm, the wrist3 angles that close the fingers along the grasp yaw at the
    pre-grasp pose, nearest to ``q``'s (2, 6) wrist3 first; None if a pre-grasp point is out of reach."""
    options = {}
    for a in world.task.arms:
        q_ik, ok = kinematics.tool_down_ik(world.task.pregrasp[a] - world.bases[a])
        if not ok:
            return None
        r0 = kinematics.unwrap_near(q_ik, q[a], joints=(0,))[0]
        r5 = wrist3_branches(r0, world.task.finger_yaw)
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
        fingers[release: release + n, a] = _finger_ramp(float(q), opened, n)
        fingers[release + n:, a] = opened
    return fingers


def transfer_turns(world: PickPlaceWorld, grasp: np.ndarray) -> tuple[str, ...]:
    """The ways round (of ``TURNS``) worth planning for a transfer from the grasp points
    (2, 3): one where the shorter turn is the one away from the other arm, or for two arms."""
    if world.task.dual:
        return TURNS[:1]
    a = world.task.arms[0]
    rel = grasp[a] - world.bases[a]
    phi0 = math.atan2(rel[1], rel[0])
    phi1 = math.atan2(rel[1], -rel[0])
    return TURNS[:1] if abs(_turn(a, phi0, phi1, "shorter") - _turn(a, phi0, phi1, "away")) < 1e-9 else TURNS


def make_plan(world: PickPlaceWorld, q_reached: np.ndarray, seq: SequenceConfig,
              footprint: np.ndarray | None = None, turn: str = TURNS[0], carry: bool = True) -> Plan | None:
    """The scripted sequence from the reached joint angles (2, 6), or None if infeasible.

    The wrist3 branch is chosen once, at the align move, nearest the reached angle among those
    that keep the whole sequence inside the joint limits. By default the object lands at the
    mirror of its grasp; with ``footprint`` (its points (n, 3) as the controller believes them)
    the landing moves as ``landing_shift`` keeps them inside the placement area. ``turn``: the
    one-arm transfer's way round (``TURNS``). Without ``carry`` the plan ends with the grip
    (on a moving belt, where the carry is planned at the grip: ``make_carry_plan``)."""
    by_arm = grasp_wrist3_options(world, q_reached)
    if by_arm is None:
        return None
    shift = (0.0, 0.0) if footprint is None else landing_shift(world, world.task.grasp, footprint, across=True)
    options = list(by_arm.values())
    for choice in itertools.product(*options):
        try:
            return _plan_with(world, q_reached, seq, dict(zip(world.task.arms, choice)), shift, turn, carry)
        except Unreachable:
            continue
    return None


def _plan_with(world: PickPlaceWorld, q_reached: np.ndarray, seq: SequenceConfig, align_wrist3: dict[int, float],
               shift: tuple[float, float] = (0.0, 0.0), turn: str = TURNS[0], carry: bool = True) -> Plan:
    """The plan with the given wrist3 angle per gripping arm at the align move, landing moved
    by ``shift``; raises Unreachable."""
    task = world.task
    script = _Script(world, q_reached, seq)
    grasp_yaw = dict.fromkeys(task.arms, task.finger_yaw)
    script.add("align", _align(script, align_wrist3, seq.align_steps), FINGERS_OPEN)
    # fully open on the way down: the object may lie a little otherwise than planned
    script.line("descend", task.pregrasp, task.grasp, seq.descend_steps, FINGERS_OPEN, grasp_yaw)
    # the fingers close at finger_speed, then hold closed (shortest steps) until the timeout
    closing = abs(FINGERS_OPEN - FINGERS_CLOSED) / seq.finger_speed
    waiting = max(1, math.ceil((seq.grip_timeout - closing) / seq.script_min_step))
    script.hold("grip", GRIP_CLOSE_STEPS + waiting, np.r_[_finger_ramp(FINGERS_OPEN, FINGERS_CLOSED, GRIP_CLOSE_STEPS),
                                                        np.full(waiting, FINGERS_CLOSED)])
    attached_from = script.steps
    attached_until = _carry(script, task.grasp, grasp_yaw, seq, shift, turn) if carry else attached_from
    return script.finish(attached_from, attached_until)


def _carry(script: _Script, grasp: np.ndarray, yaw: dict[int, float], seq: SequenceConfig,
           place_shift: tuple[float, float] = (0.0, 0.0), turn: str = TURNS[0], lift: float | None = None) -> int:
    """Lift from the TCP points ``grasp`` (2, 3) by ``lift`` (default ``seq.lift_height``),
    transfer (to the mirror point, moved ``place_shift`` in x and y, one arm turning ``turn``
    round), place, release, retreat and settle; returns the first step after the release."""
    n = seq.interp_steps
    top = _raised(grasp, seq.lift_height if lift is None else lift)
    script.line("lift", grasp, top, n, FINGERS_CLOSED, yaw)
    ends = _transfer(script, top, yaw, n, place_shift, turn)
    low = ends.copy()
    low[:, 2] = grasp[:, 2] + seq.place_clearance
    # a base rotation turned the fingers with it: keep their yaw from here on
    place_yaw = {a: kinematics.finger_yaw(script.last(a)) for a in script.arms}
    script.line("place", ends, low, n, FINGERS_CLOSED, place_yaw)
    # a gripper told to open moves its fingers from where they stand on the object (planned at
    # the object's width; the episode starts the ramp where the fingers are: ``release_fingers``)
    held, around = finger_openings(script.world.task, seq)
    script.hold("release", seq.open_steps, _finger_ramp(held, around, seq.open_steps), fingers_from=held)
    attached_until = script.steps
    script.line("retreat", low, _raised(low, seq.retreat_height), seq.retreat_steps, around, place_yaw)
    script.hold("settle", seq.settle_steps, around)
    return attached_until


def landing_shift(world: PickPlaceWorld, grasp: np.ndarray, points: np.ndarray, offset: float = 0.0,
                  across: bool = False) -> tuple[float, float]:
    """How far (x, y) the carry's landing moves from the mirror of the grasp points (2, 3) so
    that the held object's points (n, 3) land inside the placement area: along y by ``offset``
    and back inside its ends. A rod lands centred, as the replay's sampler centres it, where
    both arms reach it. With ``across`` (the conveyor cell: an object anywhere across the belt,
    a rod anywhere along its window) the landing is also moved in x, and a rod is moved only as
    far as its ends need, like a block (the offsets tried in turn move it further)."""
    s = world.scene
    room = PLACEMENT_RIM_WALL + PLACEMENT_PLAN_MARGIN
    dx = 0.0
    if across:  # where the transfer to the plain mirror would put the points, then fit in x and y
        landed = _mirrored(world, grasp, points)
        # a little more room: the fit is made before the shift turns a one-arm transfer a little more
        room += LANDING_SLACK
        x, y = landed[:, 0], landed[:, 1] + offset
        dx = max(0.0, s.placement_x[0] + room - x.min()) + min(0.0, s.placement_x[1] - room - x.max())
    else:
        y = points[:, 1] + offset
    dy = offset + max(0.0, s.belt_y[0] + room - y.min()) + min(0.0, s.belt_y[1] - room - y.max())
    if world.task.dual and not across:
        centre = float(grasp[list(world.task.arms), 1].mean())
        dy = float(np.clip(centre + offset, -ROD_CENTRE_Y, ROD_CENTRE_Y)) - centre
    return dx, dy


def _mirrored(world: PickPlaceWorld, grasp: np.ndarray, points: np.ndarray) -> np.ndarray:
    """Points (n, 3) held at the grasp points (2, 3), where the unshifted transfer lands them:
    two arms translate them (the grasp centre's x to -x); one arm turns them about its base
    with the flange (wrist 3 is held), the TCP going to its mirror point."""
    if world.task.dual:
        return points + np.array([-(grasp[0, 0] + grasp[1, 0]), 0.0, 0.0])
    a = world.task.arms[0]
    rel = grasp[a] - world.bases[a]
    turn = math.atan2(rel[1], -rel[0]) - math.atan2(rel[1], rel[0])
    c, s_ = math.cos(turn), math.sin(turn)
    rot = np.array([[c, -s_, 0.0], [s_, c, 0.0], [0.0, 0.0, 1.0]])
    return (points - grasp[a]) @ rot.T + world.bases[a] + rel * np.array([-1.0, 1.0, 1.0])


def carry_options(world: PickPlaceWorld, grasp: np.ndarray, seq: SequenceConfig):
    """The carries from the grasp points (2, 3) worth planning, in the order tried: (lift
    height, landing offset along y, transfer turn); the usual lift first, every landing and
    turn, then the high lift."""
    for lift in dict.fromkeys((seq.lift_height, seq.high_lift_height)):
        for offset in LANDING_OFFSETS:
            for turn in transfer_turns(world, grasp):
                yield lift, offset, turn


def make_carry_plan(world: PickPlaceWorld, q_now: np.ndarray, seq: SequenceConfig, offset: float = 0.0,
                    footprint: np.ndarray | None = None, turn: str = TURNS[0], lift: float | None = None) -> Plan | None:
    """The carry from where the gripping arms hold the object now (joint angles (2, 6), fingers
    closed): lift, transfer to the mirror of the current position moved ``offset`` m along y,
    place and release; None if infeasible. On a moving belt the object is gripped where the
    belt took it, so the carry is planned then, not at the reach's end (``LANDING_OFFSETS``
    are the landings tried in turn). ``footprint``: the held object's points (n, 3) as the
    controller believes them (default: its hull where the world has it); given, the landing is
    also moved across (``landing_shift``). ``turn``: the one-arm transfer's way round;
    ``lift``: its height (default ``seq.lift_height``)."""
    script = _Script(world, q_now, seq, fingers_start=FINGERS_CLOSED)
    grasp = np.array([world.tcp_of(a, q_now[a]) for a in range(N_AGENTS)])
    yaw = {a: kinematics.finger_yaw(q_now[a]) for a in script.arms}
    # the belt may have carried the object past the placement area's ends: land it inside them
    d = world.data
    points = footprint if footprint is not None else (
        world.task.target.obj.mesh.vertices @ d.xmat[world.object_body].reshape(3, 3).T + d.xpos[world.object_body])
    try:
        attached_until = _carry(script, grasp, yaw, seq, landing_shift(world, grasp, points, offset, footprint is not None),
                                turn, lift)
    except Unreachable:
        return None
    return script.finish(0, attached_until)


def _align(script: _Script, wrist3: dict[int, float], n: int) -> dict[int, np.ndarray]:
    """Joint-space moves in n steps from the reached pose to the pre-grasp pose with the grasp
    yaw, on the wrist3 branch of ``wrist3[arm]``."""
    task, moves = script.world.task, {}
    for a in script.arms:
        q_branch = script.last(a).copy()
        q_branch[5] = wrist3[a]  # picks the branch; the move itself starts at the reached pose
        goal = ik_path(task.pregrasp[a][None], script.world.bases[a], q_branch, task.finger_yaw)[0]
        moves[a] = lerp(script.last(a), goal, n)
    return moves


def _transfer(script: _Script, top: np.ndarray, yaw: dict[int, float], n: int,
              shift: tuple[float, float] = (0.0, 0.0), turn: str = TURNS[0]) -> np.ndarray:
    """Carry the object in n steps from above the belt to above the mirror of its position
    (x -> -x; then moved by ``shift`` in x and y) in the placement area; returns where the TCPs end (2, 3)."""
    if script.world.task.dual:
        ends = _lock_step_ends(top) + np.array([shift[0], shift[1], 0.0])
        start_y, end_y = top[:, 1].mean(), ends[:, 1].mean()
        # A crossing passes each TCP by its arm's base at its grasp point's distance from the
        # base's line; too near it there is no tool-down pose. The straight line (a rod about the
        # middle), else the crossing moved as little as the sampler's range allows, else through
        # the middle: each TCP as far from its base as the grasp separation lets it be.
        straight = max(abs(start_y), abs(end_y)) <= ROD_CENTRE_Y
        crossings = ([None] if straight else []) + list(dict.fromkeys(
            [float(np.clip(start_y, -ROD_CENTRE_Y, ROD_CENTRE_Y)), 0.0]))
        for centred_y in crossings:
            mark = script.mark()
            try:
                if centred_y is None:
                    script.line("transfer", top, ends, n, FINGERS_CLOSED, yaw)
                    return ends
                a = top - np.array([0.0, start_y - centred_y, 0.0])
                b = _lock_step_ends(a) + np.array([shift[0], 0.0, 0.0])
                b[:, 1] += (float(np.clip(end_y, -ROD_CENTRE_Y, ROD_CENTRE_Y)) if centred_y else 0.0) - centred_y
                for start, end in ((top, a), (a, b), (b, ends)):
                    if np.abs(end - start).max() > 1e-9:
                        steps = max(2, round(n * float(np.abs(end - start).max()) / float(np.abs(ends - top).max() + 1e-9)))
                        script.line("transfer", start, end, steps, FINGERS_CLOSED, yaw)
                return ends
            except Unreachable:
                script.undo(mark)
                if centred_y == crossings[-1]:
                    raise
        return ends
    a = script.arms[0]
    base = script.world.bases[a]
    path = _base_rotation(a, base, top[a], n, shift, turn)
    script.add("transfer", {a: ik_path(path, base, script.last(a))}, FINGERS_CLOSED)  # wrist3 held
    ends = top.copy()
    ends[a] = path[-1]
    return ends


def _lock_step_ends(top: np.ndarray) -> np.ndarray:
    """Two arms: both TCPs shifted along x by the same amount, taking the grasp points' centre
    from x to -x; y and height stay, so the points keep their distance."""
    shift = np.array([-(top[0, 0] + top[1, 0]), 0.0, 0.0])
    return top + shift


def _turn(arm: int, phi0: float, phi1: float, turn: str) -> float:
    """The base's signed turn (rad) from azimuth ``phi0`` to ``phi1``: the shorter way, or the
    way away from the other arm (arm 1, at y < 0, clockwise; arm 2 anticlockwise)."""
    if turn not in TURNS:
        raise ValueError(f"turn must be one of {TURNS}, got {turn!r}")
    if turn == "shorter":
        return (phi1 - phi0 + math.pi) % (2 * math.pi) - math.pi
    d = phi1 - phi0
    if arm == 0:
        return d - 2 * math.pi if d > 0 else d
    return d + 2 * math.pi if d < 0 else d


def _base_rotation(arm: int, base: np.ndarray, start: np.ndarray, n: int,
                   shift: tuple[float, float] = (0.0, 0.0), turn: str = TURNS[0]) -> np.ndarray:
    """One arm: n TCP points (n, 3) swinging about the arm's base at constant height from
    ``start`` to its mirror point (x -> -x, then moved by ``shift`` in x and y), turning
    ``turn`` round; the radius changes linearly if ``shift`` moves the end (else it stays constant)."""
    rel = start - base
    radius, phi0 = math.hypot(rel[0], rel[1]), math.atan2(rel[1], rel[0])
    end = np.array([-rel[0] + shift[0], rel[1] + shift[1]])
    radius1, phi1 = math.hypot(*end), math.atan2(end[1], end[0])  # the (moved) mirror point, same height
    phis = lerp(np.array(phi0), np.array(phi0 + _turn(arm, phi0, phi1, turn)), n).ravel()
    radii = lerp(np.array(radius), np.array(radius1), n).ravel()
    return np.stack([base[0] + radii * np.cos(phis), base[1] + radii * np.sin(phis), np.full(n, start[2])], -1)


# ------------------------------------------------------------------------ the plan's sweep -----
def plan_is_clear(world: PickPlaceWorld, plan: Plan, attached_pose: mujoco.MjData | None = None,
                  attach: bool = True, fence_margin: float = SequenceConfig.fence_margin) -> bool:
    """Kinematic sweep of the scripted part with the object attached to the gripper:
    no arm contact with anything but the held object, the arms never closer than the fence's
    ``fence_margin`` (the run would stop there), no object contact with the platform,
    the coal or the placement rim on the way, and a landing inside the placement area.
    The object sits in the gripper as the task places it, or as it is in ``attached_pose``
    (the data of a grip already made). Without ``attach`` only the arms are swept (the
    object stays where it is; its landing is the caller's to check)."""
    m, d, index = world.model, world.scratch, world.index
    t = world.task.target
    lead = world.task.arms[0]
    attach = attach and plan.attached_until > plan.attached_from  # an approach-only plan carries nothing
    d.qpos[:] = world.data.qpos
    for adr in world.sweep_hidden:  # free bodies the sweep leaves out (far below the scene)
        d.qpos[adr: adr + 3] = SWEEP_HIDDEN_AT
    d.qpos[index.arm_qpos.ravel()] = plan.q[min(plan.attached_from, len(plan.q) - 1)].ravel()
    mujoco.mj_kinematics(m, d)
    tcp0 = site_pose(d, index.tcp_site[lead])
    obj0 = np.eye(4)
    obj0[:3, :3], obj0[:3, 3] = t.rot, t.pos
    if attached_pose is not None:
        tcp0 = site_pose(attached_pose, index.tcp_site[lead])
        obj0[:3, :3] = attached_pose.xmat[world.object_body].reshape(3, 3)
        obj0[:3, 3] = attached_pose.xpos[world.object_body]
    rel = np.linalg.inv(tcp0) @ obj0
    qpos = index.arm_qpos.ravel()
    for k in range(len(plan.q)):
        d.qpos[qpos] = plan.q[k].ravel()
        d.qpos[index.finger_qpos] = plan.fingers[k][:, None]
        if attach and plan.attached_from <= k < plan.attached_until:
            mujoco.mj_kinematics(m, d)
            pose = site_pose(d, index.tcp_site[lead]) @ rel
            quat = np.zeros(4)
            mujoco.mju_mat2Quat(quat, pose[:3, :3].ravel())
            d.qpos[world.object_qpos: world.object_qpos + 7] = [*pose[:3, 3], *quat]
        mujoco.mj_kinematics(m, d)
        mujoco.mj_collision(m, d)
        if world.arm_collisions(d, fingers_on_object=plan.phase[k] >= PHASES.index("descend")):
            return False
        if world.link_distance(d, fence_margin) < fence_margin:
            return False
        if not attach:
            continue
        if k == plan.attached_until - 1 and not world.inside_placement(d, margin=PLACEMENT_PLAN_MARGIN):
            return False  # it would land on the rim or outside
        if plan.attached_from + 1 <= k < plan.attached_until - 1:
            hits = {n for n in world.object_contacts(d, below=-1e-3) if not n.startswith(("arm1_finger", "arm2_finger"))}
            if hits:
                return False
    return True


# ------------------------------------------------------------------------- task sampling -----
def sample_pick_place_task(rng: np.random.Generator, kind: str,
                       scene: SceneConfig = SceneConfig(),
                       env: EnvConfig = EnvConfig(),
                       seq: SequenceConfig = SequenceConfig(),
                       drift: Callable[[PickPlaceTask], float] | None = None) -> tuple[PickPlaceTask, Plan]:
    """A task whose whole plan is kinematically feasible and collision-free, and that plan.

    ``drift(task)``: on a moving belt, how far (m) downstream of its drawn pose the task will be
    gripped (where its arms' window does not let it start early enough); the pick must exist
    there too (``pickable_downstream``), as the drawn pose's must on a stopped belt.
    Raises RuntimeError if ``seq.plan_tries`` poses in a row fail (a scene that cannot work)."""
    if kind not in objects.FOREIGN_KINDS:
        raise ValueError(f"unknown object kind {kind!r}; choose from {objects.FOREIGN_KINDS}")
    mode = None  # how the drawn objects are taken (for the report if none is feasible)
    for redraws in range(seq.plan_tries):
        task = propose_task(rng, kind, scene, env, seq)
        if task is None:
            continue
        mode = task.mode
        if drift is not None and not _reachable(task.pregrasp, task.arms, drift(task), scene):
            continue  # the cheap test first: its pre-grasp points out of reach where it would be gripped
        task.coal = draw_coal(rng, task.target, task.grasp[list(task.arms)], scene, env)
        plan = _clear_plan(task, scene, env, seq)
        if plan is not None and drift is not None and not pickable_downstream(task, drift(task), scene, env, seq):
            continue
        if plan is not None:
            task.redraws = redraws
            return task, plan
    raise NoFeasibleTask(f"no feasible {kind} pose in {seq.plan_tries} draws", mode)


class NoFeasibleTask(RuntimeError):
    """No drawn pose of an object had a feasible, clear pick; ``mode``: how its drawn objects
    would have been taken (None if none was drawn)."""

    def __init__(self, message: str, mode=None) -> None:
        super().__init__(message)
        self.mode = mode


def _reachable(pregrasp: np.ndarray, arms: tuple[int, ...], dy: float, scene: SceneConfig) -> bool:
    """Every gripping arm reaches its pre-grasp point (2, 3) moved ``dy`` m along the belt."""
    bases = np.array(scene.arm_bases)
    return all(kinematics.tool_down_ik(pregrasp[a] + np.array([0.0, max(dy, 0.0), 0.0]) - bases[a])[1] for a in arms)


def _clear_plan(task: PickPlaceTask, scene: SceneConfig, env: EnvConfig, seq: SequenceConfig) -> Plan | None:
    """The plan from the home pose if it is feasible and clear; a rod tries each grasp
    separation in turn (and keeps the points of the one that works), a block each way round of
    its transfer (and keeps the turn in ``task.transfer_turn``)."""
    bases = np.array(scene.arm_bases)
    for sep in rod_separations(task.target, seq) if task.dual else [None]:
        if sep is not None:
            task.grasp = rod_points(task.target, sep, task.grasp[0, 2])
            task.pregrasp[:, :2] = task.grasp[:, :2]
            if not all(kinematics.tool_down_ik(task.pregrasp[a] - bases[a])[1] for a in task.arms):
                continue
        world = PickPlaceWorld(task, scene, env)
        for turn in transfer_turns(world, task.grasp):
            plan = make_plan(world, world.home_q.copy(), seq, turn=turn)
            if plan is not None and plan_is_clear(world, plan, fence_margin=seq.fence_margin):
                task.transfer_turn = turn
                return plan
    return None


def pickable_downstream(task: PickPlaceTask, dy: float, scene: SceneConfig, env: EnvConfig, seq: SequenceConfig) -> bool:
    """Whether a planned task still has its pick when the belt has carried it ``dy`` m on: as
    the run plans it there, the approach (and the carry to the mirror) inside the joint limits,
    then a clear carry from the grip of those the run tries (``carry_options``). At ``dy`` 0
    too: on a moving belt the carry is planned again at the grip, not taken from the drawn plan."""
    if not _reachable(task.pregrasp, task.arms, dy, scene):
        return False
    moved = dataclasses.replace(task, target=dataclasses.replace(task.target),
                                coal=[dataclasses.replace(c) for c in task.coal])
    shift_task(moved, np.array([0.0, dy, 0.0]))
    world = PickPlaceWorld(moved, scene, env)
    plan = make_plan(world, world.home_q.copy(), seq, turn=moved.transfer_turn)
    if plan is None:
        return False
    q_grip = plan.q[plan.attached_from - 1]
    grasp = np.array([world.tcp_of(a, q_grip[a]) for a in range(N_AGENTS)])
    # the object hangs from the gripper as gripped at q_grip, as the run's sweep at the grip has it
    gripped = mujoco.MjData(world.model)
    gripped.qpos[:] = world.data.qpos
    gripped.qpos[world.index.arm_qpos.ravel()] = q_grip.ravel()
    mujoco.mj_kinematics(world.model, gripped)
    for lift, offset, turn in carry_options(world, grasp, seq):
        carry = make_carry_plan(world, q_grip.copy(), seq, offset, turn=turn, lift=lift)
        if carry is not None and plan_is_clear(world, carry, attached_pose=gripped, fence_margin=seq.fence_margin):
            return True
    return False
