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
        self.renderer = DepthSegmentation(model, cfg.height, cfg.width)
        self.cam = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_CAMERA, CAMERA)
        self.arm_geoms = np.asarray(arm_geoms, int)
        # by geom id + 1 (0: background): whether a pixel's geom is an arm's, a foreign object's
        self._is_arm = np.zeros(model.ngeom + 1, bool)
        self._is_arm[self.arm_geoms + 1] = True
        self._is_object = np.zeros(model.ngeom + 1, bool)
        self._is_object[np.asarray(object_geoms, int) + 1] = True
        self.frames = 0

    def close(self) -> None:
        self.renderer.close()

    def render(self, data: mujoco.MjData) -> tuple[np.ndarray, np.ndarray]:
        """Depth (H, W) in metres, before the camera's noise, and the geom id of each pixel (-1: none)."""
        self.frames += 1
        return self.renderer.render(data, self.cam)

    def detect(self, data: mujoco.MjData) -> list[Detection]:
        """Every foreign object seen in a frame rendered now."""
        depth, ids = self.render(data)
        cam_pos, cam_mat = data.cam_xpos[self.cam], data.cam_xmat[self.cam].reshape(3, 3)
        arm_mask = self._is_arm[ids + 1]
        if arm_mask.any():  # grown by a few pixels: an object next to an arm may be partly under it
            grown = arm_mask.copy()
            for _ in range(self.cfg.occlusion_pixels):
                grown[1:] |= grown[:-1]
                grown[:-1] |= grown[1:]
                grown[:, 1:] |= grown[:, :-1]
                grown[:, :-1] |= grown[:, 1:]
            arm_mask = grown
        out = []
        counts = np.bincount(ids.ravel() + 1, minlength=len(self._is_object))
        for g in np.flatnonzero((counts > 0) & self._is_object) - 1:  # the objects in view, by geom id
            rows, cols = np.nonzero(ids == g)
            if len(rows) < self.cfg.min_pixels:
                continue
            border = rows.min() == 0 or cols.min() == 0 or rows.max() == self.cfg.height - 1 or cols.max() == self.cfg.width - 1
            occluded = bool(arm_mask[rows, cols].any())
            z = depth[rows, cols]
            if self.cfg.depth_noise > 0:  # each pixel's own error, drawn for the pixels that are read
                z = z + self.rng.normal(0.0, self.cfg.depth_noise, z.shape)
            points = back_project(rows, cols, z, cam_pos, cam_mat, self.cfg)
            centre, yaw, extents = box_of_points(points, self.scene.belt_top, self.cfg.top_percentile)
            out.append(Detection(geom=int(g), time=float(data.time), centre=centre, yaw=yaw, extents=extents,
                                 pixels=len(rows), complete=not (border or occluded)))
        return out


class DepthSegmentation:
    """Depth and segmentation of one camera from a single render. MuJoCo's ``Renderer`` draws
    its depth image in segmentation mode too (flat colours, no lighting), so one pass in that
    mode and one read of both buffers give the same two images as its two passes, at half
    the cost (rendering is most of a cell run's wall time on a CPU)."""

    def __init__(self, model: mujoco.MjModel, height: int, width: int) -> None:
        glob = model.vis.global_
        if width > glob.offwidth or height > glob.offheight:
            raise ValueError(f"camera image {width} x {height} is larger than the model's offscreen buffer "
                             f"({glob.offwidth} x {glob.offheight})")
        self.model, self.height, self.width = model, height, width
        self.gl = mujoco.GLContext(width, height)
        self.gl.make_current()
        self.context = mujoco.MjrContext(model, mujoco.mjtFontScale.mjFONTSCALE_150.value)
        mujoco.mjr_setBuffer(mujoco.mjtFramebuffer.mjFB_OFFSCREEN.value, self.context)
        self.context.readDepthMap = mujoco.mjtDepthMap.mjDEPTH_ZEROFAR
        self.scene = mujoco.MjvScene(model=model, maxgeom=10_000)
        self.scene.flags[mujoco.mjtRndFlag.mjRND_SEGMENT] = True
        self.scene.flags[mujoco.mjtRndFlag.mjRND_IDCOLOR] = True
        self.option, self.camera = mujoco.MjvOption(), mujoco.MjvCamera()
        self.camera.type = mujoco.mjtCamera.mjCAMERA_FIXED
        self.rect = mujoco.MjrRect(0, 0, width, height)
        self._rgb = np.empty((height, width, 3), np.uint8)
        self._z = np.empty((height, width), np.float32)

    def close(self) -> None:
        if self.gl is not None:
            self.context.free()
            self.gl.free()
            self.gl = None

    def render(self, data: mujoco.MjData, camera: int) -> tuple[np.ndarray, np.ndarray]:
        """Depth (H, W) in metres along the viewing axis (float64) and each pixel's geom id (-1: none)."""
        if self.gl is None:
            raise RuntimeError("the camera's renderer is closed")
        self.gl.make_current()
        self.camera.fixedcamid = camera
        mujoco.mjv_updateScene(self.model, data, self.option, None, self.camera, mujoco.mjtCatBit.mjCAT_ALL.value,
                               self.scene)
        mujoco.mjr_render(self.rect, self.scene, self.context)
        mujoco.mjr_readPixels(self._rgb, self._z, self.rect, self.context)
        # the depth buffer (reversed z, float32) to metres, in float64 as MuJoCo's Renderer does
        extent = self.model.stat.extent
        far, near = np.float32(self.model.vis.map.zfar * extent), np.float32(self.model.vis.map.znear * extent)
        c = np.float32(-0.5) * (-(far + near) / (far - near)) - np.float32(0.5)
        d = np.float32(-0.5) * (-(np.float32(2) * far * near) / (far - near))
        depth = (d / (self._z.astype(np.float64) + c)).astype(np.float32)[::-1].astype(float)
        # each pixel's colour is its segment's id + 1 (0: background)
        rgb = self._rgb.astype(np.uint32)
        segid = rgb[..., 0] + (rgb[..., 1] << 8) + (rgb[..., 2] << 16)
        lookup = np.full(self.scene.ngeom + 1, -1, np.int64)
        for g in self.scene.geoms[: self.scene.ngeom]:
            if g.segid != -1 and g.objtype == mujoco.mjtObj.mjOBJ_GEOM:
                lookup[g.segid + 1] = g.objid
        return depth, lookup[segid][::-1]
