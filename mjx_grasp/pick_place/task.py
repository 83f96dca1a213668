"""Pick-and-place tasks: a foreign object lying on the belt among coal lumps, and its grasp points.

The object's minimum bounding box decides one arm (block-like) or two (rod-like). One arm
grips across the object's width at its centre of mass; two arms grip a rod at two points along
its long axis, arm 1 (y < 0) taking the lower one. Each gripping arm's policy target is its
pre-grasp point, straight above the grasp point.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import mujoco
import numpy as np

from mjx_grasp import kinematics, objects
from mjx_grasp import scene as scene_lib
from mjx_grasp.config import EnvConfig, SceneConfig, SequenceConfig
from mjx_grasp.modes import Mode

ROD_CENTRE_Y = 0.1  # m: a rod's centre is drawn at most this far off y = 0 (the planner's transfer relies on it)


@dataclass
class Placed:
    """A mesh lying on the belt: its pose and the world AABB that goes with it."""

    obj: objects.ForeignObject
    pos: np.ndarray  # (3,) centre of mass
    rot: np.ndarray  # (3, 3) world = rot @ object frame
    yaw: float  # world yaw of the MBB's long axis d1

    @property
    def quat(self) -> np.ndarray:
        q = np.zeros(4)
        mujoco.mju_mat2Quat(q, self.rot.ravel())
        return q

    def aabb(self) -> tuple[np.ndarray, np.ndarray]:
        return objects.aabb(self.obj, self.pos, self.rot)


@dataclass
class PickPlaceTask:
    target: Placed
    coal: list[Placed]
    arms: tuple[int, ...]  # gripping arms: (a,) or (0, 1)
    grasp: np.ndarray  # (2, 3) TCP grasp points (rows of idle arms unused)
    pregrasp: np.ndarray  # (2, 3) the policy's targets
    finger_yaw: float  # world yaw along which the fingers close
    redraws: int = 0  # poses rejected by the planner before this one
    transfer_turn: str = "shorter"  # the one-arm transfer's way round that the planner found clear

    @property
    def dual(self) -> bool:
        return len(self.arms) == 2

    @property
    def mode(self) -> Mode:
        return Mode.DUAL if self.dual else Mode.SINGLE


def lay_on_belt(obj: objects.ForeignObject, xy: np.ndarray, yaw: float, top: float) -> Placed:
    rot = objects.rest_rotation(obj, yaw)
    z = top - float((obj.mesh.vertices @ rot.T)[:, 2].min())
    return Placed(obj=obj, pos=np.array([xy[0], xy[1], z]), rot=rot, yaw=yaw)


def grasp_height(placed: Placed, scene: SceneConfig, seq: SequenceConfig) -> float:
    """TCP height of the grasp: the object's middle, raised so the fingertips clear the belt
    and the palm clears the object's top."""
    _, hi = placed.aabb()
    low = scene.belt_top + kinematics.FINGERTIP_BEYOND_TCP + seq.fingertip_clearance
    below_palm = hi[2] - kinematics.PALM_ABOVE_TCP + seq.palm_clearance
    return max(float(placed.pos[2]), low, below_palm)


def grip_centre(placed: Placed) -> np.ndarray:
    """Where the fingers should close, in (x, y): midway across the object's width along the
    closing direction (d2), so both fingers touch at once and do not shove it sideways; along
    its length (d1) at the centre of mass."""
    v = objects.posed(placed.obj.mesh.vertices, placed.rot, placed.pos)
    across = np.array([-math.sin(placed.yaw), math.cos(placed.yaw)])
    along = np.array([math.cos(placed.yaw), math.sin(placed.yaw)])
    w = v[:, :2] @ across
    mid = 0.5 * (w.min() + w.max())
    return along * (placed.pos[:2] @ along) + across * mid


def grip_width(task: PickPlaceTask) -> float:
    """The object's width along the fingers' closing direction (m): what the gripper must
    open to, and where its fingers stand once they hold it."""
    t = task.target
    close = np.array([math.cos(task.finger_yaw), math.sin(task.finger_yaw)])
    return float(np.ptp((t.obj.mesh.vertices @ t.rot.T)[:, :2] @ close))


def pregrasp_height(placed: Placed, z_grasp: float, scene: SceneConfig, env: EnvConfig, seq: SequenceConfig) -> float:
    """Above the object's top (fingertips clear by ``pregrasp_clearance``), inside the band the
    policy was trained on."""
    _, hi = placed.aabb()
    z = max(hi[2] + kinematics.FINGERTIP_BEYOND_TCP + seq.pregrasp_clearance, z_grasp + 0.03)
    return float(np.clip(z, scene.belt_top + env.target_height[0], scene.belt_top + env.target_height[1]))


def _inside(p: np.ndarray, lo: np.ndarray, hi: np.ndarray, margin: float) -> bool:
    return bool(np.all(p[:2] >= lo[:2] - margin) and np.all(p[:2] <= hi[:2] + margin))


def _on_belt(lo: np.ndarray, hi: np.ndarray, scene: SceneConfig, margin: float = 0.01) -> bool:
    return (lo[0] >= scene.belt_x[0] + margin and hi[0] <= scene.belt_x[1] - margin
            and lo[1] >= scene.belt_y[0] + margin and hi[1] <= scene.belt_y[1] - margin)


def draw_coal(rng: np.random.Generator, target: Placed, keep_clear: np.ndarray, scene: SceneConfig,
              env: EnvConfig) -> list[Placed]:
    """Coal lumps on the belt, clear of the object and (grown by the env's margin) of the grasp points."""
    lumps: list[Placed] = []
    n = int(rng.integers(env.n_coal[0], env.n_coal[1] + 1))
    t_lo, t_hi = target.aabb()
    for _ in range(20 * n):
        if len(lumps) == n:
            break
        lump = lay_on_belt(objects.make_coal(rng), rng.uniform([scene.belt_x[0], scene.belt_y[0]],
                                                                [scene.belt_x[1], scene.belt_y[1]]),
                            float(rng.uniform(-math.pi, math.pi)), scene.belt_top)
        lo, hi = lump.aabb()
        if not _on_belt(lo, hi, scene):
            continue
        if np.all(lo[:2] <= t_hi[:2] + 0.03) and np.all(hi[:2] >= t_lo[:2] - 0.03):
            continue
        if any(_inside(p, lo, hi, env.coal_margin) for p in keep_clear):
            continue
        if any(np.all(lo[:2] <= o_hi[:2] + 0.01) and np.all(hi[:2] >= o_lo[:2] - 0.01)
               for o_lo, o_hi in (c.aabb() for c in lumps)):
            continue
        lumps.append(lump)
    return lumps


def shift_task(task: PickPlaceTask, shift: np.ndarray) -> None:
    """Move the whole task (object, coal, grasp and pre-grasp points) by ``shift`` (3,) in place."""
    task.target.pos = task.target.pos + shift
    for lump in task.coal:
        lump.pos = lump.pos + shift
    task.grasp, task.pregrasp = task.grasp + shift, task.pregrasp + shift


def propose_task(rng: np.random.Generator, kind: str, scene: SceneConfig, env: EnvConfig,
                 seq: SequenceConfig) -> PickPlaceTask | None:
    """One random pose of a new ``kind`` object with its grasp points; None if it does not fit."""
    obj = objects.make_object(kind, rng)
    if obj.grasp == Mode.SINGLE:
        arm = int(rng.integers(0, 2))
        (x0, x1), (y0, y1) = scene_lib.arm_area(scene, arm)
        placed = lay_on_belt(obj, rng.uniform([x0, y0], [x1, y1]), float(rng.uniform(-math.pi, math.pi)), scene.belt_top)
        arms: tuple[int, ...] = (arm,)
    else:
        centre = np.array([rng.uniform(scene.belt_x[0] + 0.1, scene.belt_x[1] - 0.1),
                           rng.uniform(-ROD_CENTRE_Y, ROD_CENTRE_Y)])
        yaw = math.pi / 2 + float(rng.uniform(-env.rod_max_angle, env.rod_max_angle))
        placed = lay_on_belt(obj, centre, yaw, scene.belt_top)
        arms = (0, 1)
    if not _on_belt(*placed.aabb(), scene):
        return None
    return grasp_task(placed, arms, scene, env, seq)


def grasp_task(placed: Placed, arms: tuple[int, ...], scene: SceneConfig, env: EnvConfig, seq: SequenceConfig,
               separation: float | None = None, check_reach: bool = True) -> PickPlaceTask | None:
    """The task of taking ``placed`` with ``arms``: grasp points (one arm across the width at
    the centre; two arms ``separation`` apart along a rod, by default the widest listed that
    fits) and pre-grasp points above them; None if a pre-grasp point is out of its arm's reach
    (``check_reach``; a moving belt may bring it into reach later)."""
    bases = np.array(scene.arm_bases)
    z = grasp_height(placed, scene, seq)
    grasp = np.zeros((2, 3))
    if len(arms) == 1:
        grasp[arms[0]] = [*grip_centre(placed), z]
    else:
        # sample_pick_place_task tries the listed separations in turn; start with the widest that fits the rod
        sep = separation if separation is not None else min(max(seq.rod_separations),
                                                            placed.obj.mbb.extents[0] - 2 * seq.rod_end_margin)
        grasp = rod_points(placed, sep, z)
    z_pre = pregrasp_height(placed, z, scene, env, seq)
    pregrasp = grasp.copy()
    pregrasp[:, 2] = z_pre
    for a in arms if check_reach else ():
        _, ok = kinematics.tool_down_ik(pregrasp[a] - bases[a])
        if not ok or np.linalg.norm(pregrasp[a] - bases[a]) > scene.max_reach:
            return None
    return PickPlaceTask(target=placed, coal=[], arms=tuple(arms), grasp=grasp, pregrasp=pregrasp,
                      finger_yaw=float(kinematics.wrap_angle(placed.yaw + math.pi / 2)))


def rod_separations(target: Placed, seq: SequenceConfig) -> list[float]:
    """The listed grasp separations that keep ``rod_end_margin`` from the rod's ends."""
    return [s for s in seq.rod_separations if s <= target.obj.mbb.extents[0] - 2 * seq.rod_end_margin]


def rod_points(placed: Placed, sep: float, z: float) -> np.ndarray:
    """The two grasp points ``sep`` apart along the rod's axis, centred on it, at height ``z``."""
    d = np.array([math.cos(placed.yaw), math.sin(placed.yaw), 0.0])
    pts = np.stack([placed.pos - d * sep / 2, placed.pos + d * sep / 2])
    pts[:, 2] = z
    return pts[np.argsort(pts[:, 1])]  # arm 1 (y < 0) takes the lower point
