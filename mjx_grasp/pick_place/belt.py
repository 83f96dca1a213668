"""The pick and place on a running belt: where a drawn task starts so that it is gripped about at its
drawn pose (``belt_start``), the plan's joint targets moved with the object by IK (``track``),
and the grasp planned again for the object as it lies once the belt has carried it
(``grasp_as_settled``)."""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import numpy as np

from mjx_grasp import kinematics
from mjx_grasp import reach as reach_core
from mjx_grasp.config import EnvConfig, SceneConfig, SequenceConfig
from mjx_grasp.observation import N_AGENTS
from mjx_grasp.pick_place.servo import FenceStop
from mjx_grasp.pick_place.task import PickPlaceTask, grasp_task
from mjx_grasp.pick_place.world import PickPlaceWorld


@dataclass(frozen=True)
class BeltStart:
    """Where a drawn task starts on a running belt (``belt_start``), all in m along the belt."""

    shift: float  # upstream of its drawn pose, where the object starts
    drift: float  # past its drawn pose, where the belt will have carried it at the grip
    meet: float | None  # upstream of the drawn pre-grasp points, where the arms wait for it (None: tracked from the start)


def belt_start(task: PickPlaceTask, belt_speed: float, scene: SceneConfig, env: EnvConfig,
               seq: SequenceConfig) -> BeltStart:
    """Where a drawn task starts on a belt at ``belt_speed``, so that it is gripped about at its
    drawn (planned and swept) pose. The reach's lead is ``env.belt_lead_time`` (two arms':
    ``seq.dual_reach_time``), the approach's ``seq.approach_lead_time``.

    ``seq.belt_reach`` "intercept": the arms wait for the object where its pre-grasp points
    will be when the approach starts, the approach's travel upstream of the drawn pose, and the
    object starts the reach's travel further up (it may lie outside the arms' areas then).
    "track": the object starts both leads upstream, as the arms chase it from the start.
    Either way the meeting (or the start) never lies further up than where the task enters its
    arms' window (``reach.window_entry``; for a meeting, that of its grasp points too, the
    descent's end), and what that clips off the lead is the drift."""
    has_target = np.isin(np.arange(N_AGENTS), task.arms)
    targets = np.where(has_target[:, None], task.pregrasp, 0.0)
    reach = seq.dual_reach_time if task.dual else env.belt_lead_time
    approach = belt_speed * seq.approach_lead_time
    if seq.belt_reach == "intercept":  # the descent from the meeting must be in reach too
        grasp = np.where(has_target[:, None], task.grasp, 0.0)
        meet = float(min(reach_core.upstream_shift(points, has_target, belt_speed, seq.approach_lead_time, scene, np)
                         for points in (targets, grasp)))
        return BeltStart(shift=belt_speed * reach + meet, drift=approach - meet, meet=meet)
    shift = float(reach_core.upstream_shift(targets, has_target, belt_speed, reach + seq.approach_lead_time, scene, np))
    return BeltStart(shift=shift, drift=belt_speed * reach + approach - shift, meet=None)


def track(world: PickPlaceWorld, q_plan: np.ndarray, shift: np.ndarray) -> np.ndarray:
    """The planned joint targets (2, 6) with the gripping TCPs moved by ``shift`` (3,) m, the
    fingers' world yaw kept: the approach follows the object on a moving belt, and what
    follows a placement that touched down early starts where it touched. Raises FenceStop
    where a moved point is out of reach."""
    q = q_plan.copy()
    for a in world.task.arms:
        p = world.tcp_of(a, q_plan[a]) + shift
        qa, ok = kinematics.ik_near(p - world.bases[a], q_plan[a], joints=(0, 3))
        if not ok:
            raise FenceStop(f"arm{a + 1}: the belt carried the grasp point out of reach")
        qa[kinematics.WRIST3] = kinematics.wrist3_for_yaw(qa[0], kinematics.finger_yaw(q_plan[a]),
                                                          near=q_plan[a][kinematics.WRIST3])
        q[a] = qa
    return q


def grasp_as_settled(world: PickPlaceWorld, seq: SequenceConfig) -> None:
    """The world's task planned again for its object as it lies now (a lump may tip or turn from
    its drawn rest pose on a running belt: its top then stands higher, its width lies
    otherwise): the grasp and pre-grasp points and the fingers' yaw by the drawn task's rules
    (``task.grasp_task``; a rod keeps its grasp separation), in place."""
    task, d = world.task, world.data
    rot = d.xmat[world.object_body].reshape(3, 3).copy()
    turn = rot @ task.target.rot.T  # from the drawn pose to now
    axis = turn @ np.array([np.cos(task.target.yaw), np.sin(task.target.yaw), 0.0])
    placed = dataclasses.replace(task.target, pos=d.xpos[world.object_body].copy(), rot=rot,
                                 yaw=float(np.arctan2(axis[1], axis[0])))
    sep = float(np.linalg.norm(np.diff(task.grasp[:, :2], axis=0))) if task.dual else None
    fresh = grasp_task(placed, task.arms, world.scene, world.env, seq, separation=sep, check_reach=False)
    if fresh is None:
        return
    task.target, task.grasp, task.pregrasp, task.finger_yaw = placed, fresh.grasp, fresh.pregrasp, fresh.finger_yaw
