"""Pick windows: for each object the camera has a complete view of, the task a pick of it would
run (grasp and pre-grasp points, planned from the detected box) and when that pick may start
(``dispatch.Window``), for each arm option of its class; and the clash rule, which pairs of
blocks the two arms may not work at once. The dispatcher (``dispatch.choose``) chooses among
the candidates this gives."""

from __future__ import annotations

import copy

import numpy as np

from mjx_grasp import kinematics, objects
from mjx_grasp.cell import dispatch
from mjx_grasp.cell.camera import Detection, true_box
from mjx_grasp.cell.cell_world import CellWorld
from mjx_grasp.cell.perception import detected_placed
from mjx_grasp.cell.pick import joint_move
from mjx_grasp.cell.stream import Arrival
from mjx_grasp.config import CellConfig, EnvConfig, SceneConfig, SequenceConfig
from mjx_grasp.modes import Mode
from mjx_grasp.observation import N_AGENTS
from mjx_grasp.pick_place import (
    FINGERS_OPEN,
    PHASES,
    PickPlaceTask,
    Plan,
    grasp_task,
    make_plan,
    rod_separations,
    step_durations,
)
from mjx_grasp.reach import in_reach_area as reach_area

Basis = tuple[PickPlaceTask, dispatch.Window]  # a pick's task and its start window


def arm_options(mode: Mode) -> list[tuple[int, ...]]:
    """The arms that may take an object of class ``mode``: either arm alone for a block, both for a rod."""
    return [(a,) for a in range(N_AGENTS)] if mode == Mode.SINGLE else [(0, 1)]


def _shifted(task: PickPlaceTask, shift: float) -> PickPlaceTask:
    """A copy of ``task`` with its points and object ``shift`` m further down the belt."""
    moved = copy.deepcopy(task)
    dy = np.array([0.0, shift, 0.0])
    moved.grasp, moved.pregrasp = task.grasp + dy, task.pregrasp + dy
    moved.target.pos = task.target.pos + dy
    return moved


class WindowPlanner:
    """The cell's pick windows and clash rule, each worked out once per view of an object.

    ``planned`` holds the view each object's next pick is planned from (its first complete
    view since its last attempt; ``replan`` forgets it), ``windows`` each object's first window
    per arm option (what the camera gave, for the capacity bound and the tests)."""

    def __init__(self, world: CellWorld, cfg: CellConfig, seq: SequenceConfig, scene: SceneConfig,
                 env: EnvConfig) -> None:
        self.world, self.cfg, self.seq, self.scene, self.env = world, cfg, seq, scene, env
        self.intercept = seq.belt_reach == "intercept"  # the arms may set off before an object is in reach
        self.planned: dict[int, Detection] = {}
        self.windows: dict[int, dict[tuple[int, ...], dispatch.Candidate]] = {}
        self._bases: dict[tuple, Basis | None] = {}
        # each block's pre-grasp and grasp point for an arm, and when the belt had them there
        self._points: dict[tuple[int, int], tuple[np.ndarray, np.ndarray, float]] = {}
        self._clashes: dict[tuple, bool] = {}
        self._predicted: dict[tuple, tuple[float | None, float]] = {}  # each basis' (work, earliest grip)

    def replan(self, i: int) -> None:
        """Object ``i``'s next pick is planned from a new view."""
        self.planned.pop(i, None)

    def candidates(self, tracks: dict[int, Detection], busy: set[int]
                   ) -> list[tuple[dispatch.Candidate, PickPlaceTask, Detection]]:
        """Every arm option with a window of every tracked object not being picked (``busy``),
        with the task and the view it was planned from."""
        out = []
        for i, det in tracks.items():
            if i in busy:
                continue
            det = self.planned.setdefault(i, det)  # planned from its first complete view since the last attempt
            for arms in arm_options(det.mode):
                basis = self.basis(i, det, arms)
                if basis is not None:
                    task, win = basis
                    candidate = self._candidate(i, det, arms, win)
                    self.windows.setdefault(i, {}).setdefault(arms, candidate)
                    if len(arms) == 1:
                        a = arms[0]
                        self._points[(i, a)] = (task.pregrasp[a].copy(), task.grasp[a].copy(), det.time)
                    out.append((candidate, task, det))
        return out

    def true_windows(self, arrivals: list[Arrival]) -> dict[int, list[dispatch.Candidate]]:
        """Every arrival's windows (one per arm option its true class has) as the dispatcher
        would plan them from a perfect view of it as it lands: its true box, at its arrival
        time. For capacity studies (``capacity.best_schedule``) without running the picks."""
        out: dict[int, list[dispatch.Candidate]] = {}
        for a in arrivals:
            centre, yaw, extents = true_box(a.placed.obj, a.placed.pos, a.placed.rot, self.scene.belt_top,
                                            self.cfg.camera.top_percentile)
            det = Detection(geom=-1, time=a.time, centre=centre, yaw=yaw, extents=extents, pixels=0, complete=True)
            for arms in arm_options(det.mode):
                basis = self.basis(a.index, det, arms)
                if basis is not None:
                    out.setdefault(a.index, []).append(self._candidate(a.index, det, arms, basis[1]))
        return out

    def basis(self, i: int, det: Detection, arms: tuple[int, ...]) -> Basis | None:
        """The task (grasp and pre-grasp points) and the start window of object ``i`` for
        ``arms``, from the detection ``det`` (computed once per view the object is planned from).

        A block's window is when its pre-grasp point is in the arm's area. For a rod the
        carry also limits where along the belt it can be gripped (to the table, the TCPs'
        straight transfer passes each arm's base at the distance of its grasp point from the
        base's line, and too near it there is no tool-down pose; into the trough, the turn along
        it must stay in reach); each listed grasp separation is tried over
        the belt's travel (``CellConfig.rod_band_step``) for a whole feasible sequence from the
        pre-grasp poses, the widest band is kept, and the rod's window is the part of its reach
        window from which a pick, ``rod_reach_lead`` seconds to the grip, grips inside that band.

        With an intercept (``seq.belt_reach``) the window's start comes a reach earlier
        (``dispatch.meeting_window``: the arms may set off before the object is in reach, to
        where it will be), the grasp points must be in reach as well as the pre-grasp points
        (the descent's end), and a rod's band starts an approach after the earliest meeting."""
        key = (i, det.time, arms)
        if key in self._bases:
            return self._bases[key]
        placed = detected_placed(det, self.scene.belt_top)
        v = self.cfg.belt_speed
        lead = dispatch.lead(arms, self.cfg)
        approach = self.seq.approach_lead_time if self.intercept else lead  # from the earliest start to the grip

        def reach_window(task: PickPlaceTask) -> dispatch.Window | None:
            if self.intercept:
                return dispatch.meeting_window((task.pregrasp, task.grasp), arms, det.time, v, self.scene,
                                               self.cfg.window_step, lead - approach, approach)
            return dispatch.window(task.pregrasp, arms, det.time, v, self.scene, self.cfg.window_step)

        out = None
        if len(arms) == 1:
            task = grasp_task(placed, arms, self.scene, self.env, self.seq, check_reach=False)
            if task is not None:
                win = reach_window(task)
                out = (task, win) if win is not None else None
        else:
            best = None
            for sep in rod_separations(placed, self.seq):
                task = grasp_task(placed, arms, self.scene, self.env, self.seq, separation=sep, check_reach=False)
                reach = None if task is None else reach_window(task)
                if reach is None:
                    continue
                first = reach.meets if self.intercept else reach.opens  # the earliest meeting (or start)
                # the grip falls between the window's first meeting (or start) plus the approach and its close
                band = self._rod_band(i, task, (first - det.time + approach) * v, (reach.closes - det.time) * v)
                if band is None:
                    continue
                grip_opens, closes = det.time + band[0] / v, min(reach.closes, det.time + band[1] / v)
                if self.intercept:
                    meets = max(reach.meets, grip_opens - approach)
                    win = dispatch.Window(meets - (lead - approach), closes, meets)
                    ok = meets + approach <= closes
                else:
                    win = dispatch.Window(max(reach.opens, grip_opens - lead), closes)
                    ok = win.opens < win.closes
                if ok and (best is None or win.closes - win.opens > best[1].closes - best[1].opens):
                    best = (task, win)
            out = best
        self._bases[key] = out
        return out

    def _candidate(self, i: int, det: Detection, arms: tuple[int, ...], win: dispatch.Window) -> dispatch.Candidate:
        """Object ``i``'s job for ``arms`` in window ``win`` (its ``basis`` from ``det``), with
        its earliest grip and the time its carry and way home are planned to take from there."""
        key = (i, det.time, arms)
        if key not in self._predicted:
            approach = self.seq.approach_lead_time if self.intercept else dispatch.lead(arms, self.cfg)
            grips_from = (win.meets if win.meets is not None else win.opens) + approach
            task = self._bases[key][0]
            work, home = self._work(i, task, (grips_from - det.time) * self.cfg.belt_speed)
            self._predicted[key] = (work, home, grips_from)
        work, home, grips_from = self._predicted[key]
        return dispatch.Candidate(key=i, arms=arms, window=win, work=work, grips_from=grips_from, home=home)

    def _work(self, i: int, task: PickPlaceTask, shift: float) -> tuple[float | None, float | None]:
        """Seconds from the grip until the release over the bin is over, and from there home,
        for ``task`` carried ``shift`` m down the belt: the planned carry (the lift until the
        release, at the script's time law) and the joint move home from its end
        (``pick.joint_move``, timed alike). None, None where the object goes to the table (its
        guarded place is not planned ahead) or no sequence exists there."""
        if self.cfg.placement != "chute":  # to the table (``CellWorld.drops``)
            return None, None
        for blend in dict.fromkeys((self.cfg.blends, False)):  # the carry the pick tries first, then the other
            plan = self._plan_at(i, task, shift, turn_descending=self.cfg.turn_descending, blend=blend)
            if plan is not None:
                break
        if plan is None:
            return None, None
        w = self.world
        carry = float(plan.duration[plan.phase >= PHASES.index("lift")].sum())
        home = joint_move(plan.q[-1], w.home_q, self.cfg)
        fingers = np.full((len(home), N_AGENTS), FINGERS_OPEN)
        return carry, float(step_durations(home, fingers, plan.q[-1], fingers[0], self.seq).sum())

    def _plan_at(self, i: int, task: PickPlaceTask, shift: float, turn_descending: bool = False,
                 blend: bool = False) -> Plan | None:
        """The whole sequence of ``task`` carried ``shift`` m down the belt, planned from its
        pre-grasp poses (each arm's IK nearest home); into a bin at the low lift the pick tries
        first (``blend``: lifted and swung as one move). None where a pre-grasp point is out of
        reach or no sequence exists."""
        w = self.world
        moved = _shifted(task, shift)
        q = w.home_q.copy()
        for a in task.arms:
            q[a], reachable = kinematics.ik_near(moved.pregrasp[a] - w.bases[a], w.home_q[a])
            if not reachable:
                return None
        box, view = moved.target, w.view(i, moved, task.arms)
        drop = view.drop_point(moved.grasp)
        return make_plan(view, q, self.seq, footprint=objects.posed(box.obj.mesh.vertices, box.rot, box.pos), drop=drop,
                         lift=None if drop is None else self.cfg.drop_lifts[0], turn_descending=turn_descending,
                         blend=blend)

    def _rod_band(self, i: int, task: PickPlaceTask, start: float, stop: float) -> tuple[float, float] | None:
        """The belt travel (m from the task's position, between ``start`` and ``stop``) over
        which a rod's whole sequence is feasible from its pre-grasp poses (``_plan_at``): the
        first run of feasible positions, ``CellConfig.rod_band_step`` apart."""
        step = self.cfg.rod_band_step
        feasible = []
        for shift in np.arange(start, stop + 1e-9, step):
            if feasible and feasible[-1] is False and any(feasible):
                break  # the first run has ended
            feasible.append(self._plan_at(i, task, shift) is not None)
        run = dispatch.first_run(np.array(feasible, bool))
        return None if run is None else (start + run[0] * step, start + run[1] * step)

    def clash(self, i: int, a: int, k: int, b: int) -> bool:
        """Whether arm ``a``'s pick of block ``i`` and arm ``b``'s of block ``k`` may not be
        under way at once (``dispatch.Clash``): somewhere along the belt where both blocks are
        in their arms' reach (the two ride it together, a fixed distance apart), the arms posed
        tool-down at their pre-grasp points, or at their grasp points, come within
        ``CellConfig.clash_clearance``."""
        (pre_i, grasp_i, t_i), (pre_k, grasp_k, t_k) = self._points[(i, a)], self._points[(k, b)]
        key = (i, a, t_i, k, b, t_k)  # a retry plans from a new view
        if key not in self._clashes:
            v = np.array([0.0, self.cfg.belt_speed, 0.0])
            later = max(t_i, t_k)  # both where the belt has them then
            pre_i, grasp_i = pre_i + v * (later - t_i), grasp_i + v * (later - t_i)
            pre_k, grasp_k = pre_k + v * (later - t_k), grasp_k + v * (later - t_k)
            w, clearance = self.world, self.cfg.clash_clearance
            span = self.scene.belt_y[1] - self.scene.belt_y[0] + 2.0 * kinematics.MAX_REACH
            near = False
            for shift in np.arange(-span, span + 1e-9, self.cfg.clash_step):
                dy = np.array([0.0, shift, 0.0])
                for p_i, p_k in ((pre_i + dy, pre_k + dy), (grasp_i + dy, grasp_k + dy)):
                    points = np.zeros((N_AGENTS, 3))
                    points[a], points[b] = p_i, p_k
                    if not reach_area(points, self.scene, np).all():
                        continue
                    q = w.home_q.copy()
                    for arm in (a, b):
                        q_arm, ok = kinematics.ik_near(points[arm] - w.bases[arm], w.home_q[arm])
                        q[arm] = q_arm if ok else q[arm]
                    near |= w.arm_distance(q, clearance) < clearance
                if near:
                    break
            self._clashes[key] = self._clashes[(k, b, t_k, i, a, t_i)] = bool(near)
        return self._clashes[key]
