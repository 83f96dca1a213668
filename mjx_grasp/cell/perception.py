"""What the cell makes of its camera's detections: each object's track (its latest complete
view), the first complete view scored against the truth, and the detected box as an object the
planner can plan a pick of (``detected_placed``). Planning never reads the true pose; only the
scoring here does."""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

import numpy as np
import trimesh

from mjx_grasp import objects
from mjx_grasp.cell.camera import Detection, true_box
from mjx_grasp.pick_place import Placed

if TYPE_CHECKING:
    from mjx_grasp.cell.cell import Cell

ELONGATED = 1.3  # an object whose footprint is this many times longer than wide has a yaw to score


def yaw_gap(a: float, b: float) -> float:
    """The angle between two axes (rad, in [0, pi/2]): a box's long side has no direction."""
    d = (a - b) % math.pi
    return min(d, math.pi - d)


def detected_placed(det: Detection, belt_top: float) -> Placed:
    """The detected box as a placed object the planner can use (its mesh is the box), standing
    as the camera saw it: its footprint's two sides on the belt, along the detected yaw, and
    its height up. (Laid on its largest face instead, a box whose height exceeds its
    footprint's short side would take the height into its footprint and its top would be
    planned lower than seen by the difference: a third of the gangue lumps' views, up to 11 mm
    under the 12 mm the palm keeps clear; docs/conveyor_cell.md, "The camera".)"""
    height = 2.0 * (float(det.centre[2]) - belt_top)  # the box's centre sits at half its height
    sides = list(det.extents)
    sides.pop(int(np.argmin(np.abs(np.asarray(sides) - height))))  # the sorted extents less the height
    long_side, short_side = sides
    mesh = trimesh.creation.box(extents=[long_side, short_side, height])
    # the mesh's axes of the sorted extents d1 >= d2 >= d3 (the box's minimum bounding box)
    axes = np.eye(3)[:, np.argsort([-long_side, -short_side, -height], kind="stable")]
    shape, mode = objects.classify(det.extents)
    box = objects.ForeignObject(kind="detected", mesh=mesh,
                                mbb=objects.MinimumBoundingBox(extents=np.array(det.extents), transform=np.eye(4),
                                                               axes=axes),
                                shape=shape, grasp=mode)
    c, s = math.cos(det.yaw), math.sin(det.yaw)
    rot = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])  # the mesh's x along the footprint's long side
    return Placed(obj=box, pos=np.array([det.centre[0], det.centre[1], belt_top + height / 2]), rot=rot, yaw=det.yaw)


def look(cell: Cell) -> None:
    """One camera frame: every object on the belt it shows is marked seen, a complete view
    becomes its track (``cell.tracks``), and the first complete view of each is scored against
    its true box (centre, height and, for an elongated one, yaw)."""
    w = cell.world
    busy = cell.picked()
    for det in cell.camera.detect(w.data):
        i = cell.geom_to_index.get(det.geom)
        if i is None or i not in cell.on_belt:
            continue
        rec = cell.records[i]
        if rec.first_seen is None:
            rec.first_seen = det.time
        if not det.complete or i in busy:  # a pick that fails may have moved it: a retry needs a view from after
            continue
        cell.tracks[i] = det
        if rec.detected_mode is None:  # the first complete view is scored against the truth
            rec.detected_mode, rec.detected_shape = det.mode.label, det.shape.value
            pos, rot = w.pose(i)
            centre, yaw, extents = true_box(cell.stream.arrivals[i].placed.obj, pos, rot, cell.scene.belt_top,
                                            cell.cfg.camera.top_percentile)
            rec.centre_error = float(np.linalg.norm(det.centre[:2] - centre[:2]))
            rec.height_error = 2 * float(abs(det.centre[2] - centre[2]))  # the box centres sit at half height
            if extents[0] > ELONGATED * extents[1]:
                rec.yaw_error = yaw_gap(det.yaw, yaw)
