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
