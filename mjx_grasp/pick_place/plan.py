"""The scripted part of an episode, planned in full before anything moves.

From the reached pre-grasp pose, every waypoint is solved by the analytic tool-down IK of
``kinematics``:

  align     joint-space move from the reached pose to the grasp yaw (fingers across the object)
  descend   straight down to the grasp height
  grip      close until both fingers of every gripping arm hold the object
  lift      TCP height interpolated over N steps, x and y fixed (Eq. 27-33)
  transfer  one arm: base rotation at constant radius and height, away from the other arm;
            two arms: both TCPs moved in lock step along -x at constant y and height (Eq. 34-41),
            so the grasp points keep their distance; the object lands at the mirror of its
            belt position in the placement area
  place     lower over N steps, open (release), retreat upwards, let the object settle

A plan exists only if every waypoint is reachable inside the joint limits. ``plan_is_clear``
then sweeps it kinematically with the object attached: no contact between an arm and anything
but the object in its fingers. ``sample_replay_task`` redraws poses that fail either check.
"""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass

import mujoco
import numpy as np

from mjx_grasp import kinematics, objects
from mjx_grasp.config import EnvConfig, SceneConfig, SequenceConfig
from mjx_grasp.observation import N_AGENTS
from mjx_grasp.pick_place.tasks import ReplayTask, draw_coal, propose_task, rod_points, rod_separations
from mjx_grasp.pick_place.world import FINGERS_CLOSED, FINGERS_OPEN, PLACEMENT_RIM_WALL, ReplayWorld, site_pose

PHASES = ("reach", "align", "descend", "grip", "lift", "transfer", "place", "release", "retreat", "settle")
PLACEMENT_PLAN_MARGIN = 0.03  # planned landing footprint this far inside the rim (objects shift a little in the grip)
ROD_CENTRE_Y = 0.1  # m: a rod's grasp points straddle y = 0 at most this far off (the sampler's range)
# m along y: where a carry planned at the grip may land, tried in turn until one is feasible
# and clear (the mirror of where the belt took the object first)
LANDING_OFFSETS = (0.0, -0.1, 0.1, -0.2, 0.2, -0.3, 0.3)
CARRY_PHASES = ("lift", "transfer", "place")  # the object rides in the fingers (the carry speed limits)
GRIP_CLOSE_STEPS = 10  # the grip closes the fingers over this many steps, then holds them closed
LANDING_SLACK = 0.01  # m inside the sweep's margin that a landing moved across the belt keeps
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
    out = np.zeros((len(points), 6))
    q_ref = q_prev
    for k, p in enumerate(points):
        q, ok = kinematics.tool_down_ik(p - base)
        if not ok:
            raise Unreachable(f"TCP point {np.round(p, 3).tolist()} is out of reach")
        out[k] = kinematics.unwrap_near(q, q_ref, joints=(0, 3))
        q_ref = out[k]
    if yaw is None:
        out[:, 5] = q_prev[5]
    else:
        branch = kinematics.wrist3_base(out[:, 0], yaw)
        out[:, 5] = branch + math.pi * np.round((q_prev[5] - branch[0]) / math.pi)
    if not all(kinematics.within_limits(q) for q in out):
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

    def __init__(self, world: ReplayWorld, q_start: np.ndarray, seq: SequenceConfig,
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

    def add(self, phase: str, q_arms: dict[int, np.ndarray], fingers: float | np.ndarray) -> None:
        """A segment: joint targets (K, 6) per moving arm; fingers, one value or one per step."""
        k = len(next(iter(q_arms.values())))
        q = np.repeat((self.q[-1][-1] if self.q else self.q_start)[None], k, 0).copy()
        for a, qa in q_arms.items():
            q[:, a] = qa
        f = np.full((k, N_AGENTS), FINGERS_OPEN)
        f[:, list(self.arms)] = np.broadcast_to(np.asarray(fingers, float).reshape(-1), (k,))[:, None]
        f_before = self.fingers[-1][-1] if self.fingers else self.fingers_start
        q_before = self.q[-1][-1] if self.q else self.q_start
        tcp = np.array([[self.world.tcp_of(a, qk[a]) for a in range(N_AGENTS)] for qk in q])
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

    def hold(self, phase: str, n: int, fingers: float | np.ndarray) -> None:
        """n steps in place (the fingers may move)."""
        self.add(phase, {a: np.repeat(self.last(a)[None], n, 0) for a in self.arms}, fingers)

    def finish(self, attached_from: int, attached_until: int) -> Plan:
        q = np.concatenate(self.q)
        phase = np.array(self.phase)
        return Plan(q=q, fingers=np.concatenate(self.fingers), phase=phase, tcp=np.concatenate(self.tcp),
                    attached_from=attached_from, attached_until=attached_until,
                    duration=np.concatenate(self.duration))


def grasp_wrist3_options(world: ReplayWorld, q: np.ndarray) -> dict[int, np.ndarray] | None:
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


def make_plan(world: ReplayWorld, q_reached: np.ndarray, seq: SequenceConfig,
              footprint: np.ndarray | None = None) -> Plan | None:
    """The scripted sequence from the reached joint angles (2, 6), or None if infeasible.

    The wrist3 branch is chosen once, at the align move, nearest the reached angle among those
    that keep the whole sequence inside the joint limits. By default the object lands at the
    mirror of its grasp; with ``footprint`` (its points (n, 3) as the controller believes them)
    the landing moves as ``landing_shift`` keeps them inside the placement area."""
    by_arm = grasp_wrist3_options(world, q_reached)
    if by_arm is None:
        return None
    shift = (0.0, 0.0) if footprint is None else landing_shift(world, world.task.grasp, footprint, across=True)
    options = list(by_arm.values())
    for choice in itertools.product(*options):
        try:
            return _plan_with(world, q_reached, seq, dict(zip(world.task.arms, choice)), shift)
        except Unreachable:
            continue
    return None


def _plan_with(world: ReplayWorld, q_reached: np.ndarray, seq: SequenceConfig, align_wrist3: dict[int, float],
               shift: tuple[float, float] = (0.0, 0.0)) -> Plan:
    """The plan with the given wrist3 angle per gripping arm at the align move, landing moved
    by ``shift``; raises Unreachable."""
    task = world.task
    script = _Script(world, q_reached, seq)
    grasp_yaw = dict.fromkeys(task.arms, task.finger_yaw)
    script.add("align", _align(script, align_wrist3, seq.align_steps), FINGERS_OPEN)
    script.line("descend", task.pregrasp, task.grasp, seq.descend_steps, FINGERS_OPEN, grasp_yaw)
    # the fingers close at finger_speed, then hold closed (shortest steps) until the timeout
    closing = abs(FINGERS_OPEN - FINGERS_CLOSED) / seq.finger_speed
    waiting = max(1, math.ceil((seq.grip_timeout - closing) / seq.script_min_step))
    script.hold("grip", GRIP_CLOSE_STEPS + waiting, np.r_[_finger_ramp(FINGERS_OPEN, FINGERS_CLOSED, GRIP_CLOSE_STEPS),
                                                        np.full(waiting, FINGERS_CLOSED)])
    attached_from = script.steps
    attached_until = _carry(script, task.grasp, grasp_yaw, seq, shift)
    return script.finish(attached_from, attached_until)


def _carry(script: _Script, grasp: np.ndarray, yaw: dict[int, float], seq: SequenceConfig,
           place_shift: tuple[float, float] = (0.0, 0.0)) -> int:
    """Lift from the TCP points ``grasp`` (2, 3), transfer (to the mirror point, moved
    ``place_shift`` in x and y), place, release, retreat and settle; returns the first step after the release."""
    n = seq.interp_steps
    top = _raised(grasp, seq.lift_height)
    script.line("lift", grasp, top, n, FINGERS_CLOSED, yaw)
    ends = _transfer(script, top, yaw, n, place_shift)
    low = ends.copy()
    low[:, 2] = grasp[:, 2] + seq.place_clearance
    # a base rotation turned the fingers with it: keep their yaw from here on
    place_yaw = {a: kinematics.finger_yaw(script.last(a)) for a in script.arms}
    script.line("place", ends, low, n, FINGERS_CLOSED, place_yaw)
    script.hold("release", seq.open_steps, _finger_ramp(FINGERS_CLOSED, FINGERS_OPEN, seq.open_steps))
    attached_until = script.steps
    script.line("retreat", low, _raised(low, seq.retreat_height), seq.retreat_steps, FINGERS_OPEN, place_yaw)
    script.hold("settle", seq.settle_steps, FINGERS_OPEN)
    return attached_until


def landing_shift(world: ReplayWorld, grasp: np.ndarray, points: np.ndarray, offset: float = 0.0,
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


def _mirrored(world: ReplayWorld, grasp: np.ndarray, points: np.ndarray) -> np.ndarray:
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


def make_carry_plan(world: ReplayWorld, q_now: np.ndarray, seq: SequenceConfig, offset: float = 0.0,
                    footprint: np.ndarray | None = None) -> Plan | None:
    """The carry from where the gripping arms hold the object now (joint angles (2, 6), fingers
    closed): lift, transfer to the mirror of the current position moved ``offset`` m along y,
    place and release; None if infeasible. On a moving belt the object is gripped where the
    belt took it, so the carry is planned then, not at the reach's end (``LANDING_OFFSETS``
    are the landings tried in turn). ``footprint``: the held object's points (n, 3) as the
    controller believes them (default: its hull where the world has it); given, the landing is
    also moved across (``landing_shift``)."""
    script = _Script(world, q_now, seq, fingers_start=FINGERS_CLOSED)
    grasp = np.array([world.tcp_of(a, q_now[a]) for a in range(N_AGENTS)])
    yaw = {a: kinematics.finger_yaw(q_now[a]) for a in script.arms}
    # the belt may have carried the object past the placement area's ends: land it inside them
    d = world.data
    points = footprint if footprint is not None else (
        world.task.target.obj.mesh.vertices @ d.xmat[world.object_body].reshape(3, 3).T + d.xpos[world.object_body])
    try:
        attached_until = _carry(script, grasp, yaw, seq, landing_shift(world, grasp, points, offset, footprint is not None))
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
              shift: tuple[float, float] = (0.0, 0.0)) -> np.ndarray:
    """Carry the object in n steps from above the belt to above the mirror of its position
    (x -> -x; then moved by ``shift`` in x and y) in the placement area; returns where the TCPs end (2, 3)."""
    if script.world.task.dual:
        ends = _lock_step_ends(top) + np.array([shift[0], shift[1], 0.0])
        start_y, end_y = top[:, 1].mean(), ends[:, 1].mean()
        if max(abs(start_y), abs(end_y)) <= ROD_CENTRE_Y:
            script.line("transfer", top, ends, n, FINGERS_CLOSED, yaw)
            return ends
        # a rod off the middle: the straight line would take a TCP past its arm's base, where
        # there is no tool-down pose; it moves to the middle first, crosses, then to its landing
        centred_y = float(np.clip(start_y, -ROD_CENTRE_Y, ROD_CENTRE_Y))
        a = top - np.array([0.0, start_y - centred_y, 0.0])
        b = _lock_step_ends(a) + np.array([shift[0], 0.0, 0.0])
        b[:, 1] += float(np.clip(end_y, -ROD_CENTRE_Y, ROD_CENTRE_Y)) - centred_y
        for start, end in ((top, a), (a, b), (b, ends)):
            if np.abs(end - start).max() > 1e-9:
                steps = max(2, round(n * float(np.abs(end - start).max()) / float(np.abs(ends - top).max() + 1e-9)))
                script.line("transfer", start, end, steps, FINGERS_CLOSED, yaw)
        return ends
    a = script.arms[0]
    base = script.world.bases[a]
    path = _base_rotation(a, base, top[a], n, shift)
    script.add("transfer", {a: ik_path(path, base, script.last(a))}, FINGERS_CLOSED)  # wrist3 held
    ends = top.copy()
    ends[a] = path[-1]
    return ends


def _lock_step_ends(top: np.ndarray) -> np.ndarray:
    """Two arms: both TCPs shifted along x by the same amount, taking the grasp points' centre
    from x to -x; y and height stay, so the points keep their distance."""
    shift = np.array([-(top[0, 0] + top[1, 0]), 0.0, 0.0])
    return top + shift


def _base_rotation(arm: int, base: np.ndarray, start: np.ndarray, n: int,
                   shift: tuple[float, float] = (0.0, 0.0)) -> np.ndarray:
    """One arm: n TCP points (n, 3) swinging about the arm's base at constant height from
    ``start`` to its mirror point (x -> -x, then moved by ``shift`` in x and y), on the side away
    from the other arm; the radius changes linearly if ``shift`` moves the end (else it stays constant)."""
    rel = start - base
    radius, phi0 = math.hypot(rel[0], rel[1]), math.atan2(rel[1], rel[0])
    end = np.array([-rel[0] + shift[0], rel[1] + shift[1]])
    radius1, phi1 = math.hypot(*end), math.atan2(end[1], end[0])  # the (moved) mirror point, same height
    # arm 1 (y < 0) swings clockwise, arm 2 anticlockwise
    if arm == 0:
        phi1 = phi1 - 2 * math.pi if phi1 > phi0 else phi1
    else:
        phi1 = phi1 + 2 * math.pi if phi1 < phi0 else phi1
    phis = lerp(np.array(phi0), np.array(phi1), n).ravel()
    radii = lerp(np.array(radius), np.array(radius1), n).ravel()
    return np.stack([base[0] + radii * np.cos(phis), base[1] + radii * np.sin(phis), np.full(n, start[2])], -1)


# ------------------------------------------------------------------------ the plan's sweep -----
def plan_is_clear(world: ReplayWorld, plan: Plan, attached_pose: mujoco.MjData | None = None,
                  attach: bool = True) -> bool:
    """Kinematic sweep of the scripted part with the object attached to the gripper:
    no arm contact with anything but the held object, no object contact with the platform,
    the coal or the placement rim on the way, and a landing inside the placement area.
    The object sits in the gripper as the task places it, or as it is in ``attached_pose``
    (the data of a grip already made). Without ``attach`` only the arms are swept (the
    object stays where it is; its landing is the caller's to check)."""
    m, d, index = world.model, world.scratch, world.index
    t = world.task.target
    lead = world.task.arms[0]
    d.qpos[:] = world.data.qpos
    for adr in world.sweep_hidden:  # free bodies the sweep leaves out (far below the scene)
        d.qpos[adr: adr + 3] = SWEEP_HIDDEN_AT
    d.qpos[index.arm_qpos.ravel()] = plan.q[plan.attached_from].ravel()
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
def sample_replay_task(rng: np.random.Generator, kind: str,
                       scene: SceneConfig = SceneConfig(),
                       env: EnvConfig = EnvConfig(),
                       seq: SequenceConfig = SequenceConfig()) -> tuple[ReplayTask, Plan]:
    """A task whose whole plan is kinematically feasible and collision-free, and that plan.

    Raises RuntimeError if ``seq.plan_tries`` poses in a row fail (a scene that cannot work)."""
    if kind not in objects.FOREIGN_KINDS:
        raise ValueError(f"unknown object kind {kind!r}; choose from {objects.FOREIGN_KINDS}")
    for redraws in range(seq.plan_tries):
        task = propose_task(rng, kind, scene, env, seq)
        if task is None:
            continue
        task.coal = draw_coal(rng, task.target, task.grasp[list(task.arms)], scene, env)
        plan = _clear_plan(task, scene, env, seq)
        if plan is not None:
            task.redraws = redraws
            return task, plan
    raise RuntimeError(f"no feasible {kind} pose in {seq.plan_tries} draws")


def _clear_plan(task: ReplayTask, scene: SceneConfig, env: EnvConfig, seq: SequenceConfig) -> Plan | None:
    """The plan from the home pose if it is feasible and clear; a rod tries each grasp
    separation in turn (and keeps the points of the one that works)."""
    bases = np.array(scene.arm_bases)
    for sep in rod_separations(task.target, seq) if task.dual else [None]:
        if sep is not None:
            task.grasp = rod_points(task.target, sep, task.grasp[0, 2])
            task.pregrasp[:, :2] = task.grasp[:, :2]
            if not all(kinematics.tool_down_ik(task.pregrasp[a] - bases[a])[1] for a in task.arms):
                continue
        world = ReplayWorld(task, scene, env)
        plan = make_plan(world, world.home_q.copy(), seq)
        if plan is not None and plan_is_clear(world, plan):
            return plan
    return None
