"""The dispatcher: which arm (or both) takes which detected object, and when.

Each detected object becomes a job for one arm (a block) or both (a rod-like object), by its
detected class. A job can start only while its pre-grasp points are inside its arms' reachable
areas and will stay there until the grip, ``lead`` seconds later (a block's ``reach_lead``, a
rod's ``rod_reach_lead``: the reach and the approach must finish before the belt carries the
points out); ``Window`` is that interval, computed from
the detected position and the belt's speed. The rule, in order:

1. **Earliest deadline first.** Among the jobs that can start now, the one whose window closes
   soonest goes first: an object about to leave is taken before one that will still be in
   reach later (priority by time to the boundary).
2. **A rod reserves both arms.** While a rod's window is open, or opens within a block's cycle,
   no block starts unless its own deadline is sooner than the rod's: otherwise the block would
   keep an arm busy through the rod's window and the rod would pass.
3. **Free arms get the most urgent blocks** by the assignment that maximises the summed
   urgency (1 / seconds to the deadline) over the free arms and the startable blocks, solved
   with the Hungarian method (``scipy.optimize.linear_sum_assignment``); with two arms it is
   also the exhaustive best.

Arms do not return to a fixed order: a block upstream can go to arm 1 and the next to arm 2 or
arm 1 again, whichever is free while the block is in its area.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.optimize import linear_sum_assignment

from mjx_grasp import reach as reach_core
from mjx_grasp.config import CellConfig, SceneConfig
from mjx_grasp.observation import N_AGENTS

WINDOW_STEP = 0.01  # m of belt between the positions a window is judged at


@dataclass(frozen=True)
class Window:
    """When (s, simulated) a job's points are all in their arms' areas: [opens, closes]."""

    opens: float
    closes: float

    def startable(self, now: float, lead: float) -> bool:
        return self.opens <= now <= self.closes - lead


def window(points: np.ndarray, arms: tuple[int, ...], at: float, speed: float, scene: SceneConfig,
           horizon: float = 30.0) -> Window | None:
    """The window of pre-grasp points (2, 3) known at time ``at`` on a belt at ``speed`` m/s
    (along +y): the first interval, from ``at`` on, in which every point of ``arms`` lies in its
    arm's reachable area (``reach.in_reach_area``); None if there is none within ``horizon`` s."""
    has = np.isin(np.arange(N_AGENTS), arms)
    n = int(horizon * speed / WINDOW_STEP) + 1
    shifts = WINDOW_STEP * np.arange(n)
    moved = points[None] + shifts[:, None, None] * np.array([0.0, 1.0, 0.0])
    run = first_run(np.all(reach_core.in_reach_area(moved, scene, np) | ~has, axis=-1))
    if run is None:
        return None
    return Window(opens=at + shifts[run[0]] / speed, closes=at + shifts[run[1]] / speed)


def first_run(flags: np.ndarray) -> tuple[int, int] | None:
    """(first, last) index of the first run of True in ``flags``; None if there is none."""
    if not flags.any():
        return None
    first = int(np.argmax(flags))
    after = flags[first:]
    return first, first + (int(np.argmin(after)) if not after.all() else len(after)) - 1


@dataclass(frozen=True)
class Candidate:
    """A detected object waiting for its arms."""

    key: int  # the object's id in the cell
    arms: tuple[int, ...]  # (a,) for a block: the arm whose window this is; (0, 1) for a rod
    window: Window


def lead(arms: tuple[int, ...], cell: CellConfig) -> float:
    """Seconds from a pick's start to its grip: a block's (one arm) or a rod's (both)."""
    return cell.rod_reach_lead if len(arms) == 2 else cell.reach_lead


def choose(candidates: list[Candidate], free: tuple[int, ...], now: float, cell: CellConfig
           ) -> list[tuple[int, tuple[int, ...]]]:
    """The jobs to start now: (object key, arms) pairs by the rule above. ``candidates`` may
    list one object once per arm that could take it (a block passes both arms' areas)."""
    startable = [c for c in candidates if c.window.startable(now, lead(c.arms, cell))]
    out: list[tuple[int, tuple[int, ...]]] = []
    rods = [c for c in candidates if len(c.arms) == 2 and c.window.opens <= now + cell.block_cycle
            and c.window.closes - cell.rod_reach_lead >= now]
    urgent_rod = min(rods, key=lambda c: c.window.closes, default=None)
    if urgent_rod is not None and urgent_rod in startable and set(free) == {0, 1}:
        return [(urgent_rod.key, (0, 1))]
    blocks = [c for c in startable if len(c.arms) == 1 and c.arms[0] in free
              and (urgent_rod is None or c.window.closes < urgent_rod.window.closes)]
    keys = sorted({c.key for c in blocks})
    if not blocks:
        return out
    arms = sorted({c.arms[0] for c in blocks})
    benefit = np.full((len(arms), len(keys)), -1e9)
    for c in blocks:
        benefit[arms.index(c.arms[0]), keys.index(c.key)] = 1.0 / max(c.window.closes - now, 1e-3)
    rows, cols = linear_sum_assignment(benefit, maximize=True)
    for r, k in zip(rows, cols):
        if benefit[r, k] > -1e9:
            out.append((keys[k], (arms[r],)))
    return out
