"""The overhead camera and what is read from its pixels.

The camera (``CameraConfig``: top centre of the cell, looking straight down) renders depth and
segmentation with MuJoCo's renderer. Segmentation stands in for the instance segmentation a
deployed cell would run: it says which pixels belong to which foreign object (coal, belt and
arms are background). Everything else comes from the depth pixels: each object's pixels are
back-projected through the camera's intrinsics and pose to world points, and its footprint is
the minimum-area rectangle of those points in the belt plane; the box's height is the highest
points' height above the belt (``CameraConfig.top_percentile``). Centre, yaw and the sorted box extents follow, and the block /
rod class and the arm count come from ``objects.classify`` with today's thresholds.

A view is *complete* when no part of the object touches the image border or an arm's pixels
(the arms pass between the camera and the belt; ``CameraConfig.occlusion_pixels``); only
complete views are used to plan a pick.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import mujoco
import numpy as np
from scipy.spatial import ConvexHull, QhullError

from mjx_grasp import objects
from mjx_grasp.config import CameraConfig, SceneConfig
from mjx_grasp.modes import Mode

CAMERA = "overhead"


def add_camera(spec: mujoco.MjSpec, cfg: CameraConfig) -> None:
    """The overhead camera, looking down (-z), the image's right along +y, its up along -x."""
    cam = spec.worldbody.add_camera(name=CAMERA, pos=list(cfg.pos), fovy=cfg.fovy)
    cam.alt.type = mujoco.mjtOrientation.mjORIENTATION_XYAXES
    cam.alt.xyaxes = [0.0, 1.0, 0.0, -1.0, 0.0, 0.0]


@dataclass
class Detection:
    """One foreign object as one frame shows it."""

    geom: int  # the segment's id (which object), as the segmentation gives it
    time: float  # s: the frame's simulated time
    centre: np.ndarray  # (3,) the box's centre, world (z: half its height above the belt)
    yaw: float  # world yaw of the footprint's long side
    extents: np.ndarray  # (3,) sorted d1 >= d2 >= d3 (m)
    pixels: int
    complete: bool  # nothing of it at the image border or next to an arm

    @property
    def shape(self) -> objects.Shape:
        return objects.classify(self.extents)[0]

    @property
    def mode(self) -> Mode:
        return objects.classify(self.extents)[1]


def intrinsics(cfg: CameraConfig) -> float:
    """Focal length in pixels (square pixels; MuJoCo's fovy is the vertical field of view)."""
    return 0.5 * cfg.height / math.tan(math.radians(cfg.fovy) / 2)


def back_project(rows: np.ndarray, cols: np.ndarray, depth: np.ndarray, cam_pos: np.ndarray, cam_mat: np.ndarray,
                 cfg: CameraConfig) -> np.ndarray:
    """World points (n, 3) of pixels (row, col) at ``depth`` (m along the viewing axis). MuJoCo's
    camera frame looks along -z with x to the image's right and y to its top; row 0 is the top."""
    f = intrinsics(cfg)
    x = (cols + 0.5 - cfg.width / 2) / f * depth
    y = -(rows + 0.5 - cfg.height / 2) / f * depth
    local = np.stack([x, y, -depth], -1)
    return local @ cam_mat.T + cam_pos


def min_area_rectangle(xy: np.ndarray) -> tuple[np.ndarray, float, float, float]:
    """The smallest-area rectangle around points (n, 2): centre (2,), long side, short side,
    and the long side's yaw (rad, in (-pi/2, pi/2]). One edge of it lies on the hull."""
    try:
        hull = xy[ConvexHull(xy).vertices]
    except (QhullError, ValueError):  # collinear or too few points
        hull = xy
    best = None
    edges = np.roll(hull, -1, 0) - hull
    for e in edges:
        n = np.linalg.norm(e)
        if n < 1e-9:
            continue
        u = e / n
        w = np.array([-u[1], u[0]])
        a, b = hull @ u, hull @ w
        area = (a.max() - a.min()) * (b.max() - b.min())
        if best is None or area < best[0]:
            best = (area, u, w, a, b)
    if best is None:
        return xy.mean(0), 0.0, 0.0, 0.0
    _, u, w, a, b = best
    centre = u * (a.max() + a.min()) / 2 + w * (b.max() + b.min()) / 2
    la, lb = a.max() - a.min(), b.max() - b.min()
    axis = u if la >= lb else w
    yaw = math.atan2(axis[1], axis[0])
    if yaw <= -math.pi / 2:
        yaw += math.pi
    elif yaw > math.pi / 2:
        yaw -= math.pi
    return centre, max(la, lb), min(la, lb), yaw


def box_of_points(points: np.ndarray, belt_top: float, top_percentile: float) -> tuple[np.ndarray, float, np.ndarray]:
    """Centre (3,), yaw and sorted extents (3,) of the box standing on the belt around world
    points (n, 3): the footprint's minimum-area rectangle and the height of the top (the
    ``top_percentile`` percentile of the points' heights)."""
    centre, long_side, short_side, yaw = min_area_rectangle(points[:, :2])
    height = max(float(np.percentile(points[:, 2], top_percentile)) - belt_top, 1e-3)
    extents = np.sort([long_side, short_side, height])[::-1]
    return np.array([centre[0], centre[1], belt_top + height / 2]), yaw, extents


def true_box(obj: objects.ForeignObject, pos: np.ndarray, rot: np.ndarray, belt_top: float, top_percentile: float
             ) -> tuple[np.ndarray, float, np.ndarray]:
    """The same box from the object's true hull at its true pose (the ground truth the
    detections are scored against)."""
    return box_of_points(objects.posed(obj.mesh.vertices, rot, pos), belt_top, top_percentile)


class Camera:
    """Renders the overhead camera's depth and segmentation and reads the foreign objects off them."""

    def __init__(self, model: mujoco.MjModel, cfg: CameraConfig, scene: SceneConfig, object_geoms: np.ndarray,
                 arm_geoms: np.ndarray, rng: np.random.Generator) -> None:
        self.model, self.cfg, self.scene, self.rng = model, cfg, scene, rng
        self.renderer = mujoco.Renderer(model, cfg.height, cfg.width)
        self.cam = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_CAMERA, CAMERA)
        self.object_geoms = set(int(g) for g in object_geoms)
        self.arm_geoms = np.asarray(arm_geoms, int)
        self.frames = 0

    def close(self) -> None:
        self.renderer.close()

    def render(self, data: mujoco.MjData) -> tuple[np.ndarray, np.ndarray]:
        """Depth (H, W) in metres, with the camera's noise, and the geom id of each pixel (-1: none)."""
        r = self.renderer
        r.enable_depth_rendering()
        r.update_scene(data, camera=self.cam)
        depth = r.render().astype(float)
        r.disable_depth_rendering()
        r.enable_segmentation_rendering()
        r.update_scene(data, camera=self.cam)
        seg = r.render()
        r.disable_segmentation_rendering()
        ids = np.where(seg[..., 1] == int(mujoco.mjtObj.mjOBJ_GEOM), seg[..., 0], -1)
        if self.cfg.depth_noise > 0:
            depth = depth + self.rng.normal(0.0, self.cfg.depth_noise, depth.shape)
        self.frames += 1
        return depth, ids

    def detect(self, data: mujoco.MjData) -> list[Detection]:
        """Every foreign object seen in a frame rendered now."""
        depth, ids = self.render(data)
        cam_pos, cam_mat = data.cam_xpos[self.cam], data.cam_xmat[self.cam].reshape(3, 3)
        arm_mask = np.isin(ids, self.arm_geoms)
        if arm_mask.any():  # grown by a few pixels: an object next to an arm may be partly under it
            grown = arm_mask.copy()
            for _ in range(self.cfg.occlusion_pixels):
                grown[1:] |= grown[:-1]
                grown[:-1] |= grown[1:]
                grown[:, 1:] |= grown[:, :-1]
                grown[:, :-1] |= grown[:, 1:]
            arm_mask = grown
        out = []
        for g in np.unique(ids):
            if int(g) not in self.object_geoms:
                continue
            rows, cols = np.nonzero(ids == g)
            if len(rows) < self.cfg.min_pixels:
                continue
            border = rows.min() == 0 or cols.min() == 0 or rows.max() == self.cfg.height - 1 or cols.max() == self.cfg.width - 1
            occluded = bool(arm_mask[rows, cols].any())
            points = back_project(rows, cols, depth[rows, cols], cam_pos, cam_mat, self.cfg)
            centre, yaw, extents = box_of_points(points, self.scene.belt_top, self.cfg.top_percentile)
            out.append(Detection(geom=int(g), time=float(data.time), centre=centre, yaw=yaw, extents=extents,
                                 pixels=len(rows), complete=not (border or occluded)))
        return out
