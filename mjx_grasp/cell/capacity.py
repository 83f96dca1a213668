"""How many objects any dispatcher could have removed: the cell's capacity on one run.

A missed object is either the dispatcher's loss or the cell's: with the windows the camera gave
(``dispatch.Window``: when each job could start) and the time a pick holds its arms
(``dispatch.free_at``: predicted from its planned motion, or a constant), some sets of jobs
cannot all be done by two arms, however they are ordered
(two rods a second apart on the belt, each holding both arms for 13 s, in windows of 8 s).
``best_schedule`` finds the largest set that can: an exact search over every order, each job
as early as its window and arms allow, knowing every arrival in advance (no real dispatcher
does). Its count bounds the removals of any dispatcher with those windows and busy times, so
``removed / bound`` says how much of the cell's capacity the dispatcher used, and the bound
against the arrivals says how much the cell has at that rate.

The search builds schedules in the order their picks start: the next pick is any job still
startable (its latest start not passed), started as early as its window, its arms and the
previous pick allow. Every schedule that starts each pick as early as it can is one of these
(sorted by start), and no other does better, so the search is exact; memoised over (last
start, when each arm is free, the jobs done that could still start), and given up (bound None)
past ``CellConfig.capacity_states`` states, which only a belt far beyond the arms' capacity reaches.
"""

from __future__ import annotations

from dataclasses import dataclass

from mjx_grasp.cell import dispatch
from mjx_grasp.config import CellConfig
from mjx_grasp.observation import N_AGENTS


@dataclass(frozen=True)
class Bound:
    """The most jobs two arms could do (None: past the search's budget)."""

    jobs: int  # objects that had a window at all
    most: int | None


class _Budget(Exception):
    """The search went past its budget of states."""


def best_schedule(windows: dict[int, list[dispatch.Candidate]], cell: CellConfig) -> Bound:
    """The most objects of ``windows`` (object -> its candidates, one per arm option) that two
    arms can take, each pick inside its window and holding its arms until ``dispatch.free_at`` (an arm
    left over its bin starts its next pick from there or after its way home: ``dispatch.earliest_start``)."""
    jobs = []
    for options in windows.values():
        usable = tuple((c.arms, c.window.opens, dispatch.last_start(c, cell), c) for c in options)
        usable = tuple(u for u in usable if u[2] >= u[1])
        if usable:
            jobs.append(usable)
    latest = [max(u[2] for u in job) for job in jobs]
    memo: dict[tuple, int] = {}

    def most(last: float, ready: tuple[float, ...], home: tuple[float | None, ...], done: frozenset[int]) -> int:
        key = (last, ready, home, done)
        if key in memo:
            return memo[key]
        if len(memo) >= cell.capacity_states:
            raise _Budget
        best = 0
        at_bin = {a: h for a, h in enumerate(home) if h is not None}
        for k, job in enumerate(jobs):
            if k in done or latest[k] < last:
                continue
            for arms, _, last_start, c in job:
                start = dispatch.earliest_start(c, ready, at_bin, cell, last)
                if start > last_start:
                    continue
                after, after_home = list(ready), list(home)
                for a in arms:
                    after[a] = round(dispatch.free_at(c, start, cell), 3)
                    after_home[a] = c.home if dispatch.ends_at_bin(c, cell) else None
                still = frozenset(j for j in done | {k} if latest[j] >= start)  # the rest can no longer start
                best = max(best, 1 + most(start, tuple(after), tuple(after_home), still))
        memo[key] = best
        return best

    if not jobs:
        return Bound(jobs=0, most=0)
    first = min(u[1] for job in jobs for u in job)
    try:
        return Bound(jobs=len(jobs), most=most(first, (first,) * N_AGENTS, (None,) * N_AGENTS, frozenset()))
    except _Budget:
        return Bound(jobs=len(jobs), most=None)
