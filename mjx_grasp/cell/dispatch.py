"""The dispatcher: which arm (or both) takes which detected object, and when.

Each detected object becomes a job for one arm (a block) or both (a rod-like object), by its
detected class. A job can start only inside its ``Window``: from when its arms may set off
(its points are in their reachable areas, or, with an intercept, will be a reach later) until
its grip, ``lead`` seconds after the start (a block's ``reach_lead``, a rod's
``rod_reach_lead``), would fall after the points leave those areas, less the room for one late
meeting (``last_start``); computed from the detected position and the belt's speed.

The rule: **plan the queue, start what the best plan starts now.** Every dispatch looks
ahead over the waiting jobs: for each order of the (at most ``CellConfig.plan_jobs``) most
urgent ones it builds the schedule a list scheduler would (each job in turn starts as early as
its window and its arms allow: a block on whichever arm can start it first, a rod when both
are free; an arm is then busy until the pick is expected to free it, ``free_at``: from its planned
motion, or a constant busy time; a block's arm is free over its bin, and starts its next job from
there or after its way home, ``earliest_start``; a job that cannot start inside its window is dropped), and
keeps the schedule that takes the most objects; among those, the first in earliest-deadline
order. The jobs that schedule starts now, on the free arms, are started. What this gets right that a greedy rule does not:

- **an object about to leave goes first** (earliest deadline first, when it costs nothing);
- **a rod takes both arms, and a block waits for it** when taking the block now would keep an
  arm busy through the rod's window, unless the block would otherwise be lost and the rod
  not (then the block goes, and the rod is dropped only if it must be);
- **a block goes to the arm that leaves the other free** for what is coming: the upstream
  arm is not given a block the downstream arm can still take after a rod; of two arms free to
  start it at once, it goes to the one whose window it has longer left (it lies deeper in that
  arm's area: taken at the far end of one arm's area, its lift may pass within the fence's
  margin of the other arm at home).

Arms do not return to a fixed order: a block upstream can go to arm 1 and the next to arm 2 or
arm 1 again, whichever the plan has free while the block is in its area.

**Arms keep out of each other's way.** Two blocks that lie close together on the belt (side by
side across it, or one just behind the other) cannot be worked at once by the two arms: at the
meeting and the grip their arms would come within the fence's margin, each would wait for the
other, and both picks would be given up (docs/conveyor_cell.md). The cell says which pairs
clash (``clash``, from the arms' poses at both objects: ``windows.WindowPlanner.clash``); the
plan then starts a block only once the belt phase of a clashing pick on the other arm is over
(its start to ``CellConfig.belt_clear`` after its grip).
"""

from __future__ import annotations

import itertools
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from mjx_grasp import reach as reach_core
from mjx_grasp.config import CellConfig, SceneConfig
from mjx_grasp.observation import N_AGENTS

# (object, arm, object, arm) -> whether those two single-arm picks may not be under way at once
Clash = Callable[[int, int, int, int], bool]


@dataclass(frozen=True)
class Window:
    """When (s, simulated) a job may start and by when its grip must be made: [opens, closes].

    With conveyor tracking from the start these are when its points are all in their arms'
    areas. With an intercept (``SequenceConfig.belt_reach``) a pick may start its reach before
    the object comes into reach, and ``meets`` is the earliest time its arms may meet it (its
    pre-grasp and grasp points all in reach): the arms go to where it will be then, or a
    reach's lead after the start if that is later (``meeting_time``)."""

    opens: float
    closes: float
    meets: float | None = None

    def meeting_time(self, now: float, reach: float) -> float:
        """When arms that set off at ``now`` on a reach of ``reach`` s meet the object."""
        return max(now + reach, self.meets if self.meets is not None else self.opens)

    def startable(self, now: float, lead: float) -> bool:
        return self.opens <= now <= self.closes - lead


def window(points: np.ndarray, arms: tuple[int, ...], at: float, speed: float, scene: SceneConfig, step: float,
           horizon: float = 30.0) -> Window | None:
    """The window of pre-grasp points (2, 3) known at time ``at`` on a belt at ``speed`` m/s
    (along +y): the first interval, from ``at`` on, in which every point of ``arms`` lies in its
    arm's reachable area (``reach.in_reach_area``), judged every ``step`` m of belt
    (``CellConfig.window_step``); None if there is none within ``horizon`` s."""
    has = np.isin(np.arange(N_AGENTS), arms)
    n = int(horizon * speed / step) + 1
    shifts = step * np.arange(n)
    moved = points[None] + shifts[:, None, None] * np.array([0.0, 1.0, 0.0])
    run = first_run(np.all(reach_core.in_reach_area(moved, scene, np) | ~has, axis=-1))
    if run is None:
        return None
    return Window(opens=at + shifts[run[0]] / speed, closes=at + shifts[run[1]] / speed)


def meeting_window(points: tuple[np.ndarray, ...], arms: tuple[int, ...], at: float, speed: float,
                   scene: SceneConfig, step: float, reach: float, approach: float) -> Window | None:
    """An intercept's window for the point sets ``points`` (each (2, 3), known at ``at``): the
    arms meet the object once every set is in reach and grip it ``approach`` s later, before
    any set leaves; a pick may set off ``reach`` s before the earliest meeting. None if the
    sets are never in reach together for the approach."""
    windows = [window(p, arms, at, speed, scene, step) for p in points]
    if any(w is None for w in windows):
        return None
    meets, closes = max(w.opens for w in windows), min(w.closes for w in windows)
    if meets + approach > closes:
        return None
    return Window(opens=meets - reach, closes=closes, meets=meets)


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
    # s from the grip until the arms are free: the planned carry to the release over the bin, and
    # with ``home`` None the way home too (None: not predicted, the cell's constant busy time holds)
    work: float | None = None
    grips_from: float | None = None  # s: the earliest grip its window allows (its first meeting, then the approach)
    home: float | None = None  # s: the planned joint move home from the release (None: counted in ``work``)


def busy(arms: tuple[int, ...], cell: CellConfig) -> float:
    """Seconds a pick holds its arms, from its start until they are home again."""
    return cell.rod_busy_s if len(arms) == 2 else cell.block_busy_s


def free_at(c: Candidate, start: float, cell: CellConfig) -> float:
    """When job ``c``, started at ``start``, is expected to have its arms free again: from its
    planned motion where the cell predicts it (``CellConfig.predicted_busy`` and a predicted
    ``work``): the grip a ``lead`` after the start, or at the window's earliest grip if that is
    later (arms that set off early wait at the meeting point), then the planned carry, and the
    way home unless the arm stays at its bin (``ends_at_bin``); else ``busy`` seconds after the
    start. Never earlier for a later start, so the capacity search's earliest starts stay exact."""
    if c.work is None or not cell.predicted_busy:
        return start + busy(c.arms, cell)
    grip = start + lead(c.arms, cell)
    if c.grips_from is not None:
        grip = max(grip, c.grips_from)
    return grip + c.work + (c.home or 0.0) * (not ends_at_bin(c, cell))


def ends_at_bin(c: Candidate, cell: CellConfig) -> bool:
    """Whether job ``c``'s arm stays over its bin after the drop (``CellConfig.chain_picks``): a
    block's pick whose carry and way home are predicted. From there the arm sets off on its next
    job if one starts within a dispatch period; else it goes home, ``c.home`` s (``earliest_start``)."""
    return cell.chain_picks and cell.predicted_busy and c.home is not None and len(c.arms) == 1


def earliest_start(c: Candidate, ready: dict[int, float] | tuple[float, ...], at_bin: dict[int, float],
                   cell: CellConfig, not_before: float = -np.inf) -> float:
    """The earliest start of job ``c`` from ``not_before``: once its window opens and its arms
    are ``ready``; an arm free over its bin (``at_bin``: arm -> s its way home takes) starts it
    from there only within a dispatch period of being free, else it has gone home first."""
    start = max([not_before, c.window.opens, *(ready[a] for a in c.arms)])
    for _ in c.arms:  # a start moved on by one arm's way home may move past the other's period
        for a in c.arms:
            if a in at_bin and start > ready[a] + cell.dispatch_period + 1e-9:
                start = max(start, ready[a] + at_bin[a])
    return start


def lead(arms: tuple[int, ...], cell: CellConfig) -> float:
    """Seconds from a pick's start to its grip: a block's (one arm) or a rod's (both)."""
    return cell.rod_reach_lead if len(arms) == 2 else cell.reach_lead


def last_start(c: Candidate, cell: CellConfig) -> float:
    """The latest start of job ``c``: its grip a ``lead`` later, with room left for one late
    meeting (``CellConfig.late_meeting_s``: an object that came before its arms held its
    meeting points is met again that much later) before its window closes."""
    return c.window.closes - lead(c.arms, cell) - (cell.late_meeting_s or 0.0)


def choose(candidates: list[Candidate], free: tuple[int, ...], now: float, cell: CellConfig,
           busy_until: dict[int, float] | None = None, running: tuple[tuple[int, tuple[int, ...], float], ...] = (),
           clash: Clash | None = None, at_bin: dict[int, float] | None = None) -> list[tuple[int, tuple[int, ...]]]:
    """The jobs to start now: (object key, arms) pairs by the rule above. ``candidates`` may
    list one object once per arm that could take it (a block passes both arms' areas);
    ``busy_until``: when each arm not in ``free`` is expected free (default: a block's
    ``block_busy`` from now); ``running``: (key, arms, start) of the picks under way, which
    ``clash`` judges the waiting blocks against (None: no pair clashes); ``at_bin``: the arms
    that are, or will be when free, over their bin, and the seconds their way home takes
    (``earliest_start``)."""
    options: dict[int, list[Candidate]] = {}
    for c in candidates:
        if last_start(c, cell) >= now:  # it can still start, now or later
            options.setdefault(c.key, []).append(c)
    if not options or not free:
        return []
    busy_until = busy_until or {}
    ready = {a: now if a in free else max(busy_until.get(a, now + cell.block_busy_s), now) for a in range(N_AGENTS)}

    def deadline(key: int) -> float:
        return max(last_start(c, cell) for c in options[key])

    keys = sorted(options, key=deadline)
    head, tail = keys[:cell.plan_jobs], keys[cell.plan_jobs:]
    best: tuple[int, list[tuple[int, tuple[int, ...], float]]] | None = None
    for order in itertools.permutations(head):
        taken = schedule([*order, *tail], options, ready, cell, running, clash, at_bin)
        if best is None or len(taken) > best[0]:
            best = (len(taken), taken)
        if best[0] == len(keys):  # every job fits: no later order can do better
            break
    return [(key, arms) for key, arms, start in best[1] if start <= now + 1e-9 and set(arms) <= set(free)]


def schedule(order: list[int], options: dict[int, list[Candidate]], ready: dict[int, float], cell: CellConfig,
             running: tuple[tuple[int, tuple[int, ...], float], ...] = (), clash: Clash | None = None,
             at_bin: dict[int, float] | None = None) -> list[tuple[int, tuple[int, ...], float]]:
    """The list schedule of ``order``: (key, arms, start) of each job that can start inside its
    window, each as early as its arms are ``ready`` (arm -> s; ``at_bin``: those free over their
    bin, ``earliest_start``), its window allows, and no clashing block on the other arm
    (``running`` or scheduled before it) is on the belt."""
    ready, at_bin = dict(ready), dict(at_bin or {})
    taken: list[tuple[int, tuple[int, ...], float]] = []
    for key in order:
        pick = None
        for c in options[key]:
            start = earliest_start(c, ready, at_bin, cell)
            if clash is not None and len(c.arms) == 1:
                start = earliest_start(c, ready, at_bin, cell, _after_clashes(c, start, [*running, *taken], cell, clash))
            if start > last_start(c, cell):
                continue
            # the arm that can start it first; of two at once, the one it has longer left with
            # (the object deeper in that arm's area: at the near end of the other's, the other
            # arm's lift would pass over this one's home)
            if pick is None or (start, -c.window.closes) < (pick[1], -pick[0].window.closes):
                pick = (c, start)
        if pick is None:
            continue
        c, start = pick
        for a in c.arms:
            ready[a] = free_at(c, start, cell)
            if ends_at_bin(c, cell):
                at_bin[a] = c.home
            else:
                at_bin.pop(a, None)
        taken.append((key, c.arms, start))
    return taken


def _after_clashes(c: Candidate, start: float, others: list[tuple[int, tuple[int, ...], float]], cell: CellConfig,
                   clash: Clash) -> float:
    """The earliest start from ``start`` at which block ``c``'s belt phase (its start until
    ``cell.belt_clear`` after its grip) overlaps no clashing block's on the other arm."""
    phase = lead(c.arms, cell) + cell.belt_clear
    spans = sorted(s for key, arms, s in others
                   if len(arms) == 1 and arms != c.arms and clash(c.key, c.arms[0], key, arms[0]))
    for s in spans:
        if start < s + phase and s < start + phase:  # overlapping: after it
            start = s + phase
    return start
