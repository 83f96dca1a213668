"""The conveyor cell's MuJoCo world: the pick-and-place scene with a long driven belt, the overhead
camera, every foreign object of the stream, and the coal along the belt.

All of the stream's objects are in the model from the start, as free bodies waiting off the
scene (no contacts, no gravity) until their arrival time, when the feeder lays them on the
running belt at the feed line with the belt's velocity; from there they ride it by friction.
An object placed by an arm is cleared from the placement table once its pick has ended (a
chute or a worker empties the bin), and one that leaves downstream, or falls off the belt,
is taken out of the simulation the same way. The coal lumps are fixed to the belt slab.
"""

from __future__ import annotations

import contextlib
import copy
from collections.abc import Iterator

import mujoco
import numpy as np

from mjx_grasp import objects
from mjx_grasp import scene as scene_lib
from mjx_grasp.cell.camera import add_camera
from mjx_grasp.cell.stream import Stream
from mjx_grasp.config import CellConfig, EnvConfig, SceneConfig
from mjx_grasp.pick_place.world import (
    BELT_JOINT,
    NOSLIP_ITERATIONS,
    OBJECT_CONAFFINITY,
    OBJECT_CONDIM,
    PickPlaceWorld,
    _driven_belt,
)

BELT_SEGMENT = 4.0  # m: the long slab is boxes of at most this length
WAITING_POS = (3.0, 0.0, -5.0)  # where objects wait before they arrive and after they are gone
PROBE = "probe"  # the box body the planner sweeps in place of a detected object
KIND_RGBA = {"gangue": (0.55, 0.5, 0.45, 1.0), "wood": (0.6, 0.42, 0.22, 1.0), "long_wood": (0.7, 0.5, 0.28, 1.0),
             "rod": (0.45, 0.47, 0.5, 1.0)}


RIDER_HEIGHT = 0.3  # m: a free body whose centre is this low over the belt lies on it (the tallest lies lower)
BIN_RGBA = (0.55, 0.4, 0.15, 1.0)
CHUTE_WALL = 0.01  # m: half the thickness of a chute's walls and floor
# m: the bins' walls end this far below the belt top, so that an object hanging over the belt's
# edge slides past them instead of catching on their edges
RIM_BELOW_BELT = 0.01


def _add_chutes(spec: mujoco.MjSpec, cell: CellConfig, scene: SceneConfig) -> None:
    """A bin beside the belt for each arm, sunk ``chute_depth`` below the belt top: a floor and
    four walls whose tops are just below the belt top's level (a chute that empties into a bunker: the
    cell clears what lands in it once its pick has ended). Nothing of it rises above the belt
    top, where no arm goes, so an arm never meets it and an object riding the belt past it,
    even one that hangs over the belt's edge, slides by."""
    (ix, iy), t = cell.chute_inner, CHUTE_WALL
    h, top = cell.chute_depth - RIM_BELOW_BELT, -RIM_BELOW_BELT  # the walls' height and their tops
    for a, (cx, cy) in enumerate(cell.chute_centres):
        body = spec.worldbody.add_body(name=f"chute{a + 1}", pos=[cx, cy, scene.belt_top])
        parts = [("floor", (ix / 2 + 2 * t, iy / 2 + 2 * t, t), (0.0, 0.0, -cell.chute_depth - t), scene_lib.CARRIER_BIT),
                 ("wall_near", (t, iy / 2 + 2 * t, h / 2), (-ix / 2 - t, 0.0, top - h / 2), scene_lib.WORLD_BIT),
                 ("wall_far", (t, iy / 2 + 2 * t, h / 2), (ix / 2 + t, 0.0, top - h / 2), scene_lib.WORLD_BIT),
                 ("wall_left", (ix / 2, t, h / 2), (0.0, -iy / 2 - t, top - h / 2), scene_lib.WORLD_BIT),
                 ("wall_right", (ix / 2, t, h / 2), (0.0, iy / 2 + t, top - h / 2), scene_lib.WORLD_BIT)]
        _add_bin_boxes(body, f"chute{a + 1}", parts)


def _add_bin_boxes(body: mujoco.MjsBody, prefix: str, parts) -> None:
    """A bin's boxes on ``body``: (name, half sizes, position, contact bits) each, named
    ``prefix_name``; objects touch them, arms never go below the belt top where they are."""
    for name, half, pos, bits in parts:
        g = body.add_geom(name=f"{prefix}_{name}", type=mujoco.mjtGeom.mjGEOM_BOX, size=list(half), pos=list(pos),
                          rgba=list(BIN_RGBA))
        g.contype, g.conaffinity = bits, scene_lib.OBJECT_BIT


def trough_inside(cell: CellConfig, scene: SceneConfig) -> tuple[np.ndarray, np.ndarray]:
    """The inside of the slender objects' trough in x and y: low and high corners (2,) each.
    It fills the gap between the platform's front and the belt's near edge, as long as the
    platform; the platform's face is its near wall, the belt slab's side and a wall under it
    its far one."""
    return (np.array([scene.platform_half[0], -scene.platform_half[1]]),
            np.array([scene.belt_x[0], scene.platform_half[1]]))


def _add_trough(spec: mujoco.MjSpec, cell: CellConfig, scene: SceneConfig) -> None:
    """The trough for rods and long wood (see ``trough_inside``), sunk like the chutes: its
    floor ``chute_depth`` below the belt top, its walls' tops just below the belt top."""
    (x0, y0), (x1, y1) = trough_inside(cell, scene)
    t = CHUTE_WALL
    floor = scene.belt_top - cell.chute_depth
    h = cell.chute_depth - RIM_BELOW_BELT  # the end walls' height
    under_belt = scene.belt_top - scene.belt_thickness  # the far wall rises to the slab's underside
    cx = (x0 + x1) / 2
    body = spec.worldbody.add_body(name="trough", pos=[0.0, 0.0, 0.0])
    parts = [("floor", ((x1 - x0) / 2 + t, (y1 - y0) / 2 + 2 * t, t), (cx + t, 0.0, floor - t), scene_lib.CARRIER_BIT),
             ("wall_far", (t, (y1 - y0) / 2 + 2 * t, (under_belt - floor) / 2), (x1 + t, 0.0, (under_belt + floor) / 2),
              scene_lib.WORLD_BIT),
             ("wall_left", ((x1 - x0) / 2, t, h / 2), (cx, y0 - t, floor + h / 2), scene_lib.WORLD_BIT),
             ("wall_right", ((x1 - x0) / 2, t, h / 2), (cx, y1 + t, floor + h / 2), scene_lib.WORLD_BIT)]
    _add_bin_boxes(body, "trough", parts)


def object_name(i: int) -> str:
    return f"obj{i}"


class CellWorld(PickPlaceWorld):
    """The cell's model and data; ``view(i, task)`` is the pick-and-place-world face of object ``i``
    that one pick's episode and planner work with (same model and data)."""

    def __init__(self, stream: Stream, cell: CellConfig, scene: SceneConfig = SceneConfig(),
                 env: EnvConfig = EnvConfig()) -> None:
        if not stream.arrivals:
            raise ValueError("the stream has no arrivals: raise the rate or the minutes")
        self.stream, self.cell, self.scene, self.env = stream, cell, scene, env
        self.belt_speed = float(cell.belt_speed)
        self.task = None
        spec = scene_lib.build_spec(scene, env)
        spec.option.cone = mujoco.mjtCone.mjCONE_ELLIPTIC
        spec.option.noslip_iterations = NOSLIP_ITERATIONS
        # trees at rest and touching nothing awake sleep (MuJoCo skips them in every stage of a
        # step): the stream's objects waiting off the scene, dozens in a long run, cost nothing
        # until the feeder lays them on the belt (setting their pose wakes them); what rides the
        # belt touches the driven slab, which never sleeps
        spec.option.enableflags |= mujoco.mjtEnableBit.mjENBL_SLEEP
        upstream = (scene.belt_y[0] - cell.feed_y) + self.belt_speed * stream.horizon + 1.0
        slab = _driven_belt(spec, scene, upstream=upstream, segment=BELT_SEGMENT)
        add_camera(spec, cell.camera)
        if cell.placement == "chute":
            _add_chutes(spec, cell, scene)
            _add_trough(spec, cell, scene)
        key = spec.keys[0]
        qpos0, ctrl0 = list(key.qpos) + [0.0], list(key.ctrl) + [self.belt_speed]
        for a in stream.arrivals:
            name = object_name(a.index)
            spec.add_mesh(name=name, uservert=np.asarray(a.placed.obj.mesh.vertices, float).ravel().tolist())
            body = spec.worldbody.add_body(name=name, pos=list(WAITING_POS), gravcomp=1.0)
            body.add_freejoint(name=name)
            g = body.add_geom(name=name, type=mujoco.mjtGeom.mjGEOM_MESH, meshname=name, density=a.placed.obj.density,
                              rgba=list(KIND_RGBA[a.kind]), friction=[1.0, 0.02, 0.001])
            g.contype, g.conaffinity, g.condim = 0, 0, OBJECT_CONDIM
            qpos0 += [*WAITING_POS, *a.placed.quat]
        # the planner's stand-in for a detected box: swept with the grippers, never simulated
        probe = spec.worldbody.add_body(name=PROBE, pos=list(WAITING_POS), gravcomp=1.0)
        probe.add_freejoint(name=PROBE)
        g = probe.add_geom(name=PROBE, type=mujoco.mjtGeom.mjGEOM_BOX, size=[0.01, 0.01, 0.01], rgba=[0, 0, 0, 0],
                           group=4)
        g.contype, g.conaffinity = 0, 0
        qpos0 += [*WAITING_POS, 1.0, 0.0, 0.0, 0.0]
        for j, obj in enumerate(stream.coal_meshes):
            spec.add_mesh(name=f"coalmesh{j}", uservert=np.asarray(obj.mesh.vertices, float).ravel().tolist())
        for i, lump in enumerate(stream.coal):
            g = slab.add_geom(name=f"coal_lump{i}", type=mujoco.mjtGeom.mjGEOM_MESH, meshname=f"coalmesh{lump.mesh}",
                              pos=list(lump.placed.pos), quat=list(lump.placed.quat), rgba=[0.06, 0.06, 0.07, 1.0],
                              density=stream.coal_meshes[lump.mesh].density)
            g.contype, g.conaffinity = scene_lib.COAL_BIT, scene_lib.OBJECT_BIT
        key.qpos, key.ctrl = qpos0, ctrl0
        self._bind(spec.compile(), object_name(0))
        m, d = self.model, self.data
        mujoco.mj_resetDataKeyframe(m, d, 0)
        self.belt_dof = m.jnt_dofadr[mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, BELT_JOINT)]
        self.belt_qpos = m.jnt_qposadr[mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, BELT_JOINT)]
        d.qvel[self.belt_dof] = self.belt_speed
        self.geoms = np.array([mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, object_name(a.index)) for a in stream.arrivals],
                              int)
        self.bodies = np.array([mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, object_name(a.index))
                                for a in stream.arrivals], int)
        jnt = [mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, object_name(a.index)) for a in stream.arrivals]
        self.qpos_adr, self.dof_adr = m.jnt_qposadr[jnt], m.jnt_dofadr[jnt]
        self.arm_geoms = np.flatnonzero(self.index.geom_arm >= 0)
        mujoco.mj_forward(m, d)

    def chute_of(self, arm: int) -> tuple[np.ndarray, np.ndarray]:
        """The inside of arm ``arm``'s chute in x and y: its low and high corners (2,) each."""
        centre, half = np.asarray(self.cell.chute_centres[arm], float), np.asarray(self.cell.chute_inner, float) / 2
        return centre - half, centre + half

    def belt_riders(self, d: mujoco.MjData) -> np.ndarray:
        """The belt slab's joint (which carries the coal) and every stream object lying on the
        belt in ``d``, but the view's own object and those a sweep leaves out: their y's qpos
        addresses."""
        adr = self.qpos_adr
        x, z = d.qpos[adr], d.qpos[adr + 2]
        lo, hi = self.scene.belt_x
        top = self.scene.belt_top
        riding = (lo <= x) & (x <= hi) & (top < z) & (z < top + RIDER_HEIGHT) & ~np.isin(
            adr, (self.object_qpos, *self.sweep_hidden))
        return np.r_[self.belt_qpos, adr[riding] + 1].astype(int)

    def drops(self) -> bool:
        """Whether this view's object is let go over a bin (with the cell's chutes: a block
        into its arm's chute, a slender object into the trough) rather than placed on the table."""
        return self.cell.placement == "chute" and self.task is not None

    def drop_point(self, grasp: np.ndarray) -> np.ndarray | None:
        """Where a carry from the grasp points ``grasp`` (2, 3) lets its object go, or None
        (the table), its object's bottom (at the belt top at the grip) ``drop_height`` above the
        bins' rims (the belt top). A block: its arm's TCP over the middle of its chute. A
        slender object: the centre of both TCPs over the middle of the trough, the object turned
        along it and moved along it as far as its length needs to fit."""
        if not self.drops():
            return None
        cell, arms = self.cell, self.task.arms
        if not self.task.dual:
            x, y = cell.chute_centres[arms[0]]
            return np.array([x, y, grasp[arms[0], 2] + cell.drop_height])
        low, high = trough_inside(cell, self.scene)
        centre = grasp[list(arms)].mean(0)
        half = float(np.max(self.task.target.obj.mbb.extents)) / 2 + cell.drop_height
        y = float(np.clip(centre[1], low[1] + half, max(high[1] - half, low[1] + half)))
        return np.array([(low[0] + high[0]) / 2, y, centre[2] + cell.drop_height])

    def placement_floor(self) -> float:
        """The height a placed object rests at: a bin's floor for an object let go into it,
        else the table's."""
        if self.drops():
            return self.scene.belt_top - self.cell.chute_depth
        return super().placement_floor()

    def inside_placement(self, d: mujoco.MjData, margin: float = 0.0, obj=None) -> bool:
        """With chutes, the object's hull inside its bin (a block's arm's chute, a slender
        object's trough) by ``margin`` (footprint only); else the placement table's rule."""
        if not self.drops():
            return super().inside_placement(d, margin, obj)
        rot = d.xmat[self.object_body].reshape(3, 3)
        mesh = (obj if obj is not None else self.task.target.obj).mesh
        xy = objects.posed(mesh.vertices, rot, d.xpos[self.object_body])[:, :2]
        low, high = trough_inside(self.cell, self.scene) if self.task.dual else self.chute_of(self.task.arms[0])
        return bool(np.all(xy.min(0) >= low + margin) and np.all(xy.max(0) <= high - margin))

    def view(self, i: int, task, arms: tuple[int, ...]) -> PickPlaceWorld:
        """Object ``i`` as a pick's world: the pick-and-place world's queries pointed at it, its task
        the one planned from the camera, and arm contacts watched for ``arms`` only."""
        v = copy.copy(self)
        v.focus(object_name(i))
        v.task, v.watched_arms = task, tuple(arms)
        return v

    @contextlib.contextmanager
    def probing(self, view: PickPlaceWorld, box) -> Iterator[PickPlaceWorld]:
        """A pick's view whose object is the detected box ``box`` (a ``Placed`` whose mesh is
        the box), for the planner's sweeps: the probe body takes the box's size and contacts
        for the duration, and the real object is left out of the sweep (its true shape is not
        the controller's to know)."""
        m = self.model
        pv = copy.copy(view)
        pv.focus(PROBE)
        pv.task = copy.copy(view.task)
        pv.task.target = box
        pv.sweep_hidden = (view.object_qpos,)
        g, b = pv.object_geom, pv.object_body
        m.geom_size[g] = np.asarray(box.obj.mbb.extents) / 2
        m.geom_rbound[g] = float(np.linalg.norm(m.geom_size[g]))
        m.geom_aabb[g] = np.r_[np.zeros(3), m.geom_size[g]]
        m.geom_contype[g] = m.body_contype[b] = scene_lib.OBJECT_BIT
        m.geom_conaffinity[g] = m.body_conaffinity[b] = OBJECT_CONAFFINITY
        try:
            yield pv
        finally:
            m.geom_contype[g] = m.body_contype[b] = m.geom_conaffinity[g] = m.body_conaffinity[b] = 0

    def feed(self, i: int) -> None:
        """Lay object ``i`` on the running belt at its arrival pose, moving with the belt."""
        m, d, a = self.model, self.data, self.stream.arrivals[i]
        g, b = self.geoms[i], self.bodies[i]
        # the broadphase filters bodies by the union of their geoms' bits first: both change
        m.geom_contype[g] = m.body_contype[b] = scene_lib.OBJECT_BIT
        m.geom_conaffinity[g] = m.body_conaffinity[b] = OBJECT_CONAFFINITY
        m.body_gravcomp[b] = 0.0
        q, v = self.qpos_adr[i], self.dof_adr[i]
        d.qpos[q: q + 3] = a.placed.pos + np.array([0.0, 0.0, 1e-3])
        d.qpos[q + 3: q + 7] = a.placed.quat
        d.qvel[v: v + 6] = [0.0, self.belt_speed, 0.0, 0.0, 0.0, 0.0]

    def remove(self, i: int) -> None:
        """Take object ``i`` out of the scene (picked and cleared, gone downstream, or fallen)."""
        m, d = self.model, self.data
        g, b = self.geoms[i], self.bodies[i]
        m.geom_contype[g] = m.geom_conaffinity[g] = m.body_contype[b] = m.body_conaffinity[b] = 0
        m.body_gravcomp[b] = 1.0
        q, v = self.qpos_adr[i], self.dof_adr[i]
        d.qpos[q: q + 3] = WAITING_POS
        d.qvel[v: v + 6] = 0.0

    def pose(self, i: int) -> tuple[np.ndarray, np.ndarray]:
        """Object ``i``'s true position (3,) and rotation (3, 3) (ground truth, for scoring)."""
        q = self.qpos_adr[i]  # from the joint, so an object fed this step is where it was laid
        rot = np.zeros(9)
        mujoco.mju_quat2Mat(rot, self.data.qpos[q + 3: q + 7])
        return self.data.qpos[q: q + 3].copy(), rot.reshape(3, 3)
