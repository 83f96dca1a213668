"""The pick-and-place world: the reaching scene plus a task's object and coal, with real contacts.

The object is a free convex mesh with its material's density; the coal lumps are static
convex meshes. The contact and solver settings that make a grip hold are explained, with the
measurements that chose them, in docs/pick_place_physics.md.
"""

from __future__ import annotations

import mujoco
import numpy as np

from mjx_grasp import kinematics, objects
from mjx_grasp import scene as scene_lib
from mjx_grasp.config import EnvConfig, SceneConfig
from mjx_grasp.observation import N_AGENTS
from mjx_grasp.pick_place.task import PickPlaceTask

FINGERS_OPEN, FINGERS_CLOSED = 0.07, 0.0  # finger actuator targets
# Elliptic friction cones plus MuJoCo's no-slip pass keep a held object from creeping out of
# the soft contacts (docs/pick_place_physics.md).
NOSLIP_ITERATIONS = 5
# Soft-finger contacts on the object: condim 4 adds torsional friction, so two finger pads
# resist the object pivoting about the line between them (docs/pick_place_physics.md).
OBJECT_CONDIM = 4
# An object in the pick-and-place world touches everything that can carry, hold or hit it.
OBJECT_CONAFFINITY = (scene_lib.WORLD_BIT | scene_lib.OBJECT_BIT | scene_lib.CARRIER_BIT | scene_lib.COAL_BIT
                      | sum(scene_lib.FINGER_BITS) | sum(scene_lib.DISTAL_BITS) | sum(scene_lib.PROXIMAL_BITS))
PLACEMENT_RIM_WALL = 2 * scene_lib.PLACEMENT_RIM_HALF_THICKNESS
BELT_JOINT = "belt"  # the moving belt slab's slide joint
BELT_UPSTREAM = 8.0  # m of slab upstream of the cell: 40 s at 0.2 m/s
BELT_DRIVE_GAIN = 2e4  # N s/m of the belt's velocity servo: a 0.2 t slab follows its speed within ~10 ms


class PickPlaceWorld:
    """The pick-and-place scene of one task: the reaching scene plus the object (a free convex mesh
    with its material's density) and the coal lumps (static convex meshes).

    With ``belt_speed`` > 0 (m/s) the belt runs: its slab slides along +y on a joint that a
    velocity servo drives, the coal lumps are fixed to the slab, and the object rides it by
    contact friction alone. The slab reaches ``BELT_UPSTREAM`` m upstream of the cell, so
    whatever rode it stays over it for that far."""

    def __init__(self, task: PickPlaceTask, scene: SceneConfig = SceneConfig(),
                 env: EnvConfig = EnvConfig(), belt_speed: float = 0.0) -> None:
        self.task, self.scene, self.env, self.belt_speed = task, scene, env, float(belt_speed)
        spec = scene_lib.build_spec(scene, env)
        spec.option.cone = mujoco.mjtCone.mjCONE_ELLIPTIC
        spec.option.noslip_iterations = NOSLIP_ITERATIONS
        t = task.target
        key = spec.keys[0]
        qpos0, ctrl0 = list(key.qpos), list(key.ctrl)
        coal_parent = None
        if self.belt_speed > 0:
            coal_parent = _driven_belt(spec, scene)
            qpos0, ctrl0 = qpos0 + [0.0], ctrl0 + [self.belt_speed]
        body = objects.add_to_spec(spec, t.obj, "object", t.pos, t.quat, free=True, contype=scene_lib.OBJECT_BIT,
                                   conaffinity=OBJECT_CONAFFINITY)
        body.geoms[0].condim = OBJECT_CONDIM
        for i, c in enumerate(task.coal):
            objects.add_to_spec(spec, c.obj, f"lump{i}", c.pos, c.quat, free=False, rgba=(0.06, 0.06, 0.07, 1.0),
                                contype=scene_lib.COAL_BIT, conaffinity=scene_lib.OBJECT_BIT, parent=coal_parent)
        # the keyframe stores the old qpos size: rewrite it with the belt's joint and the object's free joint
        key.qpos = qpos0 + [*t.pos, *t.quat]
        key.ctrl = ctrl0
        self._bind(spec.compile(), "object")
        m = self.model
        mujoco.mj_resetDataKeyframe(m, self.data, 0)
        if self.belt_speed > 0:  # running from the start, with the object riding it
            self.belt_dof = m.jnt_dofadr[mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, BELT_JOINT)]
            self.data.qvel[self.belt_dof] = self.belt_speed
            dof = m.jnt_dofadr[mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, "object")]
            self.data.qvel[dof + 1] = self.belt_speed
        mujoco.mj_forward(m, self.data)

    def _bind(self, model: mujoco.MjModel, object_name: str) -> None:
        """Look up, once, what the episode needs of a compiled pick-and-place model: its data, a
        scratch copy, the arms' ids and servo gains, and the focused object ``object_name``."""
        m = self.model = model
        self.data = mujoco.MjData(m)
        self.scratch = mujoco.MjData(m)  # for the planner's sweep and the fence's look-ahead
        self.index = scene_lib.SceneIndex.of(m)
        self.bases = np.array(self.scene.arm_bases)
        self.home_q = np.tile(kinematics.apply_tool_down(np.array(self.env.home_pose)), (N_AGENTS, 1))

        def gid(name: str) -> int:
            return mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, name)

        self.focus(object_name)
        self.finger_geoms = np.array([[gid(f"{p}finger_left"), gid(f"{p}finger_right")] for p in scene_lib.ARM_PREFIXES])
        self.arm_collision_geoms = [
            np.array([g for g in range(m.ngeom) if self.index.geom_arm[g] == a and m.geom_contype[g] | m.geom_conaffinity[g]])
            for a in range(N_AGENTS)]
        self._finger_set = frozenset(self.finger_geoms.ravel().tolist())
        first, second = self.arm_collision_geoms
        self._rbound_sums = m.geom_rbound[first][:, None] + m.geom_rbound[second][None]
        act = self.index.arm_act.ravel()
        self._servo_kp = m.actuator_gainprm[act, 0].copy()  # the model's servo gains (biasprm holds -kp, -kv)
        self._servo_kv = -m.actuator_biasprm[act, 2].copy()
        self.servo_lead = self._servo_kv / self._servo_kp  # kv / kp of each arm joint's position servo
        self._stiffness = 1.0
        self.belt_dof = None
        self.watched_arms = (0, 1)  # whose contacts ``arm_collisions`` reports (a cell's pick: its own arms')
        self.sweep_hidden: tuple[int, ...] = ()  # qpos addresses of free bodies a plan's sweep leaves out

    def focus(self, object_name: str) -> None:
        """Point the object queries (contacts, holding, placement) at the free body ``object_name``
        (its body, geom and joint share the name)."""
        m = self.model
        self.object_geom = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, object_name)
        self.object_body = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, object_name)
        self.object_qpos = m.jnt_qposadr[mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, object_name)]

    def set_servo_stiffness(self, scale: float) -> None:
        """Every arm servo's kp times ``scale`` (kv by its square root: the damping ratio stays)."""
        if scale == self._stiffness:
            return
        self._stiffness = scale
        m, act = self.model, self.index.arm_act.ravel()
        kp, kv = self._servo_kp * scale, self._servo_kv * np.sqrt(scale)
        m.actuator_gainprm[act, 0], m.actuator_biasprm[act, 1], m.actuator_biasprm[act, 2] = kp, -kp, -kv
        self.servo_lead = kv / kp

    def tcp_of(self, arm: int, q: np.ndarray) -> np.ndarray:
        """Arm ``arm``'s TCP (3,) in the world at joint angles ``q`` (6,), by forward kinematics."""
        base = np.eye(4)
        base[:3, 3] = self.bases[arm]
        return kinematics.forward_kinematics(q, base)[1][:3, 3]

    def tcp_points(self, q: np.ndarray) -> np.ndarray:
        """Both arms' TCPs (2, 3) in the world at joint angles ``q`` (2, 6)."""
        return np.array([self.tcp_of(a, q[a]) for a in range(N_AGENTS)])

    # -- contacts ------------------------------------------------------------------------
    def arm_collisions(self, d: mujoco.MjData, fingers_on_object: bool = True) -> list[str]:
        """Penetrating contacts of an arm with anything: the other arm, the belt, the platform,
        the placement table, a coal lump, or the object. Fingers on the object are expected
        while grasping (``fingers_on_object``); any other link on it never is."""
        n = d.ncon
        if n == 0:
            return []
        # the contacts as arrays (a plan's sweep asks this at every waypoint: no Python loop over them)
        g1, g2, dist = d.contact.geom1[:n], d.contact.geom2[:n], d.contact.dist[:n]
        a1, a2 = self.index.geom_arm[g1], self.index.geom_arm[g2]
        hit = np.zeros(n, bool)
        for arm in self.watched_arms:  # one or two arms: plain comparisons beat np.isin on a few contacts
            hit |= (a1 == arm) | (a2 == arm)
        hit &= dist < -1e-3
        out = []
        m = self.model
        for k in np.flatnonzero(hit):
            mine, other = (int(g1[k]), int(g2[k])) if a1[k] >= 0 else (int(g2[k]), int(g1[k]))
            if other == self.object_geom and fingers_on_object and mine in self._finger_set:
                continue
            out.append(f"{mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_GEOM, mine)}-"
                       f"{mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_GEOM, other)}")
        return out

    def object_contacts(self, d: mujoco.MjData, below: float = 1e-3) -> set[str]:
        """Names of the geoms the object touches (contact distance below ``below``)."""
        n = d.ncon
        if n == 0:
            return set()
        g1, g2 = d.contact.geom1[:n], d.contact.geom2[:n]
        touching = ((g1 == self.object_geom) | (g2 == self.object_geom)) & (d.contact.dist[:n] < below)
        others = np.where(g1 == self.object_geom, g2, g1)[touching]
        return {mujoco.mj_id2name(self.model, mujoco.mjtObj.mjOBJ_GEOM, int(g)) for g in others}

    def placed(self, d: mujoco.MjData) -> bool:
        """The object touches the placement table (the guarded place stops lowering it)."""
        return "placement" in self.object_contacts(d)

    def holding(self, d: mujoco.MjData, arms: tuple[int, ...]) -> bool:
        """Both fingers of every arm in ``arms`` touch the object."""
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
        return self.link_distance(d, limit)

    def link_distance(self, d: mujoco.MjData, limit: float) -> float:
        """Smallest distance between the two arms' collision geoms as posed in ``d`` (its
        kinematics computed), capped at ``limit``."""
        best = limit
        # only pairs whose bounding spheres come within the limit can be nearer than it
        # (MuJoCo's distance is capped at the limit, so the others change nothing)
        near = self._near_arm_pairs(d, limit)
        for g1, g2 in near:
            best = min(best, mujoco.mj_geomDistance(self.model, d, int(g1), int(g2), best, None))
        return best

    def _near_arm_pairs(self, d: mujoco.MjData, limit: float) -> np.ndarray:
        """The pairs (n, 2) of one arm's and the other's collision geoms whose bounding spheres
        lie within ``limit`` of each other, in the order of the double loop over both arms' geoms."""
        first, second = self.arm_collision_geoms
        diff = d.geom_xpos[first][:, None] - d.geom_xpos[second][None]
        reach = self._rbound_sums + (limit + 1e-9)  # centres nearer than this: the spheres within the limit
        rows, cols = np.nonzero((diff * diff).sum(-1) < reach * reach)
        return np.stack([first[rows], second[cols]], -1)

    def belt_riders(self, d: mujoco.MjData) -> np.ndarray:
        """The qpos addresses of the y coordinates that ride the belt in ``d`` (a plan's sweep
        moves them on: ``sweep.plan_is_clear``): none here (the pick and place sweeps a still scene)."""
        return np.zeros(0, int)

    def placement_floor(self) -> float:
        """The height a placed object rests at (the placement table's top)."""
        return self.scene.belt_top

    def inside_placement(self, d: mujoco.MjData, margin: float = 0.0, obj: objects.ForeignObject | None = None) -> bool:
        """The object's hull (``obj``'s, by default the task's) lies within the placement
        area's rim (footprint only)."""
        rot = d.xmat[self.object_body].reshape(3, 3)
        mesh = (obj if obj is not None else self.task.target.obj).mesh
        return inside_placement_area(objects.posed(mesh.vertices, rot, d.xpos[self.object_body]), self.scene, margin)


def _driven_belt(spec: mujoco.MjSpec, scene: SceneConfig, upstream: float = BELT_UPSTREAM,
                 segment: float | None = None) -> mujoco.MjsBody:
    """Replace the scene's static belt slab by one on a y-slide joint with a velocity servo
    (``BELT_JOINT``, actuator ``belt_drive``), reaching ``upstream`` m further upstream;
    returns its body (the coal's parent). The arms keep meeting the static belt-top plane.
    ``segment`` (m) splits a long slab into boxes of at most that length, end to end (one
    box hundreds of metres long would make contacts on it imprecise)."""
    static = spec.geom("belt")
    size, pos, rgba = list(static.size), list(static.pos), list(static.rgba)
    contype, conaffinity = static.contype, static.conaffinity
    # the static slab stays in the tree, without contacts and unseen (the moving one replaces it)
    static.contype, static.conaffinity, static.rgba, static.group = 0, 0, [0, 0, 0, 0], 4
    static.name = "belt_static"
    slab = spec.worldbody.add_body(name="belt_slab")
    slab.add_joint(name=BELT_JOINT, type=mujoco.mjtJoint.mjJNT_SLIDE, axis=[0, 1, 0])
    y_lo, y_hi = pos[1] - size[1] - upstream, pos[1] + size[1]
    pieces = 1 if segment is None else max(1, int(np.ceil((y_hi - y_lo) / segment)))
    edges = np.linspace(y_lo, y_hi, pieces + 1)
    for i in range(pieces):
        half = [size[0], (edges[i + 1] - edges[i]) / 2, size[2]]
        centre = [pos[0], (edges[i + 1] + edges[i]) / 2, pos[2]]
        g = slab.add_geom(name="belt" if i == 0 else f"belt{i}", type=mujoco.mjtGeom.mjGEOM_BOX, size=half, pos=centre,
                          rgba=rgba)
        g.contype, g.conaffinity = contype, conaffinity
    drive = spec.add_actuator(name="belt_drive", target=BELT_JOINT, trntype=mujoco.mjtTrn.mjTRN_JOINT)
    drive.set_to_velocity(kv=BELT_DRIVE_GAIN)
    return slab


def inside_placement_area(points: np.ndarray, scene: SceneConfig, margin: float = 0.0) -> bool:
    """Whether world points (n, 3) lie, in x and y, inside the placement area's rim by ``margin``."""
    rim = PLACEMENT_RIM_WALL + margin
    return bool(points[:, 0].min() >= scene.placement_x[0] + rim and points[:, 0].max() <= scene.placement_x[1] - rim
                and points[:, 1].min() >= scene.belt_y[0] + rim and points[:, 1].max() <= scene.belt_y[1] - rim)


def site_pose(d: mujoco.MjData, site: int) -> np.ndarray:
    """The 4x4 world pose of a site."""
    t = np.eye(4)
    t[:3, :3] = d.site_xmat[site].reshape(3, 3)
    t[:3, 3] = d.site_xpos[site]
    return t
