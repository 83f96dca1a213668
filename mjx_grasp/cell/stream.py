"""The stream on the belt: foreign objects arriving at random among coal lumps.

Arrivals are a Poisson stream (exponential gaps at ``CellConfig.rate`` per minute), each a
kind drawn from the mix and a fresh trimesh object. An object comes onto the belt at
``feed_y`` (upstream of both arms, in the camera's view) lying on its largest face; slender
ones lie roughly along the belt, as they must on a belt narrower than they are long. A feeder
cannot drop an object onto another: an arrival whose footprint would overlap the last ones'
waits until the belt has carried them clear (``CellConfig.feed_tries``, ``feed_wait``).

Coal lies on the belt slab from the start, in the slab's own frame, at ``coal_per_metre``,
clear of where each foreign object will land (``coal_clearance``), so what reaches the arms is
what a camera would see on a real belt: objects among lumps.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from mjx_grasp import objects
from mjx_grasp.config import CellConfig, EnvConfig, SceneConfig
from mjx_grasp.modes import Mode
from mjx_grasp.pick_place.task import Placed, lay_on_belt


@dataclass
class Arrival:
    """One foreign object of the stream: when it comes onto the belt and how it lies there."""

    index: int
    time: float  # s of simulated time when it lands at ``placed`` (its y is the feed line)
    placed: Placed  # its pose on the belt at that moment

    @property
    def kind(self) -> str:
        return self.placed.obj.kind

    @property
    def slab_y(self) -> float:
        """Where it lies in the belt slab's own frame (the slab at 0 at time 0)."""
        return float(self.placed.pos[1])


@dataclass
class CoalLump:
    mesh: int  # index into the stream's coal meshes
    placed: Placed  # in the slab's frame (the world's at time 0)


@dataclass
class Stream:
    arrivals: list[Arrival]
    coal_meshes: list[objects.ForeignObject]
    coal: list[CoalLump]
    horizon: float  # s: the run lasts until the last arrival has had time to pass the cell


def arrival_times(rng: np.random.Generator, rate: float, minutes: float) -> np.ndarray:
    """Times (s) of a Poisson stream of ``rate`` per minute over ``minutes``: exponential gaps."""
    times, t = [], 0.0
    while True:
        t += float(rng.exponential(60.0 / rate))
        if t >= 60.0 * minutes:
            return np.array(times)
        times.append(t)


def draw_kinds(rng: np.random.Generator, n: int, mix: tuple[tuple[str, float], ...]) -> list[str]:
    names = [k for k, _ in mix]
    weights = np.array([w for _, w in mix], float)
    return [names[i] for i in rng.choice(len(names), size=n, p=weights / weights.sum())]


def _footprint(placed: Placed) -> tuple[np.ndarray, np.ndarray]:
    lo, hi = placed.aabb()
    return lo[:2], hi[:2]


def _overlaps(a: tuple[np.ndarray, np.ndarray], b: tuple[np.ndarray, np.ndarray], gap: float) -> bool:
    return bool(np.all(a[0] <= b[1] + gap) and np.all(a[1] >= b[0] - gap))


def _pose(rng: np.random.Generator, obj: objects.ForeignObject, y: float, scene: SceneConfig, env: EnvConfig,
          edge_margin: float) -> Placed | None:
    """A random rest pose with its centre on the line ``y``, on the belt; None if it does not fit."""
    if obj.grasp == Mode.DUAL:  # slender: along the belt, within the rod angle the dual grasp takes
        yaw = math.pi / 2 + float(rng.uniform(-env.rod_max_angle, env.rod_max_angle))
    else:
        yaw = float(rng.uniform(-math.pi, math.pi))
    x = float(rng.uniform(*scene.belt_x))
    placed = lay_on_belt(obj, np.array([x, y]), yaw, scene.belt_top)
    lo, hi = placed.aabb()
    if lo[0] < scene.belt_x[0] + edge_margin or hi[0] > scene.belt_x[1] - edge_margin:
        return None
    return placed


def draw_stream(rng: np.random.Generator, cell: CellConfig, scene: SceneConfig = SceneConfig(),
                env: EnvConfig = EnvConfig()) -> Stream:
    """The whole run's arrivals and coal, drawn up front from ``rng``."""
    times = arrival_times(rng, cell.rate, cell.minutes)
    kinds = draw_kinds(rng, len(times), cell.mix)
    v = cell.belt_speed
    arrivals: list[Arrival] = []
    for t, kind in zip(times, kinds):
        obj = objects.make_object(kind, rng)
        t = float(t)
        while True:  # a pose clear of the objects already on the belt near the feed, or wait
            recent = [_footprint(slab_pose(a, v)) for a in arrivals[-4:]]  # where they lie on the slab
            placed = None
            for _ in range(cell.feed_tries):
                # drawn in the slab's frame: the feed line is at feed_y - v t there
                p = _pose(rng, obj, cell.feed_y - v * t, scene, env, cell.edge_margin)
                if p is not None and not any(_overlaps(_footprint(p), r, cell.coal_clearance / 2) for r in recent):
                    placed = p
                    break
            if placed is not None:
                break
            t += cell.feed_wait
        world_pose = Placed(obj=placed.obj, pos=placed.pos + np.array([0.0, v * t, 0.0]), rot=placed.rot,
                            yaw=placed.yaw)
        arrivals.append(Arrival(index=len(arrivals), time=t, placed=world_pose))
    last = max([a.time for a in arrivals], default=0.0)
    horizon = max(60.0 * cell.minutes, last) + (cell.exit_y - cell.feed_y) / v + 1.0
    coal_meshes = [objects.make_coal(rng) for _ in range(cell.coal_meshes)]
    coal = _draw_coal(rng, arrivals, coal_meshes, cell, scene, horizon)
    return Stream(arrivals=arrivals, coal_meshes=coal_meshes, coal=coal, horizon=horizon)


def slab_pose(arrival: Arrival, belt_speed: float) -> Placed:
    """The arrival's pose in the belt slab's frame."""
    p = arrival.placed
    return Placed(obj=p.obj, pos=p.pos - np.array([0.0, belt_speed * arrival.time, 0.0]), rot=p.rot, yaw=p.yaw)


def _draw_coal(rng: np.random.Generator, arrivals: list[Arrival], meshes: list[objects.ForeignObject],
               cell: CellConfig, scene: SceneConfig, horizon: float) -> list[CoalLump]:
    """Lumps along the slab from the exit line down to where the last arrival lands, clear of
    every foreign object's footprint there and of each other."""
    v = cell.belt_speed
    y_hi = cell.exit_y
    y_lo = cell.feed_y - v * horizon
    n = int(round(cell.coal_per_metre * (y_hi - y_lo)))
    keep_out = [_footprint(slab_pose(a, v)) for a in arrivals]
    lumps: list[CoalLump] = []
    boxes: list[tuple[np.ndarray, np.ndarray]] = []
    for y in np.sort(rng.uniform(y_lo, y_hi, n)):  # along the belt, so the last few are the neighbours
        for _ in range(10):
            k = int(rng.integers(len(meshes)))
            lump = lay_on_belt(meshes[k], np.array([rng.uniform(*scene.belt_x), y]), float(rng.uniform(-math.pi, math.pi)),
                               scene.belt_top)
            box = _footprint(lump)
            if box[0][0] < scene.belt_x[0] + cell.edge_margin or box[1][0] > scene.belt_x[1] - cell.edge_margin:
                continue
            if any(_overlaps(box, b, cell.coal_clearance) for b in keep_out if abs(b[0][1] - y) < 2.0):
                continue
            if any(_overlaps(box, b, 0.01) for b in boxes[-6:]):
                continue
            lumps.append(CoalLump(mesh=k, placed=lump))
            boxes.append(box)
            break
    return lumps
