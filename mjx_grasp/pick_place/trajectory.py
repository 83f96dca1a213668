"""The plan's joint paths and their time law: tool-down IK along TCP waypoints, interpolation,
and the seconds each scripted step takes at the CR5's limits (docs/pick_place_physics.md, "Cycle time")."""

from __future__ import annotations

import math

import numpy as np

from mjx_grasp import kinematics
from mjx_grasp.config import SequenceConfig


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


def ramp(start: float, end: float, n: int) -> np.ndarray:
    """n values (n,) from ``start`` (exclusive) to ``end`` (inclusive): ``lerp`` of one number
    (finger targets, a base's azimuth and radius)."""
    return lerp(np.array(start), np.array(end), n).ravel()


def raised(points: np.ndarray, dz: float) -> np.ndarray:
    """A copy of ``points`` (n, 3) moved ``dz`` m up."""
    out = points.copy()
    out[:, 2] += dz
    return out


# ------------------------------------------------------------------------------ time law -----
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
