"""Pick and place in classic MuJoCo with real contacts (SPEC 5, the paper's Algorithms 1-2).

One episode: a foreign object from the trimesh generator lies on the belt among coal lumps.
Its minimum bounding box decides one arm (block-like) or two (rod-like). The exported policy
(numpy runtime) drives the arm(s) to the pre-grasp point(s) through the position actuators,
a done agent holding still; then a scripted sequence takes over, every waypoint solved by the
analytic tool-down IK of ``kinematics``:

  align     joint-space move from the reached pose to the grasp yaw (fingers across the object)
  descend   straight down to the grasp height
  grip      close until both fingers of every gripping arm hold the object
  lift      TCP height interpolated over N steps, x and y fixed (Eq. 27-33)
  transfer  one arm: base rotation at constant radius and height, away from the other arm;
            two arms: both TCPs moved in lock step along -x at constant y and height (Eq. 34-41),
            so the grasp points keep their distance; the object lands at the mirror of its
            belt position in the placement area
  place     lower over N steps, open, retreat upwards, let the object settle

Before anything moves, the whole plan is checked: every waypoint inside the joint limits, and a
kinematic sweep with the object attached finds no contact between an arm and anything but the
object in its fingers. Poses that fail are redrawn (the count is reported). While running, a
safety check (the paper's "virtual fence") stops the arms before a command that leaves the
joint limits or brings the two arms' links within ``fence_margin``.

Success: the object ends at rest inside the placement area, was never dropped, and no arm
touched the other arm, the belt, the platform, the placement table or a coal lump.
"""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass, field

import mujoco
import numpy as np

from mjx_grasp import kinematics, objects, scene as scene_lib
from mjx_grasp.config import EnvConfig, SceneConfig, SequenceConfig
from mjx_grasp.observation import N_AGENTS, observe

PHASES = ("reach", "align", "descend", "grip", "lift", "transfer", "place", "release", "retreat", "settle")
OUTCOMES = ("success", "reach_timeout", "grip_failed", "dropped", "collision", "fence", "missed_placement",
            "not_at_rest")
OBJECT_KINDS = ("gangue", "wood", "long_wood", "rod")
FINGERS_OPEN, FINGERS_CLOSED = 0.07, 0.0
REPLAY_NOSLIP_ITERATIONS = 5
# Soft-finger contacts on the object: condim 4 adds torsional friction, so two finger pads
# resist the object pivoting about the line between them. Measured on 100 gangue episodes
# (IK reach, seed 7): point contacts (condim 3) 89 % success, 7 drops of tall lumps gripped
# above their widest section and 4 palm contacts after slip; condim 4, 98 %; condim 6, 99 %
# with more slip (44 mm against 29 mm at most).
OBJECT_CONDIM = 4
INTEGRAL_LIMIT = 0.05  # rad of set-point correction at most
PLACEMENT_PLAN_MARGIN = 0.03  # planned landing footprint this far inside the rim (objects shift a little in the grip)
PLACEMENT_RIM_WALL = 2 * scene_lib.PLACEMENT_RIM_HALF_THICKNESS
# An object in the replay touches everything that can carry, hold or hit it.
OBJECT_CONAFFINITY = (scene_lib.WORLD_BIT | scene_lib.OBJECT_BIT | scene_lib.CARRIER_BIT | scene_lib.COAL_BIT
                      | sum(scene_lib.FINGER_BITS) | sum(scene_lib.DISTAL_BITS) | sum(scene_lib.PROXIMAL_BITS))


# ------------------------------------------------------------------------------- tasks -----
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
class ReplayTask:
    target: Placed
    coal: list[Placed]
    arms: tuple[int, ...]  # gripping arms: (a,) or (0, 1)
    grasp: np.ndarray  # (2, 3) TCP grasp points (rows of idle arms unused)
    pregrasp: np.ndarray  # (2, 3) the policy's targets
    finger_yaw: float  # world yaw along which the fingers close
    redraws: int = 0  # poses rejected by the planner before this one

    @property
    def dual(self) -> bool:
        return len(self.arms) == 2


def _lay_on_belt(obj: objects.ForeignObject, xy: np.ndarray, yaw: float, top: float) -> Placed:
    rot = objects.rest_rotation(obj, yaw)
    z = top - float((obj.mesh.vertices @ rot.T)[:, 2].min())
    return Placed(obj=obj, pos=np.array([xy[0], xy[1], z]), rot=rot, yaw=yaw)


def grasp_height(placed: Placed, scene: SceneConfig, seq: SequenceConfig) -> float:
    """TCP height of the grasp: the object's middle, raised so the fingertips clear the belt
    and the palm clears the object's top."""
    lo, hi = placed.aabb()
    low = scene.belt_top + kinematics.FINGERTIP_BEYOND_TCP + seq.fingertip_clearance
    below_palm = hi[2] - kinematics.PALM_ABOVE_TCP + seq.palm_clearance
    return max(float(placed.pos[2]), low, below_palm)


def grip_centre(placed: Placed) -> np.ndarray:
    """Where the fingers should close, in (x, y): midway across the object's width along the
    closing direction (d2), so both fingers touch at once and do not shove it sideways; along
    its length (d1) at the centre of mass."""
    v = placed.obj.mesh.vertices @ placed.rot.T + placed.pos
    across = np.array([-math.sin(placed.yaw), math.cos(placed.yaw)])
    along = np.array([math.cos(placed.yaw), math.sin(placed.yaw)])
    w = v[:, :2] @ across
    mid = 0.5 * (w.min() + w.max())
    return along * (placed.pos[:2] @ along) + across * mid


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


def _draw_coal(rng: np.random.Generator, target: Placed, keep_clear: np.ndarray, scene: SceneConfig,
               env: EnvConfig) -> list[Placed]:
    """Coal lumps on the belt, clear of the object and (grown by the env's margin) of the grasp points."""
    lumps: list[Placed] = []
    n = int(rng.integers(env.n_coal[0], env.n_coal[1] + 1))
    t_lo, t_hi = target.aabb()
    for _ in range(20 * n):
        if len(lumps) == n:
            break
        lump = _lay_on_belt(objects.make_coal(rng), rng.uniform([scene.belt_x[0], scene.belt_y[0]],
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


def propose_task(rng: np.random.Generator, kind: str, scene: SceneConfig, env: EnvConfig,
                 seq: SequenceConfig) -> ReplayTask | None:
    """One random pose of a new ``kind`` object with its grasp points; None if it does not fit."""
    obj = objects.make_object(kind, rng)
    bases = np.array(scene.arm_bases)
    if obj.grasp == objects.Grasp.SINGLE:
        arm = int(rng.integers(0, 2))
        (x0, x1), (y0, y1) = scene_lib.arm_area(scene, arm)
        placed = _lay_on_belt(obj, rng.uniform([x0, y0], [x1, y1]), float(rng.uniform(-math.pi, math.pi)), scene.belt_top)
        if not _on_belt(*placed.aabb(), scene):
            return None
        z = grasp_height(placed, scene, seq)
        grasp = np.zeros((2, 3))
        grasp[arm] = [*grip_centre(placed), z]
        arms: tuple[int, ...] = (arm,)
    else:
        centre = np.array([rng.uniform(scene.belt_x[0] + 0.1, scene.belt_x[1] - 0.1), rng.uniform(-0.1, 0.1)])
        yaw = math.pi / 2 + float(rng.uniform(-env.rod_max_angle, env.rod_max_angle))
        placed = _lay_on_belt(obj, centre, yaw, scene.belt_top)
        if not _on_belt(*placed.aabb(), scene):
            return None
        z = grasp_height(placed, scene, seq)
        # separations are tried widest first by plan(); start with the widest that fits the rod
        sep = min(max(seq.rod_separations), obj.mbb.extents[0] - 2 * seq.rod_end_margin)
        grasp = _rod_points(placed, sep, z)
        arms = (0, 1)
    z_pre = pregrasp_height(placed, z, scene, env, seq)
    pregrasp = grasp.copy()
    pregrasp[:, 2] = z_pre
    for a in arms:
        _, ok = kinematics.tool_down_ik(pregrasp[a] - bases[a])
        if not ok or np.linalg.norm(pregrasp[a] - bases[a]) > scene.max_reach:
            return None
    return ReplayTask(target=placed, coal=[], arms=arms, grasp=grasp, pregrasp=pregrasp,
                      finger_yaw=float(kinematics.wrap_angle(placed.yaw + math.pi / 2)))


def _rod_points(placed: Placed, sep: float, z: float) -> np.ndarray:
    d = np.array([math.cos(placed.yaw), math.sin(placed.yaw), 0.0])
    pts = np.stack([placed.pos - d * sep / 2, placed.pos + d * sep / 2])
    pts[:, 2] = z
    return pts[np.argsort(pts[:, 1])]  # arm 1 (y < 0) takes the lower point


def sample_task(rng: np.random.Generator, kind: str, scene: SceneConfig = SceneConfig(), env: EnvConfig = EnvConfig(),
                seq: SequenceConfig = SequenceConfig()) -> tuple[ReplayTask, "Plan"]:
    """A task whose whole plan is kinematically feasible and collision-free, and that plan.

    Raises RuntimeError if ``seq.plan_tries`` poses in a row fail (a scene that cannot work)."""
    if kind not in OBJECT_KINDS:
        raise ValueError(f"unknown object kind {kind!r}; choose from {OBJECT_KINDS}")
    redraws = 0
    for _ in range(seq.plan_tries):
        task = propose_task(rng, kind, scene, env, seq)
        if task is not None:
            task.coal = _draw_coal(rng, task.target, np.concatenate([task.grasp[list(task.arms)]]), scene, env)
            world = ReplayWorld(task, scene, env)
            separations = [s for s in seq.rod_separations
                           if s <= task.target.obj.mbb.extents[0] - 2 * seq.rod_end_margin] if task.dual else [None]
            for sep in separations:
                if sep is not None:
                    task.grasp = _rod_points(task.target, sep, task.grasp[0, 2])
                    task.pregrasp[:, :2] = task.grasp[:, :2]
                    if not all(kinematics.tool_down_ik(task.pregrasp[a] - world.bases[a])[1] for a in task.arms):
                        continue
                    world = ReplayWorld(task, scene, env)
                plan = make_plan(world, world.home_q.copy(), seq)
                if plan is not None and world.plan_is_clear(plan):
                    task.redraws = redraws
                    return task, plan
        redraws += 1
    raise RuntimeError(f"no feasible {kind} pose in {seq.plan_tries} draws")


# ------------------------------------------------------------------------------- world -----
class ReplayWorld:
    """The replay scene of one task: the reaching scene plus the object (a free convex mesh
    with its material's density) and the coal lumps (static convex meshes)."""

    def __init__(self, task: ReplayTask, scene: SceneConfig = SceneConfig(), env: EnvConfig = EnvConfig()) -> None:
        self.task, self.scene, self.env = task, scene, env
        spec = scene_lib.build_spec(scene, env)
        # Grasping: elliptic friction cones plus MuJoCo's no-slip solver pass keep a held object
        # from creeping out of the soft contacts. Measured on 12 episodes each: pyramidal cones
        # dropped most wood blocks; elliptic cones with impratio 10 dropped every rod (it rolled
        # out about its own axis); elliptic, impratio 1, 5 no-slip iterations dropped none.
        spec.option.cone = mujoco.mjtCone.mjCONE_ELLIPTIC
        spec.option.noslip_iterations = REPLAY_NOSLIP_ITERATIONS
        t = task.target
        body = objects.add_to_spec(spec, t.obj, "object", t.pos, t.quat, free=True, contype=scene_lib.OBJECT_BIT,
                                   conaffinity=OBJECT_CONAFFINITY)
        body.geoms[0].condim = OBJECT_CONDIM
        for i, c in enumerate(task.coal):
            objects.add_to_spec(spec, c.obj, f"lump{i}", c.pos, c.quat, free=False, rgba=(0.06, 0.06, 0.07, 1.0),
                                contype=scene_lib.COAL_BIT, conaffinity=scene_lib.OBJECT_BIT)
        # the keyframe stores the old qpos size: rewrite it with the object's free joint
        key = spec.keys[0]
        key.qpos = list(key.qpos) + [*t.pos, *t.quat]
        self.model = spec.compile()
        m = self.model
        self.data = mujoco.MjData(m)
        self.scratch = mujoco.MjData(m)  # for the planner's sweep and the fence's look-ahead
        self.index = scene_lib.SceneIndex.of(m)
        self.bases = np.array(scene.arm_bases)
        self.home_q = np.tile(kinematics.apply_tool_down(np.array(env.home_pose)), (N_AGENTS, 1))
        gid = lambda name: mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, name)  # noqa: E731
        self.object_geom = gid("object")
        self.object_body = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, "object")
        self.object_qpos = m.jnt_qposadr[mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, "object")]
        self.finger_geoms = np.array([[gid(f"{p}finger_left"), gid(f"{p}finger_right")] for p in scene_lib.ARM_PREFIXES])
        self.arm_collision_geoms = [
            np.array([g for g in range(m.ngeom) if self.index.geom_arm[g] == a and m.geom_contype[g] | m.geom_conaffinity[g]])
            for a in range(N_AGENTS)]
        act = self.index.arm_act.ravel()
        # kv / kp of each arm joint's position servo (biasprm holds -kp, -kv)
        self.servo_lead = m.actuator_biasprm[act, 2] / m.actuator_biasprm[act, 1]
        mujoco.mj_resetDataKeyframe(m, self.data, 0)
        mujoco.mj_forward(m, self.data)

    # -- contacts ------------------------------------------------------------------------
    def arm_collisions(self, d: mujoco.MjData, fingers_on_object: bool = True) -> list[str]:
        """Penetrating contacts of an arm with anything: the other arm, the belt, the platform,
        the placement table, a coal lump, or the object. Fingers on the object are expected
        while grasping (``fingers_on_object``); any other link on it never is."""
        out = []
        arm_of = self.index.geom_arm
        m = self.model
        fingers = set(self.finger_geoms.ravel().tolist())
        for c in d.contact[: d.ncon]:
            if c.dist >= -1e-3:
                continue
            g1, g2 = int(c.geom1), int(c.geom2)
            a1, a2 = arm_of[g1], arm_of[g2]
            if a1 < 0 and a2 < 0:
                continue
            other = g2 if a1 >= 0 else g1
            mine = g1 if a1 >= 0 else g2
            if other == self.object_geom and mine in fingers and fingers_on_object:
                continue
            out.append(f"{mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_GEOM, mine)}-"
                       f"{mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_GEOM, other)}")
        return out

    def object_contacts(self, d: mujoco.MjData, below: float = 1e-3) -> set[str]:
        """Names of the geoms the object touches (contact distance below ``below``)."""
        names = set()
        for c in d.contact[: d.ncon]:
            if self.object_geom in (c.geom1, c.geom2) and c.dist < below:
                other = c.geom2 if c.geom1 == self.object_geom else c.geom1
                names.add(mujoco.mj_id2name(self.model, mujoco.mjtObj.mjOBJ_GEOM, int(other)))
        return names

    def holding(self, d: mujoco.MjData, arms: tuple[int, ...]) -> bool:
        touching = self.object_contacts(d)
        return all(mujoco.mj_id2name(self.model, mujoco.mjtObj.mjOBJ_GEOM, int(g)) in touching
                   for a in arms for g in self.finger_geoms[a])

    def arm_distance(self, q: np.ndarray, limit: float) -> float:
        """Smallest distance between the two arms' collision geoms at joint angles ``q`` (2, 6),
        capped at ``limit`` (the fence's look-ahead, on a scratch copy of the state)."""
        m, d = self.model, self.scratch
        d.qpos[:] = self.data.qpos
        d.qpos[self.index.arm_qpos.ravel()] = q.ravel()
        mujoco.mj_kinematics(m, d)
        best = limit
        for g1 in self.arm_collision_geoms[0]:
            for g2 in self.arm_collision_geoms[1]:
                best = min(best, mujoco.mj_geomDistance(m, d, int(g1), int(g2), best, None))
        return best

    # -- the planner's sweep ---------------------------------------------------------------
    def plan_is_clear(self, plan: "Plan") -> bool:
        """Kinematic sweep of the scripted part with the object attached to the gripper:
        no arm contact with anything but the held object, no object contact with the platform,
        the coal or the placement rim on the way."""
        m, d = self.model, self.scratch
        t = self.task.target
        lead = self.task.arms[0]
        d.qpos[:] = self.data.qpos
        d.qpos[self.index.arm_qpos.ravel()] = plan.q[plan.attached_from].ravel()
        mujoco.mj_kinematics(m, d)
        tcp0 = _site_pose(d, self.index.tcp_site[lead])
        obj0 = np.eye(4)
        obj0[:3, :3], obj0[:3, 3] = t.rot, t.pos
        rel = np.linalg.inv(tcp0) @ obj0
        qpos = self.index.arm_qpos.ravel()
        for k in range(len(plan.q)):
            d.qpos[qpos] = plan.q[k].ravel()
            d.qpos[self.index.finger_qpos] = plan.fingers[k][:, None]
            if plan.attached_from <= k < plan.attached_until:
                mujoco.mj_kinematics(m, d)
                pose = _site_pose(d, self.index.tcp_site[lead]) @ rel
                quat = np.zeros(4)
                mujoco.mju_mat2Quat(quat, pose[:3, :3].ravel())
                d.qpos[self.object_qpos: self.object_qpos + 7] = [*pose[:3, 3], *quat]
            mujoco.mj_kinematics(m, d)
            mujoco.mj_collision(m, d)
            if self.arm_collisions(d, fingers_on_object=plan.phase[k] >= PHASES.index("descend")):
                return False
            if k == plan.attached_until - 1 and not self.inside_placement(d, margin=PLACEMENT_PLAN_MARGIN):
                return False  # it would land on the rim or outside
            if plan.attached_from + 1 <= k < plan.attached_until - 1:
                hits = {n for n in self.object_contacts(d, below=-1e-3) if not n.startswith(("arm1_finger", "arm2_finger"))}
                if hits:
                    return False
        return True

    def inside_placement(self, d: mujoco.MjData, margin: float = 0.0) -> bool:
        """The object's hull lies within the placement area's rim (footprint only)."""
        rot = d.xmat[self.object_body].reshape(3, 3)
        v = self.task.target.obj.mesh.vertices @ rot.T + d.xpos[self.object_body]
        s = self.scene
        rim = PLACEMENT_RIM_WALL + margin
        return bool(v[:, 0].min() >= s.placement_x[0] + rim and v[:, 0].max() <= s.placement_x[1] - rim
                    and v[:, 1].min() >= s.belt_y[0] + rim and v[:, 1].max() <= s.belt_y[1] - rim)


def _site_pose(d: mujoco.MjData, site: int) -> np.ndarray:
    t = np.eye(4)
    t[:3, :3] = d.site_xmat[site].reshape(3, 3)
    t[:3, 3] = d.site_xpos[site]
    return t


# -------------------------------------------------------------------------------- plan -----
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
    slowdown: np.ndarray  # (K,) duration factor of each step: segments ease in and out


def wrist3_branches(r0: float, yaw: float) -> np.ndarray:
    """Every wrist3 angle inside the joint limits that closes the fingers along ``yaw``."""
    lo, hi = kinematics.JOINT_LIMITS[5]
    base = r0 + math.pi - yaw
    ks = np.arange(np.ceil((lo - base) / math.pi), np.floor((hi - base) / math.pi) + 1)
    return base + ks * math.pi


def _ik_path(points: np.ndarray, base: np.ndarray, q_prev: np.ndarray, yaw: float | None = None,
             wrist3: float | None = None) -> np.ndarray | None:
    """Tool-down IK along (K, 3) world points, continuous in every joint.

    ``yaw`` keeps the fingers' world direction fixed, on the wrist3 branch continuous with
    ``q_prev`` (a gripper never flips half a turn mid-move); ``wrist3`` keeps the joint fixed
    instead. None if a point is out of reach or a joint leaves its limits."""
    out = np.zeros((len(points), 6))
    q_ref = q_prev
    for k, p in enumerate(points):
        q, ok = kinematics.tool_down_ik(p - base)
        if not ok:
            return None
        out[k] = kinematics.unwrap_near(q, q_ref, joints=(0, 3))
        q_ref = out[k]
    if yaw is not None:
        branch = out[:, 0] + math.pi - yaw  # wrist3 up to a multiple of pi
        out[:, 5] = branch + math.pi * np.round((q_prev[5] - branch[0]) / math.pi)
    else:
        out[:, 5] = q_prev[5] if wrist3 is None else wrist3
    if not all(kinematics.within_limits(q) for q in out):
        return None
    return out


def _lerp(a: np.ndarray, b: np.ndarray, n: int) -> np.ndarray:
    """n points from a (exclusive) to b (inclusive): the paper's r_i = i / N, i = 1..N."""
    a, b = np.asarray(a, float), np.asarray(b, float)
    r = (np.arange(1, n + 1) / n).reshape((n,) + (1,) * max(a.ndim, 1))
    return (1 - r) * a + r * b


def make_plan(world: ReplayWorld, q_reached: np.ndarray, seq: SequenceConfig) -> Plan | None:
    """The scripted sequence from the reached joint angles (2, 6), or None if infeasible.

    The wrist3 branch is chosen once, at the align move, nearest the reached angle among those
    that keep the whole sequence inside the joint limits."""
    options = []
    for a in world.task.arms:
        q, ok = kinematics.tool_down_ik(world.task.pregrasp[a] - world.bases[a])
        if not ok:
            return None
        r0 = kinematics.unwrap_near(q, q_reached[a], joints=(0,))[0]
        r5 = wrist3_branches(r0, world.task.finger_yaw)
        options.append(r5[np.argsort(np.abs(r5 - q_reached[a, 5]))])
    for choice in itertools.product(*options):
        plan = _plan_with(world, q_reached, seq, dict(zip(world.task.arms, choice)))
        if plan is not None:
            return plan
    return None


def _plan_with(world: ReplayWorld, q_reached: np.ndarray, seq: SequenceConfig, align_wrist3: dict[int, float]) -> Plan | None:
    task = world.task
    arms, bases, n = task.arms, world.bases, seq.interp_steps
    segs_q: list[np.ndarray] = []
    segs_f: list[np.ndarray] = []
    segs_p: list[int] = []

    def add(q_arms: dict[int, np.ndarray], fingers: float | np.ndarray, phase: str) -> None:
        k = len(next(iter(q_arms.values())))
        q = np.repeat((segs_q[-1][-1] if segs_q else q_reached)[None], k, 0).copy()
        for a, qa in q_arms.items():
            q[:, a] = qa
        f = np.full((k, N_AGENTS), FINGERS_OPEN)
        f[:, list(arms)] = np.broadcast_to(np.asarray(fingers, float).reshape(-1), (k,))[:, None]
        segs_q.append(q)
        segs_f.append(f)
        segs_p.extend([PHASES.index(phase)] * k)

    def last(a: int) -> np.ndarray:
        return segs_q[-1][-1, a] if segs_q else q_reached[a]

    # align: to the pre-grasp point with the grasp yaw
    align = {}
    for a in arms:
        q_start = q_reached[a].copy()
        q_start[5] = align_wrist3[a]  # picks the branch; the move itself starts at q_reached
        q = _ik_path(task.pregrasp[a][None], bases[a], q_start, yaw=task.finger_yaw)
        if q is None:
            return None
        align[a] = _lerp(q_reached[a], q[0], seq.align_steps)
    add(align, FINGERS_OPEN, "align")
    down = {}
    for a in arms:
        q = _ik_path(_lerp(task.pregrasp[a], task.grasp[a], seq.descend_steps), bases[a], last(a), yaw=task.finger_yaw)
        if q is None:
            return None
        down[a] = q
    add(down, FINGERS_OPEN, "descend")
    add({a: np.repeat(last(a)[None], seq.grip_max_steps, 0) for a in arms},
        np.r_[_lerp(np.array(FINGERS_OPEN), np.array(FINGERS_CLOSED), min(10, seq.grip_max_steps)).ravel(),
              np.full(seq.grip_max_steps - min(10, seq.grip_max_steps), FINGERS_CLOSED)], "grip")
    attached_from = sum(len(s) for s in segs_q)
    up = {}
    top = task.grasp.copy()
    top[:, 2] += seq.lift_height
    for a in arms:
        q = _ik_path(_lerp(task.grasp[a], top[a], n), bases[a], last(a), yaw=task.finger_yaw)
        if q is None:
            return None
        up[a] = q
    add(up, FINGERS_CLOSED, "lift")
    turn = {}
    if task.dual:
        shift = np.array([-(task.grasp[0, 0] + task.grasp[1, 0]), 0.0, 0.0])  # centre x -> -x
        ends = top + shift
        for a in arms:
            q = _ik_path(_lerp(top[a], ends[a], n), bases[a], last(a), yaw=task.finger_yaw)
            if q is None:
                return None
            turn[a] = q
    else:
        a = arms[0]
        rel = top[a] - bases[a]
        radius, phi0 = math.hypot(rel[0], rel[1]), math.atan2(rel[1], rel[0])
        phi1 = math.atan2(rel[1], -rel[0])  # the mirror point x -> -x, same radius and height
        # swing on the side away from the other arm: arm 1 (y < 0) clockwise, arm 2 anticlockwise
        if a == 0:
            phi1 = phi1 - 2 * math.pi if phi1 > phi0 else phi1
        else:
            phi1 = phi1 + 2 * math.pi if phi1 < phi0 else phi1
        phis = _lerp(np.array(phi0), np.array(phi1), n).ravel()
        pts = np.stack([bases[a][0] + radius * np.cos(phis), bases[a][1] + radius * np.sin(phis),
                        np.full(n, top[a][2])], -1)
        ends = top.copy()
        ends[a] = pts[-1]
        q = _ik_path(pts, bases[a], last(a), wrist3=float(last(a)[5]))
        if q is None:
            return None
        turn[a] = q
    add(turn, FINGERS_CLOSED, "transfer")
    low = ends.copy()
    low[:, 2] = task.grasp[:, 2] + seq.place_clearance
    yaw_now = {a: kinematics.finger_yaw(last(a)) for a in arms}
    place = {}
    for a in arms:
        q = _ik_path(_lerp(ends[a], low[a], n), bases[a], last(a), yaw=yaw_now[a])
        if q is None:
            return None
        place[a] = q
    add(place, FINGERS_CLOSED, "place")
    add({a: np.repeat(last(a)[None], seq.open_steps, 0) for a in arms},
        _lerp(np.array(FINGERS_CLOSED), np.array(FINGERS_OPEN), seq.open_steps).ravel(), "release")
    attached_until = sum(len(s) for s in segs_q)
    away = low.copy()
    away[:, 2] += seq.retreat_height
    back = {}
    for a in arms:
        q = _ik_path(_lerp(low[a], away[a], seq.retreat_steps), bases[a], last(a), yaw=yaw_now[a])
        if q is None:
            return None
        back[a] = q
    add(back, FINGERS_OPEN, "retreat")
    add({a: np.repeat(last(a)[None], seq.settle_steps, 0) for a in arms}, FINGERS_OPEN, "settle")
    q_all = np.concatenate(segs_q)
    tcp = np.zeros(q_all.shape[:2] + (3,))
    for a in range(N_AGENTS):
        base = np.eye(4)
        base[:3, 3] = bases[a]
        for k in range(len(q_all)):
            tcp[k, a] = kinematics.forward_kinematics(q_all[k, a], base)[1][:3, 3]
    phase = np.array(segs_p)
    return Plan(q=q_all, fingers=np.concatenate(segs_f), phase=phase, tcp=tcp,
                attached_from=attached_from, attached_until=attached_until, slowdown=_ease(phase))


EASE_STEPS = 4  # steps at each end of a segment that take longer (up to 3x), so the motion
#                 starts and stops gently: the servos then track the waypoints within a millimetre


def _ease(phase: np.ndarray) -> np.ndarray:
    out = np.ones(len(phase))
    edges = np.r_[0, np.flatnonzero(np.diff(phase)) + 1, len(phase)]
    for start, end in zip(edges[:-1], edges[1:]):
        j = np.arange(end - start)
        out[start:end] += 2 * (np.maximum(0, 1 - j / EASE_STEPS) + np.maximum(0, 1 - (end - start - 1 - j) / EASE_STEPS))
    return out


# ----------------------------------------------------------------------------- episode -----
@dataclass
class EpisodeLog:
    """Per control step: phase, measured joint angles (2, 6), TCP positions (2, 3), and the
    object's centre; what the plots and the tests read."""

    phase: list[int] = field(default_factory=list)
    q: list[np.ndarray] = field(default_factory=list)
    tcp: list[np.ndarray] = field(default_factory=list)
    object_pos: list[np.ndarray] = field(default_factory=list)

    def arrays(self) -> dict[str, np.ndarray]:
        return {"phase": np.array(self.phase), "q": np.array(self.q), "tcp": np.array(self.tcp),
                "object_pos": np.array(self.object_pos)}


@dataclass
class EpisodeResult:
    kind: str
    grasp: str  # single | dual
    outcome: str  # one of OUTCOMES
    reach_steps: int
    total_steps: int
    detail: str = ""
    redraws: int = 0
    max_slip: float = 0.0  # m the object moved in the gripper while carried
    sim_time: float = 0.0  # simulated seconds
    log: EpisodeLog | None = None

    @property
    def success(self) -> bool:
        return self.outcome == "success"

    def summary(self) -> dict:
        return {"kind": self.kind, "grasp": self.grasp, "outcome": self.outcome, "success": self.success,
                "reach_steps": self.reach_steps, "total_steps": self.total_steps, "detail": self.detail,
                "redraws": self.redraws, "max_slip_mm": round(1000 * self.max_slip, 1), "sim_time_s": round(self.sim_time, 2)}


class FenceStop(Exception):
    """The safety check refused a command (joint limits or the arms too close)."""


class Episode:
    """Runs one task in the replay world: the policy's reach, then the plan, under the fence."""

    def __init__(self, world: ReplayWorld, policy, seq: SequenceConfig = SequenceConfig(),
                 noise: float = 0.0, rng: np.random.Generator | None = None, frame_callback=None) -> None:
        self.world, self.policy, self.seq = world, policy, seq
        self.noise = noise
        self.rng = rng if rng is not None else np.random.default_rng(0)
        self.frame_callback = frame_callback
        self.log = EpisodeLog()
        self.collisions: list[str] = []
        self.q_cmd = world.home_q.copy()
        self.max_slip = 0.0  # how far the object moved in the gripper while carried
        self.integral = np.zeros_like(self.q_cmd)
        self.sim_time = 0.0
        self.finger_cmd = np.full(N_AGENTS, FINGERS_OPEN)

    # -- one control step -----------------------------------------------------------------
    def fence(self, q_cmd: np.ndarray) -> None:
        for a in range(N_AGENTS):
            if not kinematics.within_limits(q_cmd[a]):
                raise FenceStop(f"arm{a + 1} command leaves its joint limits")
        dist = self.world.arm_distance(q_cmd, self.seq.fence_margin)
        if dist < self.seq.fence_margin:
            raise FenceStop(f"arms would come within {dist * 1000:.0f} mm of each other")

    def control(self, q_cmd: np.ndarray, fingers: np.ndarray, phase: str, slowdown: float = 1.0) -> None:
        """Check the command, move to it, log the result.

        The set-point is ramped linearly from the last command. In the reach the move then
        blocks until the joints settle (the policy's step semantics); in the scripted phases the
        ramp lasts long enough to keep every joint below ``script_joint_speed`` and the next
        step follows without stopping, so a held object is carried smoothly."""
        self.fence(q_cmd)
        w, d = self.world, self.world.data
        q_from = self.q_cmd
        self.q_cmd = q_cmd.copy()
        self.finger_cmd = np.asarray(fingers, float).copy()
        d.ctrl[w.index.finger_act[:, 0]] = self.finger_cmd
        d.ctrl[w.index.finger_act[:, 1]] = self.finger_cmd
        arm_qpos, arm_act = w.index.arm_qpos.ravel(), w.index.arm_act.ravel()
        settle = phase == "reach"
        ramp = self.seq.control_substeps
        if not settle:
            seconds = float(np.max(np.abs(q_cmd - q_from))) / self.seq.script_joint_speed
            ramp = int(math.ceil(slowdown * max(ramp, seconds / w.model.opt.timestep)))
        # velocity feed-forward: a position servo with damping kv lags a ramp by kv/kp * velocity
        velocity = ((q_cmd - q_from) / (ramp * w.model.opt.timestep)).ravel()
        for n in range(1, (self.seq.max_substeps if settle else ramp) + 1):
            moving = n < ramp
            d.ctrl[arm_act] = (q_from + (q_cmd - q_from) * min(1.0, n / ramp)).ravel() + (
                w.servo_lead * velocity if moving else 0.0) + self.integral.ravel()
            mujoco.mj_step(w.model, d)
            if settle and n >= ramp and n % 5 == 0:
                if np.max(np.abs(d.qpos[arm_qpos] - self.q_cmd.ravel())) < self.seq.settle_tolerance:
                    break
        self.sim_time = d.time
        # integral action of the joint controller: the set-point drifts to cancel steady errors
        # under load (a held object's weight, two arms sharing a rod), as an industrial
        # controller's payload compensation does
        err = self.q_cmd - d.qpos[w.index.arm_qpos]
        self.integral = np.clip(self.integral + self.seq.integral_gain * err, -INTEGRAL_LIMIT, INTEGRAL_LIMIT)
        # fingers may touch the object from the descent on (straddling it, holding it, letting go)
        hits = w.arm_collisions(d, fingers_on_object=PHASES.index(phase) >= PHASES.index("descend"))
        if hits:
            self.collisions.extend(f"{phase}: {h}" for h in hits)
        self.log.phase.append(PHASES.index(phase))
        self.log.q.append(d.qpos[w.index.arm_qpos].copy())
        self.log.tcp.append(d.site_xpos[w.index.tcp_site].copy())
        self.log.object_pos.append(d.xpos[w.object_body].copy())
        if self.frame_callback is not None:
            self.frame_callback(w.model, d)

    # -- the reach ------------------------------------------------------------------------
    def reach(self) -> tuple[bool, int]:
        """The policy drives the arms to the pre-grasp points; True once every targeted agent
        held its point for the hold rule's steps."""
        w, d, env = self.world, self.world.data, self.world.env
        rcfg = env.reward
        targets = w.task.pregrasp.copy()
        has_target = np.zeros(N_AGENTS, bool)
        has_target[list(w.task.arms)] = True
        for a in range(N_AGENTS):
            if not has_target[a]:  # the idle arm: its own TCP, it is done from the start
                targets[a] = d.site_xpos[w.index.tcp_site[a]]
        done = ~has_target
        hold = np.zeros(N_AGENTS, int)
        step = self.policy.step_size
        for k in range(env.episode_length):
            obs = observe(d.xanchor[w.index.arm_joint_ids], d.site_xpos[w.index.tcp_site], targets, done, np)
            q_new = self.q_cmd.copy()
            for a in range(N_AGENTS):
                if done[a]:
                    continue  # a done agent holds still
                act = np.clip(self.policy.act(a, obs[a]), env.action_low, env.action_high)
                if self.noise > 0:
                    act = act + self.rng.normal(0.0, self.noise, act.shape)
                q_a = np.clip(self.q_cmd[a] + step * act, kinematics.JOINT_LIMITS[:, 0], kinematics.JOINT_LIMITS[:, 1])
                q_new[a] = kinematics.apply_tool_down(q_a)
            self.control(q_new, self.finger_cmd, "reach")
            dist = np.linalg.norm(targets - d.site_xpos[w.index.tcp_site], axis=-1)
            hold = np.where(dist <= rcfg.done_radius, hold + 1, 0)
            done = done | (hold >= rcfg.done_hold_steps)
            if done.all():
                return True, k + 1
        return False, env.episode_length

    # -- the whole episode ----------------------------------------------------------------
    def reach_by_ik(self) -> tuple[bool, int]:
        """Diagnostic stand-in for the policy: joint-space moves straight to the IK solution of
        each pre-grasp point (separates the policy's failures from the script's)."""
        w = self.world
        q_goal = self.q_cmd.copy()
        for a in w.task.arms:
            q, ok = kinematics.tool_down_ik(w.task.pregrasp[a] - w.bases[a])
            if not ok:
                return False, 0
            q_goal[a] = kinematics.unwrap_near(q, self.q_cmd[a])
        for q in _lerp(self.q_cmd, q_goal, 40):
            self.control(q, self.finger_cmd, "reach")
        return True, 0

    def run(self, reach: str = "policy", plan_hook=None) -> EpisodeResult:
        """The whole episode. ``reach``: "policy" (the trained actors) or "ik" (diagnostic).
        ``plan_hook(plan) -> plan`` may edit the scripted plan (tests force failures with it)."""
        w, seq = self.world, self.seq
        task = w.task
        kind = task.target.obj.kind
        grasp = "dual" if task.dual else "single"

        def result(outcome: str, reach_steps: int, detail: str = "") -> EpisodeResult:
            return EpisodeResult(kind=kind, grasp=grasp, outcome=outcome, reach_steps=reach_steps,
                                 total_steps=len(self.log.phase), detail=detail, redraws=task.redraws,
                                 max_slip=self.max_slip, sim_time=self.sim_time, log=self.log)

        try:
            reached, reach_steps = self.reach() if reach == "policy" else self.reach_by_ik()
        except FenceStop as e:
            return result("fence", len(self.log.phase), f"reach: {e}")
        if not reached:
            return result("reach_timeout", reach_steps)
        if self.collisions:
            return result("collision", reach_steps, self.collisions[0])
        plan = make_plan(w, self.q_cmd.copy(), seq)
        if plan is None:
            return result("fence", reach_steps, "no joint-limit-safe plan from the reached pose")
        if plan_hook is not None:
            plan = plan_hook(plan)
        obj_in_grip = None
        lost = 0
        grip_ok_steps = 0
        k = 0
        try:
            while k < len(plan.q):
                phase = PHASES[plan.phase[k]]
                self.control(plan.q[k], plan.fingers[k], phase, plan.slowdown[k])
                d = w.data
                if self.collisions:  # the first thing that went wrong is the one reported
                    return result("collision", reach_steps, self.collisions[0])
                if phase == "grip":
                    grip_ok_steps = grip_ok_steps + 1 if w.holding(d, task.arms) else 0
                    if grip_ok_steps >= seq.grip_settle_steps:
                        k = plan.attached_from  # the fingers hold: go on to the lift
                        lead = task.arms[0]
                        obj_in_grip = np.linalg.inv(_site_pose(d, w.index.tcp_site[lead]))[:3] @ np.r_[d.xpos[w.object_body], 1]
                        continue
                    if k + 1 == plan.attached_from:
                        return result("grip_failed", reach_steps, f"fingers did not hold after {seq.grip_max_steps} steps")
                elif plan.attached_from <= k < plan.attached_until and phase != "release":
                    lead = task.arms[0]
                    now = np.linalg.inv(_site_pose(d, w.index.tcp_site[lead]))[:3] @ np.r_[d.xpos[w.object_body], 1]
                    slip = float(np.linalg.norm(now - obj_in_grip))
                    lost = 0 if w.holding(d, task.arms) else lost + 1
                    self.max_slip = max(self.max_slip, slip)
                    if lost >= seq.lost_contact_steps:
                        return result("dropped", reach_steps, f"{phase}: the fingers lost the object")
                    if slip > seq.drop_distance:
                        return result("dropped", reach_steps, f"{phase}: object moved {slip * 1000:.0f} mm in the gripper")
                k += 1
        except FenceStop as e:
            return result("fence", reach_steps, f"{PHASES[plan.phase[k]]}: {e}")
        outcome, detail = self.judge_placement()
        return result(outcome, reach_steps, detail)

    def judge_placement(self) -> tuple[str, str]:
        """Inside the placement area's rim, resting on its table, and still."""
        w, d, scene = self.world, self.world.data, self.world.scene
        t = w.task.target
        rot = d.xmat[w.object_body].reshape(3, 3)
        v = t.obj.mesh.vertices @ rot.T + d.xpos[w.object_body]
        if not w.inside_placement(d, margin=-1e-3):
            return "missed_placement", f"object at {np.round(d.xpos[w.object_body], 3).tolist()}"
        if abs(v[:, 2].min() - scene.belt_top) > 0.01:
            return "missed_placement", f"object bottom {v[:, 2].min():.3f} m, table top {scene.belt_top:.3f} m"
        speed = float(np.linalg.norm(d.cvel[w.object_body][3:]))
        if speed > self.seq.rest_speed:
            return "not_at_rest", f"object still moving at {speed:.3f} m/s"
        return "success", ""


def run_episode(policy, kind: str, rng: np.random.Generator, seq: SequenceConfig = SequenceConfig(),
                scene: SceneConfig = SceneConfig(), env: EnvConfig = EnvConfig(), noise: float = 0.0,
                frame_callback=None, reach: str = "policy") -> EpisodeResult:
    """Draw a task of ``kind``, build its world and run the whole sequence."""
    if reach not in ("policy", "ik"):
        raise ValueError(f"reach must be 'policy' or 'ik', got {reach!r}")
    task, _ = sample_task(rng, kind, scene, env, seq)
    world = ReplayWorld(task, scene, env)
    return Episode(world, policy, seq, noise, rng, frame_callback).run(reach)
