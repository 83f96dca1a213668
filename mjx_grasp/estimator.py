"""What the cell's controller makes of its sensors before the policy sees them.

Two corrections, each answering one disturbance of ``reach.Levels`` (``config.EstimatorConfig``
turns them on):

  camera filter      a target lies still on the belt, or rides it at the belt's speed, which
                     the controller knows (its encoder), so it averages every camera frame of
                     the target since the task began, in the belt's frame: the frame-to-frame
                     error shrinks as 1 / sqrt(frames); a fixed calibration error stays.
  latency predictor  in an episode whose actions run a step late, the policy is shown the arm
                     where the action still pending will leave it (a Smith predictor), so it
                     plans from the pose its own action will start from. The pending action's
                     noise is unknown to the controller and stays an error.

Neither changes anything without the disturbance it answers: with no camera error the
average adds zeros, and without latency the pose shown is the pose reached. Written for numpy
and jax.numpy (``xp``), needing only ``kinematics``, so a deployment's controller can run it.
"""

from __future__ import annotations

from typing import Any

from mjx_grasp import kinematics


def average_frames(mean: Any, newest: Any, frames: Any) -> Any:
    """The running mean of the camera's error over ``frames`` frames, ``newest`` the last of them."""
    return mean + (newest - mean) / frames


def shown_pose(anchors: Any, tcp: Any, q: Any, q_next: Any, delayed: Any, xp: Any) -> tuple[Any, Any]:
    """Joint anchors (2, 6, 3) and TCPs (2, 3) as the policy is shown them: those measured at
    joint angles ``q``, or, where ``delayed``, moved by the kinematic change from ``q`` to
    ``q_next`` (the pose the pending action commands). The arms' bases are translations of the
    world's, so a change in the base frame is the same in the world's."""
    a0, t0 = kinematics.chain_points(q, xp)
    a1, t1 = kinematics.chain_points(q_next, xp)
    return xp.where(delayed, anchors + (a1 - a0), anchors), xp.where(delayed, tcp + (t1 - t0), tcp)
