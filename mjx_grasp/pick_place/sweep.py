"""The plan's collision sweep: every step posed kinematically, with the object attached to the
gripper, and checked for contacts, the fence's margin and the landing, before anything moves."""

from __future__ import annotations

import mujoco
import numpy as np

from mjx_grasp.config import SequenceConfig
from mjx_grasp.pick_place.script import PHASES, Plan
from mjx_grasp.pick_place.world import PickPlaceWorld, site_pose

SWEEP_HIDDEN_AT = (0.0, 0.0, -50.0)  # where a sweep puts the bodies it leaves out


def plan_is_clear(world: PickPlaceWorld, plan: Plan, attached_pose: mujoco.MjData | None = None,
                  attach: bool = True, fence_margin: float = SequenceConfig.fence_margin,
                  placement_margin: float = SequenceConfig.placement_plan_margin, belt_speed: float = 0.0) -> bool:
    """Kinematic sweep of the scripted part with the object attached to the gripper:
    no arm contact with anything but the held object, the arms never closer than the fence's
    ``fence_margin`` (the run would stop there), no object contact with the platform,
    the coal or the placement rim on the way, and a landing ``placement_margin`` inside the
    placement area. The object sits in the gripper as the task places it, or as it is in
    ``attached_pose`` (the data of a grip already made). Without ``attach`` only the arms are
    swept (the object stays where it is; its landing is the caller's to check). With
    ``belt_speed`` (m/s) what rides the belt (``world.belt_riders``) moves on under the carry:
    from the lift on, each step sees it where the belt will have taken it by then (before the
    lift the gripper follows the belt, so nothing moves relative to it)."""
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
    riders = world.belt_riders(d) if belt_speed else np.zeros(0, int)  # qpos addresses of their y
    ridden = d.qpos[riders].copy()
    travel = belt_speed * np.cumsum(np.where(np.arange(len(plan.q)) >= plan.attached_from, plan.duration, 0.0))
    for k in range(len(plan.q)):
        d.qpos[qpos] = plan.q[k].ravel()
        d.qpos[riders] = ridden + travel[k]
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
        if k == plan.attached_until - 1 and not world.inside_placement(d, margin=placement_margin):
            return False  # it would land on the rim or outside
        if plan.attached_from + 1 <= k < plan.attached_until - 1:
            hits = {n for n in world.object_contacts(d, below=-1e-3) if not n.startswith(("arm1_finger", "arm2_finger"))}
            if hits:
                return False
    return True
