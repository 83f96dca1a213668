"""Where a carry lands the object: at the mirror of its grasp (x -> -x) in the placement area,
moved as far as its footprint needs to lie inside the rim, and the carries a grip tries in turn
(``carry_options``: landings along y, the transfer's ways round, the lift heights)."""

from __future__ import annotations

import math
from collections.abc import Iterator

import numpy as np

from mjx_grasp.config import SequenceConfig
from mjx_grasp.pick_place.task import ROD_CENTRE_Y
from mjx_grasp.pick_place.transfer import transfer_turns
from mjx_grasp.pick_place.world import PLACEMENT_RIM_WALL, PickPlaceWorld


def landing_shift(world: PickPlaceWorld, grasp: np.ndarray, points: np.ndarray, seq: SequenceConfig,
                  offset: float = 0.0, across: bool = False) -> tuple[float, float]:
    """How far (x, y) the carry's landing moves from the mirror of the grasp points (2, 3) so
    that the held object's points (n, 3) land ``seq.placement_plan_margin`` inside the placement
    area's rim: along y by ``offset`` and back inside its ends. A rod lands centred, as the
    task sampler centres it, where both arms reach it. With ``across`` (the conveyor cell: an
    object anywhere across the belt, a rod anywhere along its window) the landing is also moved
    in x, and a rod is moved only as far as its ends need, like a block (the offsets tried in
    turn move it further)."""
    s = world.scene
    room = PLACEMENT_RIM_WALL + seq.placement_plan_margin
    dx = 0.0
    if across:  # where the transfer to the plain mirror would put the points, then fit in x and y
        landed = _mirrored(world, grasp, points)
        # a little more room: the fit is made before the shift turns a one-arm transfer a little more
        room += seq.landing_slack
        x, y = landed[:, 0], landed[:, 1] + offset
        dx = max(0.0, s.placement_x[0] + room - x.min()) + min(0.0, s.placement_x[1] - room - x.max())
    else:
        y = points[:, 1] + offset
    dy = offset + max(0.0, s.belt_y[0] + room - y.min()) + min(0.0, s.belt_y[1] - room - y.max())
    if world.task.dual and not across:
        centre = float(grasp[list(world.task.arms), 1].mean())
        dy = float(np.clip(centre + offset, -ROD_CENTRE_Y, ROD_CENTRE_Y)) - centre
    return dx, dy


def _mirrored(world: PickPlaceWorld, grasp: np.ndarray, points: np.ndarray) -> np.ndarray:
    """Points (n, 3) held at the grasp points (2, 3), where the unshifted transfer lands them:
    two arms translate them (the grasp centre's x to -x); one arm turns them about its base
    with the flange (wrist 3 is held), the TCP going to its mirror point."""
    if world.task.dual:
        return points + np.array([-(grasp[0, 0] + grasp[1, 0]), 0.0, 0.0])
    a = world.task.arms[0]
    rel = grasp[a] - world.bases[a]
    turn = math.atan2(rel[1], -rel[0]) - math.atan2(rel[1], rel[0])
    c, s_ = math.cos(turn), math.sin(turn)
    rot = np.array([[c, -s_, 0.0], [s_, c, 0.0], [0.0, 0.0, 1.0]])
    return (points - grasp[a]) @ rot.T + world.bases[a] + rel * np.array([-1.0, 1.0, 1.0])


def carry_options(world: PickPlaceWorld, grasp: np.ndarray, seq: SequenceConfig) -> Iterator[tuple[float, float, str]]:
    """The carries from the grasp points (2, 3) worth planning, in the order tried: (lift
    height, landing offset along y, transfer turn); the usual lift first, every landing of
    ``seq.landing_offsets`` and turn, then the high lift."""
    for lift in dict.fromkeys((seq.lift_height, seq.high_lift_height)):
        for offset in seq.landing_offsets:
            for turn in transfer_turns(world, grasp):
                yield lift, offset, turn
