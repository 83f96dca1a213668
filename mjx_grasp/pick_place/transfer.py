"""The transfer: carrying the lifted object from above the belt to above the placement area.

One arm: a base rotation at constant height (the radius changing linearly if the landing
moves), the shorter way round if that is clear, else away from the other arm (``TURNS``).
Two arms: both TCPs moved in lock step along -x at constant y and height (Eq. 34-41), so the
grasp points keep their distance, crossing the bases' line where both arms keep a tool-down pose.
Two arms that let their object go into a trough in front of the platform (the conveyor cell's
chutes, ``add_drop_turn``) move it as one rigid body instead: turned along the trough and carried
towards the bases, never across their line.
"""

from __future__ import annotations

import math

import numpy as np

from mjx_grasp.pick_place.script import Script
from mjx_grasp.pick_place.task import ROD_CENTRE_Y
from mjx_grasp.pick_place.trajectory import Unreachable, ik_path, ramp
from mjx_grasp.pick_place.world import FINGERS_CLOSED, PickPlaceWorld

# A one-arm transfer turns the base the shorter way round first; where that is not clear, the
# way away from the other arm
TURNS = ("shorter", "away")


def transfer_turns(world: PickPlaceWorld, grasp: np.ndarray) -> tuple[str, ...]:
    """The ways round (of ``TURNS``) worth planning for a transfer from the grasp points
    (2, 3): one where the shorter turn is the one away from the other arm, or for two arms."""
    if world.task.dual:
        return TURNS[:1]
    a = world.task.arms[0]
    rel = grasp[a] - world.bases[a]
    phi0 = math.atan2(rel[1], rel[0])
    phi1 = math.atan2(rel[1], -rel[0])
    return TURNS[:1] if abs(_turn(a, phi0, phi1, "shorter") - _turn(a, phi0, phi1, "away")) < 1e-9 else TURNS


def add_transfer(script: Script, top: np.ndarray, yaw: dict[int, float], n: int,
                 shift: tuple[float, float] = (0.0, 0.0), turn: str = TURNS[0],
                 progress: np.ndarray | None = None, below: np.ndarray | None = None) -> np.ndarray:
    """Carry the object in n steps from above the belt to above the mirror of its position
    (x -> -x; then moved by ``shift`` in x and y) in the placement area; returns where the TCPs
    end (2, 3). One arm may follow a blended carry's profile (``plan.blend_profile``):
    ``progress`` (n,), the share of the way done at each step (default evenly, k / n), and
    ``below`` (n,), m under ``top``'s height still to climb there."""
    if script.world.task.dual:
        if progress is not None or below is not None:
            raise ValueError("two arms' lock-step transfer is not blended with the lift")
        ends = _lock_step_ends(top) + np.array([shift[0], shift[1], 0.0])
        start_y, end_y = top[:, 1].mean(), ends[:, 1].mean()
        # A crossing passes each TCP by its arm's base at its grasp point's distance from the
        # base's line; too near it there is no tool-down pose. The straight line (a rod about the
        # middle), else the crossing moved as little as the sampler's range allows, else through
        # the middle: each TCP as far from its base as the grasp separation lets it be.
        straight = max(abs(start_y), abs(end_y)) <= ROD_CENTRE_Y
        crossings = ([None] if straight else []) + list(dict.fromkeys(
            [float(np.clip(start_y, -ROD_CENTRE_Y, ROD_CENTRE_Y)), 0.0]))
        for centred_y in crossings:
            mark = script.mark()
            try:
                if centred_y is None:
                    script.line("transfer", top, ends, n, FINGERS_CLOSED, yaw)
                    return ends
                a = top - np.array([0.0, start_y - centred_y, 0.0])
                b = _lock_step_ends(a) + np.array([shift[0], 0.0, 0.0])
                b[:, 1] += (float(np.clip(end_y, -ROD_CENTRE_Y, ROD_CENTRE_Y)) if centred_y else 0.0) - centred_y
                for start, end in ((top, a), (a, b), (b, ends)):
                    if np.abs(end - start).max() > 1e-9:
                        steps = max(2, round(n * float(np.abs(end - start).max()) / float(np.abs(ends - top).max() + 1e-9)))
                        script.line("transfer", start, end, steps, FINGERS_CLOSED, yaw)
                return ends
            except Unreachable:
                script.undo(mark)
                if centred_y == crossings[-1]:
                    raise
        return ends
    a = script.arms[0]
    base = script.world.bases[a]
    path = _base_rotation(a, base, top[a], n, shift, turn, progress)
    if below is not None:
        path[:, 2] -= below
    script.add("transfer", {a: ik_path(path, base, script.last(a))}, FINGERS_CLOSED)  # wrist3 held
    ends = top.copy()
    ends[a] = path[-1]
    return ends


def add_drop_turn(script: Script, top: np.ndarray, yaw: dict[int, float], n: int, centre: np.ndarray,
                  progress: np.ndarray | None = None, below: np.ndarray | None = None) -> np.ndarray:
    """Two arms: carry the held object in n steps as one rigid body from above the belt (TCPs
    ``top`` (2, 3)) until the TCPs' centre is over ``centre`` (x, y; height kept) with the
    line between the grasp points along y (the object turned the shorter way, about the
    centre, evenly along the move: the grip bears the least torque); each gripper turns with it.
    ``progress`` and ``below`` (n,): a blended carry's profile, as ``add_transfer``'s.
    Returns where the TCPs end (2, 3)."""
    arms = list(script.arms)
    c0 = top[arms].mean(0)
    axis = top[arms[1]] - top[arms[0]]
    psi = math.atan2(axis[1], axis[0])
    turn = (math.pi / 2 - psi + math.pi / 2) % math.pi - math.pi / 2  # to +y or -y, whichever is nearer
    s = np.arange(1, n + 1) / n if progress is None else progress
    angle = turn * s
    c1 = np.array([centre[0], centre[1], c0[2]])
    centres = c0 + s[:, None] * (c1 - c0)
    cos, sin = np.cos(angle), np.sin(angle)
    moves, ends = {}, top.copy()
    for a in arms:
        r = top[a] - c0
        path = centres + np.stack([cos * r[0] - sin * r[1], sin * r[0] + cos * r[1], np.full(n, r[2])], -1)
        if below is not None:
            path[:, 2] -= below
        moves[a] = ik_path(path, script.world.bases[a], script.last(a), yaw[a] + angle)
        ends[a] = path[-1]
    script.add("transfer", moves, FINGERS_CLOSED)
    return ends


def _lock_step_ends(top: np.ndarray) -> np.ndarray:
    """Two arms: both TCPs shifted along x by the same amount, taking the grasp points' centre
    from x to -x; y and height stay, so the points keep their distance."""
    shift = np.array([-(top[0, 0] + top[1, 0]), 0.0, 0.0])
    return top + shift


def _turn(arm: int, phi0: float, phi1: float, turn: str) -> float:
    """The base's signed turn (rad) from azimuth ``phi0`` to ``phi1``: the shorter way, or the
    way away from the other arm (arm 1, at y < 0, clockwise; arm 2 anticlockwise)."""
    if turn not in TURNS:
        raise ValueError(f"turn must be one of {TURNS}, got {turn!r}")
    if turn == "shorter":
        return (phi1 - phi0 + math.pi) % (2 * math.pi) - math.pi
    d = phi1 - phi0
    if arm == 0:
        return d - 2 * math.pi if d > 0 else d
    return d + 2 * math.pi if d < 0 else d


def _base_rotation(arm: int, base: np.ndarray, start: np.ndarray, n: int,
                   shift: tuple[float, float] = (0.0, 0.0), turn: str = TURNS[0],
                   progress: np.ndarray | None = None) -> np.ndarray:
    """One arm: n TCP points (n, 3) swinging about the arm's base at constant height from
    ``start`` to its mirror point (x -> -x, then moved by ``shift`` in x and y), turning
    ``turn`` round; the radius changes linearly if ``shift`` moves the end (else it stays
    constant). ``progress`` (n,): the share of the way at each point (default evenly)."""
    rel = start - base
    radius, phi0 = math.hypot(rel[0], rel[1]), math.atan2(rel[1], rel[0])
    end = np.array([-rel[0] + shift[0], rel[1] + shift[1]])
    radius1, phi1 = math.hypot(*end), math.atan2(end[1], end[0])  # the (moved) mirror point, same height
    turned = phi0 + _turn(arm, phi0, phi1, turn)
    if progress is None:
        phis, radii = ramp(phi0, turned, n), ramp(radius, radius1, n)
    else:
        phis, radii = (1 - progress) * phi0 + progress * turned, (1 - progress) * radius + progress * radius1
    return np.stack([base[0] + radii * np.cos(phis), base[1] + radii * np.sin(phis), np.full(n, start[2])], -1)
