"""Foreign objects and coal lumps built with trimesh, classified by their minimum bounding box.

Classification (SPEC 5, the paper's Eq. 25-26): sort the minimum-bounding-box extents
d1 >= d2 >= d3, then
  block-like  if d1 / d3 < TAU_BLOCK                       -> one arm
  rod-like    if d1 / d2 > TAU_ROD and d2 / d3 < TAU_ROUND  -> both arms
  otherwise   one arm if its grasp width d2 fits the gripper and d1 is short enough to balance
              in one gripper (<= SINGLE_ARM_MAX_LENGTH), else both arms.
Thresholds: gangue is roughly equidimensional (ratios below 2); wood blocks are up to about
2.5 : 1; rods are 20-50 times longer than thick, long wood 6-15 times. TAU_BLOCK = 3 separates
compact blocks, TAU_ROD = 4 calls anything four times longer than wide slender, and TAU_ROUND = 2
asks a rod's cross-section to be roughly round or square.
"""

from __future__ import annotations

import enum
from dataclasses import dataclass

import numpy as np
import trimesh

from mjx_grasp.modes import Mode

TAU_BLOCK = 3.0
TAU_ROD = 4.0
TAU_ROUND = 2.0
GRIPPER_MAX_OPENING = 0.14  # m, two fingers of 0.07 m travel each (models/cr5.xml)
SINGLE_ARM_MAX_LENGTH = 0.30  # m: longer objects tip in one gripper
MJX_MAX_HULL_VERTICES = 64  # keep convex meshes small: MJX cost grows with vertex count

DENSITY = {"gangue": 2500.0, "wood": 700.0, "long_wood": 700.0, "rod": 7850.0, "coal": 1400.0}


class Shape(str, enum.Enum):
    BLOCK = "block"
    ROD = "rod"
    OTHER = "other"


@dataclass(frozen=True)
class MinimumBoundingBox:
    extents: np.ndarray  # (3,) sorted d1 >= d2 >= d3, metres
    transform: np.ndarray  # (4, 4) box frame in the object frame; box axes follow `axes`
    axes: np.ndarray  # (3, 3) columns: unit axes of d1, d2, d3 in the object frame


@dataclass(frozen=True)
class ForeignObject:
    kind: str  # gangue | wood | long_wood | rod | coal
    mesh: trimesh.Trimesh  # convex, in the object frame, centred on its centre of mass
    mbb: MinimumBoundingBox
    shape: Shape
    grasp: Mode  # how many arms take it

    @property
    def density(self) -> float:
        return DENSITY[self.kind]

    @property
    def mass(self) -> float:
        return float(self.mesh.volume * self.density)


def posed(points: np.ndarray, rot: np.ndarray, pos: np.ndarray) -> np.ndarray:
    """``points`` (n, 3) of an object's frame in the world, for the object at rotation ``rot``
    (3, 3) and position ``pos``."""
    return points @ rot.T + pos


def minimum_bounding_box(mesh: trimesh.Trimesh) -> MinimumBoundingBox:
    """trimesh's oriented (minimum-volume) bounding box, extents sorted descending."""
    transform, extents = trimesh.bounds.oriented_bounds(mesh)
    # oriented_bounds returns the transform that moves the mesh into the box frame; invert it.
    box_to_obj = np.linalg.inv(transform)
    order = np.argsort(-np.asarray(extents))
    axes = box_to_obj[:3, :3][:, order]
    return MinimumBoundingBox(extents=np.asarray(extents)[order], transform=box_to_obj, axes=axes)


def classify(extents: np.ndarray) -> tuple[Shape, Mode]:
    """Shape and arm count from sorted MBB extents (Eq. 25-26 and the fallback rule above)."""
    d1, d2, d3 = sorted((float(e) for e in extents), reverse=True)
    if d1 / d3 < TAU_BLOCK:
        return Shape.BLOCK, Mode.SINGLE
    if d1 / d2 > TAU_ROD and d2 / d3 < TAU_ROUND:
        return Shape.ROD, Mode.DUAL
    fits = d2 <= GRIPPER_MAX_OPENING and d1 <= SINGLE_ARM_MAX_LENGTH
    return Shape.OTHER, (Mode.SINGLE if fits else Mode.DUAL)


def _finish(kind: str, mesh: trimesh.Trimesh) -> ForeignObject:
    mesh = mesh.convex_hull
    if len(mesh.vertices) > MJX_MAX_HULL_VERTICES:
        mesh = _decimate_hull(mesh, MJX_MAX_HULL_VERTICES)
    mesh.apply_translation(-mesh.center_mass)
    mbb = minimum_bounding_box(mesh)
    shape, grasp = classify(mbb.extents)
    return ForeignObject(kind=kind, mesh=mesh, mbb=mbb, shape=shape, grasp=grasp)


def _decimate_hull(mesh: trimesh.Trimesh, n: int) -> trimesh.Trimesh:
    """Keep the n hull vertices that are farthest apart (greedy), then re-hull."""
    v = mesh.vertices
    keep = [int(np.argmax(np.linalg.norm(v - v.mean(0), axis=1)))]
    dist = np.linalg.norm(v - v[keep[0]], axis=1)
    for _ in range(n - 1):
        keep.append(int(np.argmax(dist)))
        dist = np.minimum(dist, np.linalg.norm(v - v[keep[-1]], axis=1))
    return trimesh.Trimesh(v[keep]).convex_hull


def _rough_rock(rng: np.random.Generator, size: float, n_points: int = 40) -> trimesh.Trimesh:
    """Irregular convex hull: points on a jittered ellipsoid of roughly equal axes."""
    axes = size / 2 * rng.uniform(0.75, 1.0, 3)
    d = rng.normal(size=(n_points, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    pts = d * axes * rng.uniform(0.8, 1.0, (n_points, 1))
    return trimesh.Trimesh(pts).convex_hull


GRASP_CLEARANCE = 0.02  # m of opening left beside the widest single-arm object


def make_gangue(rng: np.random.Generator) -> ForeignObject:
    """Rock, roughly equidimensional, 50 mm up to what the 140 mm gripper takes with clearance
    (the paper's gangue reaches 200 mm; larger rocks need a larger gripper)."""
    return _finish("gangue", _rough_rock(rng, rng.uniform(0.05, GRIPPER_MAX_OPENING - GRASP_CLEARANCE)))


def make_coal(rng: np.random.Generator) -> ForeignObject:
    """A coal lump: the static convex obstacle of the pick-and-place scene."""
    return _finish("coal", _rough_rock(rng, rng.uniform(0.06, 0.16)))


def _wood(rng: np.random.Generator, length: float, kind: str) -> ForeignObject:
    width, height = rng.uniform(0.05, 0.09), rng.uniform(0.04, 0.07)
    box = trimesh.creation.box((length, width, height))
    # sawn, split wood: shave random corners off with a few planes (stays convex)
    pts = box.vertices * rng.uniform(0.92, 1.0, box.vertices.shape)
    return _finish(kind, trimesh.Trimesh(pts).convex_hull)


def make_wood(rng: np.random.Generator) -> ForeignObject:
    """A short wood block, 80-180 mm long: one arm."""
    return _wood(rng, rng.uniform(0.08, 0.18), "wood")


def make_long_wood(rng: np.random.Generator) -> ForeignObject:
    """Long wood, 0.6-0.9 m: both arms."""
    return _wood(rng, rng.uniform(0.6, 0.9), "long_wood")


def make_rod(rng: np.random.Generator) -> ForeignObject:
    """An anchor rod, 18-22 mm diameter, 0.6-1.0 m long: both arms."""
    diameter, length = rng.uniform(0.018, 0.022), rng.uniform(0.6, 1.0)
    sections = 16  # a polygon circumscribing the circle: its width across flats is the diameter
    radius = diameter / 2 / np.cos(np.pi / sections)
    return _finish("rod", trimesh.creation.cylinder(radius=radius, height=length, sections=sections))


MAKERS = {"gangue": make_gangue, "wood": make_wood, "long_wood": make_long_wood, "rod": make_rod, "coal": make_coal}


def make_object(kind: str, rng: np.random.Generator) -> ForeignObject:
    if kind not in MAKERS:
        raise ValueError(f"unknown object kind {kind!r}; choose from {sorted(MAKERS)}")
    return MAKERS[kind](rng)


def aabb(obj: ForeignObject, pos: np.ndarray, rot: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """World axis-aligned box (lo, hi) of the object placed at ``pos`` with rotation ``rot``."""
    v = obj.mesh.vertices @ np.asarray(rot).T + np.asarray(pos)
    return v.min(0), v.max(0)


def rest_rotation(obj: ForeignObject, yaw: float) -> np.ndarray:
    """Rotation that lays the object on its largest face (MBB d3 vertical, d1 along yaw)."""
    axes = obj.mbb.axes  # object-frame axes of d1, d2, d3
    # world = R @ obj: send d1 -> (cos, sin, 0), d3 -> z, d2 -> z x d1 (right-handed)
    d1w = np.array([np.cos(yaw), np.sin(yaw), 0.0])
    d3w = np.array([0.0, 0.0, 1.0])
    d2w = np.cross(d3w, d1w)
    a = axes.copy()
    if np.linalg.det(a) < 0:
        a[:, 1] = -a[:, 1]
    return np.stack([d1w, d2w, d3w], axis=1) @ a.T


def mjcf_mesh_asset(obj: ForeignObject, name: str) -> dict:
    """What an MjSpec mesh asset needs: the hull's vertices (MJX's convex limits respected)."""
    return {"name": name, "uservert": np.asarray(obj.mesh.vertices, dtype=float).ravel().tolist()}


def add_to_spec(spec, obj: ForeignObject, name: str, pos, quat, free: bool = True, rgba=(0.6, 0.45, 0.3, 1.0),
                contype: int = 64, conaffinity: int = 64 | 1 | 512 | 1024 | 128 | 256, parent=None):
    """Add the object as a convex mesh body (free joint by default) to a ``mujoco.MjSpec``, as a
    child of ``parent`` (a body at the world origin; default the world)."""
    import mujoco

    spec.add_mesh(**mjcf_mesh_asset(obj, name))
    body = (parent if parent is not None else spec.worldbody).add_body(name=name, pos=list(pos), quat=list(quat))
    if free:
        body.add_freejoint(name=name)
    g = body.add_geom(name=name, type=mujoco.mjtGeom.mjGEOM_MESH, meshname=name, density=obj.density,
                      rgba=list(rgba), friction=[1.0, 0.02, 0.001])
    g.contype, g.conaffinity = contype, conaffinity
    return body
