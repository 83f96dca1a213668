"""CR5 kinematics written independently of MuJoCo.

The joint origins below are those of Dobot's public CR5 URDF (``cr5_robot.urdf`` in
Dobot-Arm/TCP-IP-ROS-6AXis, ``dobot_description``), which match Dobot's published DH values
d1 = 0.147, a2 = -0.427, a3 = -0.357, d4 = 0.141, d5 = 0.116, d6 = 0.105 (metres).
Every joint is revolute about its local z axis. ``models/cr5.xml`` is built from the same
numbers; the tests check both against each other.

This module needs numpy only (the exported-policy runtime and the classic-MuJoCo pick and place use it).
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

# --- the CR5 chain: (xyz, rpy) of each joint origin in its parent link's frame ---------------
D1, A2, A3, D4, D5, D6 = 0.147, -0.427, -0.357, 0.141, 0.116, 0.105
JOINT_ORIGINS: tuple[tuple[tuple[float, float, float], tuple[float, float, float]], ...] = (
    ((0.0, 0.0, D1), (0.0, 0.0, 0.0)),
    ((0.0, 0.0, 0.0), (math.pi / 2, math.pi / 2, 0.0)),
    ((A2, 0.0, 0.0), (0.0, 0.0, 0.0)),
    ((A3, 0.0, D4), (0.0, 0.0, -math.pi / 2)),
    ((0.0, -D5, 0.0), (math.pi / 2, 0.0, 0.0)),
    ((0.0, D6, 0.0), (-math.pi / 2, 0.0, 0.0)),
)
# Datasheet: +-360 deg on every joint except the elbow (+-160 deg); 180 deg/s on every joint.
# 2*pi is written as 6.28319, the six digits an MJCF file keeps, so the model and this agree.
FULL_TURN_LIMIT = 6.28319
WRIST3 = 5  # the joint index of wrist 3: it turns the gripper about the tool axis, not the arm
JOINT_LIMITS = np.array([[-FULL_TURN_LIMIT, FULL_TURN_LIMIT]] * 2 + [[-2.79, 2.79]] + [[-FULL_TURN_LIMIT, FULL_TURN_LIMIT]] * 3)
MAX_JOINT_SPEED = math.pi
# The controller's joint acceleration in a point-to-point move (rad/s^2, up and down): what the
# pick and place's servos follow under the arm's torque limits (docs/pick_place_physics.md, "Cycle time").
MAX_JOINT_ACCEL = 8.0
# Flange to tool centre point (between the fingertips of our gripper), along the flange z axis.
TCP_OFFSET = 0.12
# The gripper of models/cr5.xml, measured from the flange: finger pads from 0.06 to 0.14 m,
# the palm's lowest point at 0.095 m. A grasp must keep the fingertips above the belt and the
# object's top below the palm.
FINGERTIP_BEYOND_TCP = 0.14 - TCP_OFFSET
PALM_ABOVE_TCP = TCP_OFFSET - 0.095
# Arm stretched straight up: 0.147 + 0.427 + 0.357 + 0.116 (SPEC 1).
MAX_REACH = D1 - A2 - A3 + D5

# --- tool-down pose constraint (SPEC 3, the paper's Eq. 3-4 for our joint zeros) ------------
# With the wrist2 joint (r4) at +pi/2 the flange z axis lies in the arm's vertical plane and
# turns with r1 + r2 + r3, because the shoulder, elbow and wrist1 axes are parallel. It points
# straight down when r1 + r2 + r3 = -pi/2. r3 is wrapped to (-pi, pi] (the same orientation, a
# whole turn apart), which is the piecewise rule on the sign of the other angles.
WRIST2_TOOL_DOWN = math.pi / 2
WRIST_SUM_TOOL_DOWN = -math.pi / 2
# With the tool down the TCP sits this far beyond the wrist1 joint in the arm plane, and below it.
TCP_FORWARD_OF_WRIST = D5
TCP_BELOW_WRIST = D6 + TCP_OFFSET


def wrap_angle(x: Any, xp: Any = np) -> Any:
    """Wrap to [-pi, pi); works for numpy and jax.numpy arrays alike."""
    return xp.mod(x + math.pi, 2 * math.pi) - math.pi


def apply_tool_down(q: Any, xp: Any = np) -> Any:
    """Replace the wrist1/wrist2 angles (r3, r4) of ``q[..., :6]`` so the tool points down.

    Written for numpy or jax.numpy (``xp``), so the MJX environment and the classic twin share
    one implementation.
    """
    r3 = wrap_angle(WRIST_SUM_TOOL_DOWN - q[..., 1] - q[..., 2], xp)
    r4 = xp.full_like(q[..., 4], WRIST2_TOOL_DOWN)
    if xp is np:
        out = np.array(q, dtype=float, copy=True)
        out[..., 3] = r3
        out[..., 4] = r4
        return out
    return q.at[..., 3].set(r3).at[..., 4].set(r4)


# --- homogeneous-transform forward kinematics (the independent reference) --------------------
def _rot_rpy(roll: float, pitch: float, yaw: float) -> np.ndarray:
    cr, sr, cp, sp, cy, sy = (math.cos(roll), math.sin(roll), math.cos(pitch), math.sin(pitch),
                              math.cos(yaw), math.sin(yaw))
    rx = np.array([[1, 0, 0], [0, cr, -sr], [0, sr, cr]])
    ry = np.array([[cp, 0, sp], [0, 1, 0], [-sp, 0, cp]])
    rz = np.array([[cy, -sy, 0], [sy, cy, 0], [0, 0, 1]])
    return rz @ ry @ rx  # URDF convention: fixed-axis roll, pitch, yaw


def _transform(rot: np.ndarray, xyz: Any) -> np.ndarray:
    t = np.eye(4)
    t[:3, :3] = rot
    t[:3, 3] = xyz
    return t


_ORIGIN_TRANSFORMS = tuple(_transform(_rot_rpy(*rpy), xyz) for xyz, rpy in JOINT_ORIGINS)


def forward_kinematics(q: np.ndarray, base: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Joint anchor positions (6, 3) and the TCP pose (4, 4) for joint angles ``q`` (6,).

    ``base`` is the 4x4 pose of the arm's base frame in the world (identity by default).
    """
    t = np.eye(4) if base is None else np.asarray(base, dtype=float)
    anchors = np.zeros((6, 3))
    for i, origin in enumerate(_ORIGIN_TRANSFORMS):
        t = t @ origin
        anchors[i] = t[:3, 3]
        c, s = math.cos(q[i]), math.sin(q[i])
        t = t @ _transform(np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]]), (0, 0, 0))
    tcp = t @ _transform(np.eye(3), (0.0, 0.0, TCP_OFFSET))
    return anchors, tcp


_ORIGIN_STACK = np.stack(_ORIGIN_TRANSFORMS)  # (6, 4, 4)
_TCP_POINT = np.array([0.0, 0.0, TCP_OFFSET, 1.0])


def chain_points(q: Any, xp: Any = np) -> tuple[Any, Any]:
    """Joint anchors (..., 6, 3) and TCP (..., 3) of joint angles ``q`` (..., 6), arm base frame:
    ``forward_kinematics`` batched and written for numpy or jax.numpy (``xp``), for a jitted step
    that must know where a commanded pose puts the arm."""
    c, s = xp.cos(q), xp.sin(q)
    zero, one = xp.zeros_like(c), xp.ones_like(c)
    rz = xp.stack([xp.stack([c, -s, zero, zero], -1), xp.stack([s, c, zero, zero], -1),
                   xp.stack([zero, zero, one, zero], -1), xp.stack([zero, zero, zero, one], -1)], -2)  # (..., 6, 4, 4)
    t = xp.broadcast_to(xp.eye(4, dtype=c.dtype), (*q.shape[:-1], 4, 4))
    anchors = []
    for i in range(6):  # the chain's six links (a static unroll, not a loop over data)
        t = t @ xp.asarray(_ORIGIN_STACK[i], c.dtype)
        anchors.append(t[..., :3, 3])
        t = t @ rz[..., i, :, :]
    return xp.stack(anchors, axis=-2), (t @ xp.asarray(_TCP_POINT, c.dtype))[..., :3]


# --- analytic inverse kinematics with the tool pointing down ---------------------------------
def tool_down_ik(p: Any, wrist3: Any = 0.0, xp: Any = np) -> tuple[Any, Any]:
    """Joint angles that put the TCP at ``p`` (..., 3; arm base frame) with the tool down.

    Elbow-up, forward-reaching branch. Returns ``(q, ok)``: ``ok`` is False where the point is
    out of reach or the elbow leaves its limits. Vectorised; numpy or jax.numpy via ``xp``.
    """
    x, y, z = p[..., 0], p[..., 1], p[..., 2]
    rho2 = x * x + y * y
    u2 = rho2 - D4 * D4
    u = xp.sqrt(xp.maximum(u2, 0.0))
    r0 = xp.arctan2(y, x) + xp.arctan2(D4, u)
    uw = u - TCP_FORWARD_OF_WRIST
    zw = z + TCP_BELOW_WRIST - D1
    l2, l3 = -A2, -A3
    c = (uw * uw + zw * zw - l2 * l2 - l3 * l3) / (2 * l2 * l3)
    ok = (u2 > 0) & (c <= 1.0) & (c >= -1.0)
    r2 = -xp.arccos(xp.clip(c, -1.0, 1.0))  # forearm bent down: elbow up
    theta1 = xp.arctan2(uw, zw) - xp.arctan2(l3 * xp.sin(-r2), l2 + l3 * xp.cos(-r2))
    r1 = -theta1
    ok = ok & (r2 >= JOINT_LIMITS[2, 0]) & (r2 <= JOINT_LIMITS[2, 1])
    r0 = wrap_angle(r0, xp)
    zeros = xp.zeros_like(x)
    q = xp.stack([r0, r1, r2, zeros, zeros, zeros + wrist3], axis=-1)
    return apply_tool_down(q, xp), ok


def tool_down_tcp(q: Any, xp: Any = np) -> Any:
    """The TCP (..., 3; arm base frame) of a tool-down pose ``q`` (..., 6): ``tool_down_ik``'s
    geometry run forward, closed-form, so a jitted step can move a commanded pose with the belt."""
    l2, l3 = -A2, -A3
    r0, r1, r2 = q[..., 0], q[..., 1], q[..., 2]
    phi = -r1 + xp.arctan2(l3 * xp.sin(-r2), l2 + l3 * xp.cos(-r2))  # the wrist's direction from the shoulder
    reach = xp.sqrt(l2 * l2 + l3 * l3 + 2 * l2 * l3 * xp.cos(r2))
    u = reach * xp.sin(phi) + TCP_FORWARD_OF_WRIST  # horizontal, in the arm's plane
    z = reach * xp.cos(phi) - TCP_BELOW_WRIST + D1
    heading = r0 - xp.arctan2(D4, u)  # the TCP's azimuth about the base axis
    rho = xp.sqrt(u * u + D4 * D4)
    return xp.stack([rho * xp.cos(heading), rho * xp.sin(heading), z], axis=-1)


# --- finger direction with the tool down --------------------------------------------------
# With the tool down the fingers close along the tool y axis, whose world yaw is
# r0 - r5 + pi (tests/test_sequence.py checks it against forward_kinematics).
def finger_yaw(q: np.ndarray) -> float:
    """World yaw of the finger closing axis for a tool-down pose ``q``."""
    return float(wrap_angle(q[0] - q[5] + math.pi))


def wrist3_base(r0: Any, yaw: Any) -> Any:
    """A wrist3 angle that closes the fingers along world yaw ``yaw`` at base angle ``r0``.

    The inverse of ``finger_yaw``; every angle a multiple of pi away closes them the same way
    (the gripper is symmetric). Works on floats and numpy arrays alike."""
    return r0 + math.pi - yaw


def wrist3_for_yaw(r0: float, yaw: float, near: float = 0.0) -> float:
    """The wrist3 angle that closes the fingers along world yaw ``yaw`` (either direction:
    the gripper is symmetric) nearest to ``near``."""
    base = wrist3_base(r0, yaw)
    k = np.round((near - base) / math.pi)
    return float(base + k * math.pi)


def unwrap_near(q: np.ndarray, q_ref: np.ndarray, joints: tuple[int, ...] = (0, 3, 5)) -> np.ndarray:
    """Shift the full-turn joints of ``q`` by whole turns to lie nearest ``q_ref`` (continuous paths)."""
    out = np.array(q, dtype=float, copy=True)
    for j in joints:
        out[j] += 2 * math.pi * np.round((q_ref[j] - out[j]) / (2 * math.pi))
    return out


def ik_near(p: np.ndarray, q_ref: np.ndarray, joints: tuple[int, ...] = (0, 3, 5)) -> tuple[np.ndarray, bool]:
    """The tool-down IK of ``p`` (base frame), its full-turn ``joints`` unwrapped to lie nearest
    ``q_ref`` (a continuous path from there); ``ok`` False where ``p`` is out of reach."""
    q, ok = tool_down_ik(p)
    return unwrap_near(q, q_ref, joints), bool(ok)


def within_limits(q: np.ndarray) -> bool:
    return bool(np.all(q >= JOINT_LIMITS[:, 0]) and np.all(q <= JOINT_LIMITS[:, 1]))


def move_time(length: Any, speed: float = MAX_JOINT_SPEED, accel: float = MAX_JOINT_ACCEL, xp: Any = np) -> Any:
    """Seconds of a joint move of ``length`` rad that starts and ends at rest: a trapezoidal
    velocity profile (top ``speed``, ``accel`` up and down), or the triangular one of a move too
    short to reach the top speed."""
    length = xp.maximum(length, 0.0)
    return xp.where(length >= speed * speed / accel, length / speed + speed / accel, 2.0 * xp.sqrt(length / accel))


def move_profile(t: np.ndarray, length: float, speed: float = MAX_JOINT_SPEED,
                 accel: float = MAX_JOINT_ACCEL) -> tuple[np.ndarray, np.ndarray]:
    """Where a ``move_time`` move of ``length`` rad is at times ``t`` (s from its start): the
    fraction of the way done and its rate (1/s); at rest at the end from ``move_time`` on."""
    t = np.asarray(t, float)
    if length <= 0.0:
        return np.ones_like(t), np.zeros_like(t)
    total = float(move_time(length, speed, accel))
    top = min(speed, accel * total / 2)  # the triangular profile peaks below the speed limit
    t_up = top / accel
    t = np.clip(t, 0.0, total)
    left = total - t
    s = np.where(t <= t_up, 0.5 * accel * t * t,
                 np.where(left <= t_up, length - 0.5 * accel * left * left, 0.5 * top * t_up + top * (t - t_up)))
    rate = np.where(t <= t_up, accel * t, np.where(left <= t_up, accel * left, top))
    return s / length, rate / length
