"""The joint controller both the pick and place and the conveyor cell run: a move's set-points
physics step by physics step, the servo law that turns them into actuator targets, its integral
action, and the fence's joint-limit rule (docs/pick_place_physics.md).

Set-point ramps carry velocity feed-forward (a position servo with damping kv lags a ramp by
kv/kp times its velocity); the integral action lets the set-point drift to cancel steady errors
under load (a held object's weight, two arms sharing a rod), as an industrial controller's
payload compensation does.
"""

from __future__ import annotations

from collections.abc import Iterable

import numpy as np

from mjx_grasp import kinematics
from mjx_grasp import reach as reach_core
from mjx_grasp.config import EnvConfig, SequenceConfig
from mjx_grasp.observation import N_AGENTS


class FenceStop(Exception):
    """The safety check refused a command (joint limits or the arms too close)."""


def check_joint_limits(q_cmd: np.ndarray, arms: Iterable[int]) -> None:
    """The fence's first rule: no arm of ``arms`` is commanded outside the CR5's joint limits."""
    for a in arms:
        if not kinematics.within_limits(q_cmd[a]):
            raise FenceStop(f"arm{a + 1} command leaves its joint limits")


def servo_command(point: np.ndarray, feed: np.ndarray, integral: np.ndarray, lead: np.ndarray) -> np.ndarray:
    """The actuator targets (2, 6): the set-point ``point``, led by ``lead`` times its velocity
    ``feed`` (the servo's lag on a ramp), plus the integral correction."""
    shape = (N_AGENTS, 6)
    return point.reshape(shape) + lead.reshape(shape) * feed.reshape(shape) + integral.reshape(shape)


def integrate(integral: np.ndarray, err: np.ndarray, elapsed: float, seq: SequenceConfig) -> np.ndarray:
    """The integral correction after a move of ``elapsed`` s that ended ``err`` (rad) short: a
    rate per second (``seq.integral_rate``), so short scripted steps integrate no faster, and at
    most ``seq.integral_step_max`` of the error per step, which keeps the discrete update from
    overshooting after a long settle; the correction stays within ``seq.integral_limit``."""
    rate = min(seq.integral_step_max, seq.integral_rate * elapsed)
    return np.clip(integral + rate * err, -seq.integral_limit, seq.integral_limit)


class Setpoints:
    """The servo set-points of one commanded move, physics step by physics step.

    A reach step (``duration`` None) follows the CR5's point-to-point profile and then may wait
    to settle; a scripted step ramps linearly over its ``duration``. ``ride`` (2,) flags the
    arms whose set-points ride a running belt (conveyor tracking), settling included. The
    pick and place's episode and the conveyor cell's arms both run their moves through this."""

    integrates = True  # the move ends on its command: what is left is a steady error, for the integral action

    def __init__(self, q_from: np.ndarray, q_cmd: np.ndarray, env: EnvConfig, seq: SequenceConfig, dt: float,
                 belt_speed: float, settle: bool, duration: float | None = None, ride: np.ndarray | None = None) -> None:
        if duration is None:  # the env's step: a point-to-point move at the CR5's limits, then the wait to settle
            seconds = float(reach_core.step_time(q_from, q_cmd, env, np))
            move = float(np.abs(q_cmd - q_from)[:, :kinematics.WRIST3].max())
        else:  # a scripted step: one piece of a segment whose time law the plan made
            seconds, move = duration, 0.0
        self.ramp = max(1, round(seconds / dt))
        delta = (q_cmd - q_from).ravel()
        steps = np.arange(1, self.ramp + 1)
        if move > 0.0:  # the set-point follows the move's velocity profile, at rest at both ends
            self.fraction, rate = kinematics.move_profile(dt * steps, move)
            self.velocity = delta[None] * rate[:, None]
        else:  # a linear ramp at one speed, up to its last physics step
            self.fraction = steps / self.ramp
            self.velocity = np.where((steps < self.ramp)[:, None], delta[None] / (self.ramp * dt), 0.0)
        self.q_from, self.q_cmd, self.dt, self.ride, self.settle = q_from, q_cmd, dt, ride, settle
        self.tolerance = seq.settle_tolerance
        self.substeps = seq.max_substeps if settle else self.ramp
        self.belt = np.array([0.0, belt_speed, 0.0])
        self.at_rest = np.zeros_like(self.velocity[0])  # the feed-forward once the ramp is over
        self.goal = self.previous = q_from

    def at(self, n: int) -> tuple[np.ndarray, np.ndarray]:
        """The set-point (2, 6) and its velocity (12,) at physics step ``n`` (from 1)."""
        along, feed = (self.fraction[n - 1], self.velocity[n - 1]) if n <= self.ramp else (1.0, self.at_rest)
        point = self.q_from + (self.q_cmd - self.q_from) * along
        self.goal = self.q_cmd
        if self.ride is not None:  # the set-point rides the belt: its speed is the feed-forward now
            point = self.goal = reach_core.track_belt(point, self.belt * (n * self.dt), self.ride, np)
            feed, self.previous = ((point - self.previous) / self.dt).ravel(), point
        return point, feed

    def checks_settle(self, n: int) -> bool:
        """Whether step ``n`` is one at which ``settled`` looks at the joints."""
        return self.settle and n >= self.ramp and n % 5 == 0

    def settled(self, n: int, q: np.ndarray, rows: np.ndarray | None = None) -> bool:
        """A settling move is done once the ramp is over and the joints (the ``rows`` arms'
        of ``q`` (12,), all by default) are within the tolerance (checked every 5th step)."""
        if not self.checks_settle(n):
            return False
        err = np.abs(q.reshape(-1, 6) - self.goal.reshape(-1, 6))
        return bool(np.max(err if rows is None else err[rows]) < self.tolerance)


class Streamed(Setpoints):
    """A reach step streamed into the next (the conveyor cell's reach in operation), where
    ``Setpoints`` stops at every step: each joint of the ``rows`` arms heads from where the last
    step left its set-point (``start``, ``velocity``: (2, 6) each) to ``q_cmd`` as fast as the
    CR5's speed and acceleration limits allow, and the step is over once every joint that
    places the TCP must brake to stop there (the next command takes over at speed), but no
    sooner than ``min_time``. With ``stop`` it brakes to rest at ``q_cmd`` and then settles
    there as a policy step does. The other arms' rows hold ``q_cmd``.

    The commands are the policy's, step by step as ever; only the time between them shrinks.
    ``end`` is where the step leaves the set-points, and their velocity, for the next. The
    settling rule is ``Setpoints``'s."""

    integrates = False  # a streamed step ends short of its command by design: no steady error to integrate

    def __init__(self, start: np.ndarray, velocity: np.ndarray, q_cmd: np.ndarray, rows: list[int],
                 seq: SequenceConfig, dt: float, min_time: float, stop: bool = False) -> None:
        speed, accel = seq.script_joint_speed, seq.script_joint_accel
        goal = q_cmd[rows]
        p, v = start[rows].astype(float), velocity[rows].astype(float)
        shortest = max(1, round(min_time / dt))
        points, feeds = [], []
        for n in range(1, (8 if stop else 4) * seq.max_substeps + 1):
            left = goal - p
            # the fastest speed from which braking at ``accel`` still stops at the goal, no faster
            # than one physics step's way there
            wanted = np.sign(left) * np.minimum(np.minimum(speed, np.sqrt(2.0 * accel * np.abs(left))),
                                                np.abs(left) / dt)
            v = v + np.clip(wanted - v, -accel * dt, accel * dt)
            p = p + v * dt
            points.append(p.copy())
            feeds.append(v.copy())
            if stop:
                if np.abs(goal - p).max() < 1e-9 and np.abs(v).max() < 1e-9:
                    break
            elif n >= shortest:
                placing = np.s_[:, :kinematics.WRIST3]
                braking = np.abs(goal - p)[placing] <= (v * v / (2.0 * accel) + np.abs(v) * dt)[placing] + 1e-12
                if np.all(braking):
                    break
        self.ramp = len(points)
        self._points = np.repeat(q_cmd[None], self.ramp, 0)
        self._points[:, rows] = np.array(points)
        self._feeds = np.zeros_like(self._points)
        self._feeds[:, rows] = np.array(feeds)
        self.q_cmd = self.goal = q_cmd
        self.settle = stop
        self.tolerance = seq.settle_tolerance
        self.substeps = self.ramp + (seq.max_substeps if stop else 0)
        last_v = np.zeros_like(q_cmd) if stop else self._feeds[-1]
        self.end = (q_cmd.copy() if stop else self._points[-1], last_v)

    def at(self, n: int) -> tuple[np.ndarray, np.ndarray]:
        """The set-point (2, 6) and its velocity (12,) at physics step ``n`` (from 1)."""
        if n <= self.ramp:
            return self._points[n - 1], self._feeds[n - 1].ravel()
        return self.q_cmd, np.zeros(self.q_cmd.size)
