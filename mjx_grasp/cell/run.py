"""The conveyor cell's run: arrivals, the camera, the dispatcher and both arms, in one loop.

Each physics step (2 ms) of the loop: lay due arrivals on the belt; render the camera when a
frame is due and update each object's track from complete views; retire objects that left
downstream or fell; every ``DISPATCH_PERIOD`` ask the dispatcher for jobs for the free arms;
then step the physics with every pick's current move (``pick.CellPick``) and hand each pick
the control back when its move is done. Arm-arm contacts are counted on every
``CONTACT_CHECK`` th step (the cell's own rule is zero).
"""

from __future__ import annotations

import copy
import math
import time
from dataclasses import dataclass, field

import mujoco
import numpy as np
import trimesh

from mjx_grasp import kinematics, objects
from mjx_grasp.cell import dispatch
from mjx_grasp.cell.camera import Camera, Detection, true_box
from mjx_grasp.cell.cell_world import CellWorld
from mjx_grasp.cell.pick import CellPick, Homing
from mjx_grasp.cell.stream import Stream, draw_stream
from mjx_grasp.config import CellConfig, EnvConfig, SceneConfig, SequenceConfig
from mjx_grasp.modes import Mode
from mjx_grasp.observation import N_AGENTS
from mjx_grasp.pick_place.plan import make_plan
from mjx_grasp.pick_place.servo import servo_command
from mjx_grasp.pick_place.task import PickPlaceTask, Placed, grasp_task, rod_separations
from mjx_grasp.pick_place.world import FINGERS_OPEN
from mjx_grasp.reach import in_reach_area as reach_area

DISPATCH_PERIOD = 0.1  # s between the dispatcher's decisions
RETIRE_PERIOD = 0.1  # s between checks for objects that left the belt
CONTACT_CHECK = 5  # physics steps between arm-arm contact checks
FELL_BELOW = 0.05  # m below the belt top: an object this low has fallen off
ROD_BAND_STEP = 0.05  # m of belt between the positions a rod's carry is tried at
HOME_RETRY = 1.0  # s between tries to bring an arm home that could not get there after a pick
# Two blocks clash (``Cell.clash``) when their arms, posed at the blocks' pre-grasp or grasp
# points, come within this distance: the fence's margin and room for the align's wrist turn
CLASH_CLEARANCE = 0.06  # m
CLASH_STEP = 0.1  # m of belt between the common positions the two blocks are judged at


@dataclass
class Attempt:
    arms: tuple[int, ...]
    start: float
    end: float | None = None
    outcome: str = ""
    detail: str = ""
    cycle_time: float | None = None
    phase_time: dict[str, float] = field(default_factory=dict)


@dataclass
class ObjectRecord:
    """What happened to one foreign object of the stream."""

    index: int
    kind: str
    true_mode: str  # single | dual, from its true minimum bounding box
    true_shape: str
    arrival: float
    first_seen: float | None = None
    detected_mode: str | None = None  # from the first complete view
    detected_shape: str | None = None
    centre_error: float | None = None  # m, the first complete view's footprint centre against the truth
    yaw_error: float | None = None  # rad, elongated objects only
    height_error: float | None = None  # m
    had_window: bool = False  # a pick of it could have started at some moment (its arms aside)
    attempts: list[Attempt] = field(default_factory=list)
    outcome: str = "pending"  # removed | missed
    reason: str = ""  # why it was missed
    left: float | None = None  # s: when it was removed or left the belt

    def line(self) -> dict:
        a = self.attempts[-1] if self.attempts else None
        return {"object": self.index, "kind": self.kind, "true_class": self.true_mode,
                "detected_class": self.detected_mode, "arms": [x + 1 for x in a.arms] if a else [],
                "outcome": self.outcome, "reason": self.reason, "attempts": len(self.attempts),
                "arrival_s": round(self.arrival, 2), "first_seen_s": _r(self.first_seen),
                "pick_start_s": _r(a.start) if a else None, "pick_end_s": _r(a.end) if a else None,
                "cycle_time_s": _r(a.cycle_time) if a else None, "left_s": _r(self.left),
                "centre_error_mm": _r(None if self.centre_error is None else 1000 * self.centre_error, 1)}


def _r(x: float | None, n: int = 2) -> float | None:
    return None if x is None else round(float(x), n)


def _yaw_gap(a: float, b: float) -> float:
    """The angle between two axes (rad, in [0, pi/2]): a box's long side has no direction."""
    d = (a - b) % math.pi
    return min(d, math.pi - d)


def detected_placed(det: Detection, belt_top: float) -> Placed:
    """The detected box as a placed object the planner can use (its mesh is the box)."""
    d1, d2, d3 = det.extents
    mesh = trimesh.creation.box(extents=[d1, d2, d3])
    eye = np.eye(4)
    shape, mode = objects.classify(det.extents)
    box = objects.ForeignObject(kind="detected", mesh=mesh,
                                mbb=objects.MinimumBoundingBox(extents=np.array(det.extents), transform=eye, axes=np.eye(3)),
                                shape=shape, grasp=mode)
    rot = objects.rest_rotation(box, det.yaw)
    return Placed(obj=box, pos=np.array([det.centre[0], det.centre[1], belt_top + d3 / 2]), rot=rot, yaw=det.yaw)


class Cell:
    """One run of the conveyor cell (``CellConfig``) with a policy; ``run()`` returns the records."""

    def __init__(self, policy, cfg: CellConfig, seed: int, env: EnvConfig, seq: SequenceConfig = SequenceConfig(),
                 scene: SceneConfig = SceneConfig(), noise: float = 0.0, reach: str = "policy",
                 frame_callback=None, progress=None, stream: Stream | None = None) -> None:
        cfg.validate()
        seq.validate()
        self.cfg, self.env, self.seq, self.scene, self.policy = cfg, env, seq, scene, policy
        self.intercept = seq.belt_reach == "intercept"  # the arms may set off before an object is in reach
        self.noise, self.reach_mode, self.frame_callback, self.progress = noise, reach, frame_callback, progress
        root = np.random.SeedSequence(seed)
        s_stream, s_camera, s_picks = root.spawn(3)
        self.stream = stream if stream is not None else draw_stream(np.random.default_rng(s_stream), cfg, scene, env)
        self.pick_rng = np.random.default_rng(s_picks)
        self.world = CellWorld(self.stream, cfg, scene, env)
        w = self.world
        self.commands = w.home_q.copy()
        self.fingers = np.full(N_AGENTS, FINGERS_OPEN)
        self.camera = Camera(w.model, cfg.camera, scene, w.geoms, w.arm_geoms, np.random.default_rng(s_camera))
        self.geom_to_index = {int(g): i for i, g in enumerate(w.geoms)}
        self.records = []
        for a in self.stream.arrivals:
            self.records.append(ObjectRecord(index=a.index, kind=a.kind, true_mode=a.placed.obj.grasp.label,
                                             true_shape=a.placed.obj.shape.value, arrival=a.time))
        self.on_belt: set[int] = set()
        self.tracks: dict[int, Detection] = {}  # the latest complete view of each object on the belt
        self.jobs: dict[int, CellPick] = {}  # by arm
        self.finished_jobs: list[CellPick] = []
        self.out_of_service: dict[int, str] = {}  # arms that could not get home, and why
        self.service_log: list[list] = []  # [arm, out since, back at (None: still out), why]
        self.homings: list[Homing] = []
        self._stuck_views: dict[int, object] = {}  # the world view each stuck arm's pick had
        self._next_home_try = 0.0
        self.arm_contacts: list[tuple[float, str]] = []
        self.wall_time = 0.0
        self._tasks: dict[tuple, tuple[PickPlaceTask, dispatch.Window] | None] = {}
        self.planned: dict[int, Detection] = {}  # the view each object's next pick is planned from
        # each block's pre-grasp and grasp point for an arm, and when the belt had them there
        self._points: dict[tuple[int, int], tuple[np.ndarray, np.ndarray, float]] = {}
        self._clashes: dict[tuple, bool] = {}
        self.windows: dict[int, dict[tuple[int, ...], dispatch.Candidate]] = {}  # each job's first window

    # -- perception -----------------------------------------------------------------------
    def _look(self) -> None:
        w = self.world
        for det in self.camera.detect(w.data):
            i = self.geom_to_index.get(det.geom)
            if i is None or i not in self.on_belt:
                continue
            rec = self.records[i]
            if rec.first_seen is None:
                rec.first_seen = det.time
            if not det.complete:
                continue
            self.tracks[i] = det
            if rec.detected_mode is None:  # the first complete view is scored against the truth
                rec.detected_mode, rec.detected_shape = det.mode.label, det.shape.value
                pos, rot = w.pose(i)
                centre, yaw, extents = true_box(self.stream.arrivals[i].placed.obj, pos, rot, self.scene.belt_top)
                rec.centre_error = float(np.linalg.norm(det.centre[:2] - centre[:2]))
                rec.height_error = 2 * float(abs(det.centre[2] - centre[2]))  # the box centres sit at half height
                if extents[0] > 1.3 * extents[1]:
                    rec.yaw_error = _yaw_gap(det.yaw, yaw)

    # -- the dispatcher -------------------------------------------------------------------
    def _plan_basis(self, i: int, det: Detection, arms: tuple[int, ...]) -> tuple[PickPlaceTask, dispatch.Window] | None:
        """The task (grasp and pre-grasp points) and the start window of object ``i`` for
        ``arms``, from the detection ``det`` (computed once per view the object is planned from).

        A block's window is when its pre-grasp point is in the arm's area. For a rod the
        lock-step carry also limits where along the belt it can be gripped (the TCPs' straight
        transfer passes each arm's base at the distance of its grasp point from the base's line,
        and too near it there is no tool-down pose); each listed grasp separation is tried over
        the belt's travel (``ROD_BAND_STEP``) for a whole feasible sequence from the pre-grasp
        poses, the widest band is kept, and the rod's window is the part of its reach window
        from which a pick, ``rod_reach_lead`` seconds to the grip, grips inside that band.

        With an intercept (``seq.belt_reach``) the window's start comes a reach earlier
        (``dispatch.meeting_window``: the arms may set off before the object is in reach, to
        where it will be), the grasp points must be in reach as well as the pre-grasp points
        (the descent's end), and a rod's band starts an approach after the earliest meeting."""
        key = (i, det.time, arms)
        if key in self._tasks:
            return self._tasks[key]
        placed = detected_placed(det, self.scene.belt_top)
        v = self.cfg.belt_speed
        lead = dispatch.lead(arms, self.cfg)
        approach = self.seq.approach_lead_time if self.intercept else lead  # from the earliest start to the grip

        def reach_window(task: PickPlaceTask) -> dispatch.Window | None:
            if self.intercept:
                return dispatch.meeting_window((task.pregrasp, task.grasp), arms, det.time, v, self.scene,
                                               lead - approach, approach)
            return dispatch.window(task.pregrasp, arms, det.time, v, self.scene)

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
        self._tasks[key] = out
        return out

    def true_windows(self) -> dict[int, list[dispatch.Candidate]]:
        """Every arrival's windows (one per arm option its true class has) as the dispatcher
        would plan them from a perfect view of it as it lands: its true box, at its arrival
        time. For capacity studies (``capacity.best_schedule``) without running the picks."""
        out: dict[int, list[dispatch.Candidate]] = {}
        for a in self.stream.arrivals:
            centre, yaw, extents = true_box(a.placed.obj, a.placed.pos, a.placed.rot, self.scene.belt_top)
            det = Detection(geom=-1, time=a.time, centre=centre, yaw=yaw, extents=extents, pixels=0, complete=True)
            options = [(arm,) for arm in range(N_AGENTS)] if det.mode == Mode.SINGLE else [(0, 1)]
            for arms in options:
                basis = self._plan_basis(a.index, det, arms)
                if basis is not None:
                    out.setdefault(a.index, []).append(dispatch.Candidate(key=a.index, arms=arms, window=basis[1]))
        return out

    def _rod_band(self, i: int, task: PickPlaceTask, start: float, stop: float) -> tuple[float, float] | None:
        """The belt travel (m from the task's position, between ``start`` and ``stop``) over
        which a rod's whole sequence is feasible from its pre-grasp poses: the first run of
        feasible positions, ``ROD_BAND_STEP`` apart."""
        w = self.world
        feasible = []
        for shift in np.arange(start, stop + 1e-9, ROD_BAND_STEP):
            if feasible and feasible[-1] is False and any(feasible):
                break  # the first run has ended
            moved = copy.deepcopy(task)
            dy = np.array([0.0, shift, 0.0])
            moved.grasp, moved.pregrasp = task.grasp + dy, task.pregrasp + dy
            moved.target.pos = task.target.pos + dy
            q = w.home_q.copy()
            ok = True
            for a in task.arms:
                q_a, reachable = kinematics.tool_down_ik(moved.pregrasp[a] - w.bases[a])
                ok &= bool(reachable)
                q[a] = kinematics.unwrap_near(q_a, w.home_q[a]) if reachable else q[a]
            if ok:
                box = moved.target
                ok = make_plan(w.view(i, moved, task.arms), q, self.seq,
                               footprint=box.obj.mesh.vertices @ box.rot.T + box.pos) is not None
            feasible.append(bool(ok))
        run = dispatch.first_run(np.array(feasible, bool))
        return None if run is None else (start + run[0] * ROD_BAND_STEP, start + run[1] * ROD_BAND_STEP)

    def candidates(self) -> list[tuple[dispatch.Candidate, PickPlaceTask, Detection]]:
        busy = {j.index for j in self.jobs.values()}
        out = []
        for i, det in self.tracks.items():
            if i in busy:
                continue
            det = self.planned.setdefault(i, det)  # planned from its first complete view since the last attempt
            options = [(a,) for a in range(N_AGENTS)] if det.mode == Mode.SINGLE else [(0, 1)]
            for arms in options:
                basis = self._plan_basis(i, det, arms)
                if basis is not None:
                    task, win = basis
                    self.windows.setdefault(i, {}).setdefault(arms, dispatch.Candidate(key=i, arms=arms, window=win))
                    if len(arms) == 1:
                        a = arms[0]
                        self._points[(i, a)] = (task.pregrasp[a].copy(), task.grasp[a].copy(), det.time)
                    out.append((dispatch.Candidate(key=i, arms=arms, window=win), task, det))
        return out

    def _send_home(self) -> None:
        """Try again to bring home the arms that could not get there after a pick, once the
        other arm is idle or stuck too (then both go together)."""
        now = float(self.world.data.time)
        stuck = tuple(sorted(a for a in self.out_of_service if a not in self.jobs))
        if not stuck or now < self._next_home_try:
            return
        if any(a in self.jobs for a in range(N_AGENTS) if a not in stuck):
            return  # the other arm is at work: its moves would block the way or be blocked by it
        self._next_home_try = now + HOME_RETRY
        job = Homing(self, self._stuck_views[stuck[0]], stuck)
        for a in stuck:
            self.jobs[a] = job
        job.start()
        if job.done:
            self._finish(job)

    def _dispatch(self) -> None:
        if self.out_of_service:
            self._send_home()
        if not self.tracks:
            return
        found = self.candidates()
        now = float(self.world.data.time)
        for c, _, _ in found:
            if c.window.startable(now, dispatch.lead(c.arms, self.cfg)):
                self.records[c.key].had_window = True
        free = tuple(a for a in range(N_AGENTS) if a not in self.jobs and a not in self.out_of_service)
        if not free:
            return
        busy_until = {a: math.inf for a in self.out_of_service}
        for a, pick in self.jobs.items():  # expected home a pick's busy time after its start
            busy_until[a] = pick.started + dispatch.busy(pick.arms, self.cfg)
        for key, arms in dispatch.choose([c for c, _, _ in found], free, now, self.cfg, busy_until, self.running(),
                                         self.clash):
            c, task, det = next((c, t, d) for c, t, d in found if c.key == key and c.arms == arms)
            self._start(key, arms, task, det, c.window)

    def running(self) -> tuple[tuple[int, tuple[int, ...], float], ...]:
        """(object, arms, start) of each pick under way (an arm on its way back into service
        is not one: it has no object on the belt)."""
        picks = {id(p): p for p in self.jobs.values() if not isinstance(p, Homing)}.values()
        return tuple((p.index, p.arms, p.started) for p in picks)

    def clash(self, i: int, a: int, k: int, b: int) -> bool:
        """Whether arm ``a``'s pick of block ``i`` and arm ``b``'s of block ``k`` may not be
        under way at once: somewhere along the belt where both blocks are in their arms' reach
        (the two ride it together, a fixed distance apart), the arms posed tool-down at their
        pre-grasp points, or at their grasp points, come within ``CLASH_CLEARANCE``."""
        (pre_i, grasp_i, t_i), (pre_k, grasp_k, t_k) = self._points[(i, a)], self._points[(k, b)]
        key = (i, a, t_i, k, b, t_k)  # a retry plans from a new view
        if key not in self._clashes:
            v = np.array([0.0, self.cfg.belt_speed, 0.0])
            later = max(t_i, t_k)  # both where the belt has them then
            pre_i, grasp_i = pre_i + v * (later - t_i), grasp_i + v * (later - t_i)
            pre_k, grasp_k = pre_k + v * (later - t_k), grasp_k + v * (later - t_k)
            w = self.world
            span = self.scene.belt_y[1] - self.scene.belt_y[0] + 2.0 * kinematics.MAX_REACH
            near = False
            for shift in np.arange(-span, span + 1e-9, CLASH_STEP):
                dy = np.array([0.0, shift, 0.0])
                for p_i, p_k in ((pre_i + dy, pre_k + dy), (grasp_i + dy, grasp_k + dy)):
                    points = np.zeros((N_AGENTS, 3))
                    points[a], points[b] = p_i, p_k
                    if not reach_area(points, self.scene, np).all():
                        continue
                    q = w.home_q.copy()
                    for arm in (a, b):
                        q_arm, ok = kinematics.tool_down_ik(points[arm] - w.bases[arm])
                        q[arm] = kinematics.unwrap_near(q_arm, w.home_q[arm]) if ok else q[arm]
                    near |= w.arm_distance(q, CLASH_CLEARANCE) < CLASH_CLEARANCE
                if near:
                    break
            self._clashes[key] = self._clashes[(k, b, t_k, i, a, t_i)] = bool(near)
        return self._clashes[key]

    def _start(self, i: int, arms: tuple[int, ...], task: PickPlaceTask, det: Detection, win: dispatch.Window) -> None:
        task = copy.deepcopy(task)  # the pick moves its points with the belt
        view = self.world.view(i, task, arms)
        meet_at = None
        if self.intercept:  # where the arms wait for it: its pre-grasp points at the meeting time
            now = float(self.world.data.time)
            meet_at = win.meeting_time(now, dispatch.lead(arms, self.cfg) - self.seq.approach_lead_time)
        pick = CellPick(self, view, i, arms, det.time, self.policy, self.seq,
                        np.random.default_rng(self.pick_rng.integers(2**63)), self.noise, self.reach_mode, meet_at)
        self.records[i].attempts.append(Attempt(arms=arms, start=float(self.world.data.time)))
        self.tracks.pop(i, None)
        for a in arms:
            self.jobs[a] = pick
        pick.start()
        if pick.done:
            self._finish(pick)

    def _finish(self, pick: CellPick) -> None:
        if pick.error is not None:
            raise pick.error
        for a in pick.arms:
            self.jobs.pop(a, None)
        now = float(self.world.data.time)
        for a in pick.arms:
            if pick.stuck is not None and a not in self.out_of_service:
                self.service_log.append([a, now, None, pick.stuck])
                self._stuck_views[a] = pick.world
            elif pick.stuck is None and a in self.out_of_service:
                next(e for e in self.service_log if e[0] == a and e[2] is None)[2] = now
            if pick.stuck is not None:
                self.out_of_service[a] = pick.stuck
            else:
                self.out_of_service.pop(a, None)
        if isinstance(pick, Homing):
            self.homings.append(pick)
            return
        self.finished_jobs.append(pick)
        self.planned.pop(pick.index, None)  # a retry is planned from a new view
        rec = self.records[pick.index]
        att = rec.attempts[-1]
        res = pick.result
        att.end, att.outcome, att.detail = pick.finished, res.outcome, res.detail
        att.cycle_time, att.phase_time = res.cycle_time, dict(res.phase_time)
        i = pick.index
        if res.success:
            rec.outcome, rec.left = "removed", float(self.world.data.time)
            self._retire(i)
            return
        pos, _ = self.world.pose(i)
        if not self._on_belt_at(pos):
            rec.outcome, rec.left = "missed", float(self.world.data.time)
            rec.reason = f"pick failed ({res.outcome}), off the belt"
            self._retire(i)
        # else it rides on and may be seen and tried again

    def _on_belt_at(self, pos: np.ndarray) -> bool:
        s = self.scene
        return bool(s.belt_x[0] - 0.02 <= pos[0] <= s.belt_x[1] + 0.02 and pos[2] > s.belt_top - FELL_BELOW)

    def _retire(self, i: int) -> None:
        self.world.remove(i)
        self.on_belt.discard(i)
        self.tracks.pop(i, None)

    def _retire_departed(self) -> None:
        busy = {j.index for j in self.jobs.values()}
        for i in sorted(self.on_belt):
            if i in busy:
                continue
            pos, _ = self.world.pose(i)
            rec = self.records[i]
            if pos[1] > self.cfg.exit_y:
                rec.outcome, rec.left = "missed", float(self.world.data.time)
                rec.reason = self._why_missed(rec, "passed")
                self._retire(i)
            elif not self._on_belt_at(pos):
                rec.outcome, rec.left = "missed", float(self.world.data.time)
                rec.reason = "fell off the belt"
                self._retire(i)

    @staticmethod
    def _why_missed(rec: ObjectRecord, how: str) -> str:
        if rec.first_seen is None:
            return f"{how}: never seen"
        if rec.detected_mode is None:
            return f"{how}: never seen whole"
        if rec.attempts:
            return f"{how}: pick failed ({rec.attempts[-1].outcome})"
        if not rec.had_window:
            return f"{how}: no pick window (no feasible sequence while in reach)"
        return f"{how}: the arms were busy through its window"

    # -- the loop -------------------------------------------------------------------------
    def run(self, until: float | None = None) -> list[ObjectRecord]:
        w, m, d = self.world, self.world.model, self.world.data
        horizon = self.stream.horizon if until is None else until
        arrivals = list(self.stream.arrivals)
        arm_act = w.index.arm_act
        arm_qpos = w.index.arm_qpos.ravel()
        frame_period = 1.0 / self.cfg.camera.fps
        next_frame = next_dispatch = next_retire = 0.0
        step = 0
        t_wall = time.perf_counter()
        last_report = 0.0
        try:
            while d.time < horizon:
                t = float(d.time)
                while arrivals and arrivals[0].time <= t:
                    a = arrivals.pop(0)
                    w.feed(a.index)
                    self.on_belt.add(a.index)
                if t >= next_frame - 1e-9:
                    self._look()
                    next_frame += frame_period
                if t >= next_retire - 1e-9:
                    self._retire_departed()
                    next_retire += RETIRE_PERIOD
                if t >= next_dispatch - 1e-9:
                    self._dispatch()
                    next_dispatch += DISPATCH_PERIOD
                picks = {id(p): p for p in self.jobs.values()}.values()
                for a in range(N_AGENTS):
                    if a not in self.jobs:
                        d.ctrl[arm_act[a]] = self.commands[a]
                for p in picks:
                    p.n += 1
                    point, feed = p.move.at(p.n)
                    rows = list(p.arms)
                    d.ctrl[arm_act[rows]] = servo_command(point, feed, p.integral, p.world.servo_lead)[rows]
                mujoco.mj_step(m, d)
                step += 1
                if step % CONTACT_CHECK == 0:
                    self._check_arm_contacts()
                for p in list(picks):
                    if p.move.settled(p.n, d.qpos[arm_qpos], list(p.arms)) or p.n >= p.move.substeps:
                        p.resume()
                        if p.done:
                            self._finish(p)
                if self.frame_callback is not None:
                    self.frame_callback(m, d)
                if self.progress is not None and t - last_report >= 1.0:
                    self.progress(t, horizon)
                    last_report = t
        finally:
            for p in {id(p): p for p in self.jobs.values()}.values():
                p.cancel()
            self.camera.close()
            self.wall_time = time.perf_counter() - t_wall
        for rec in self.records:
            if rec.outcome == "pending":
                rec.outcome = "missed"
                rec.reason = self._why_missed(rec, "run ended") if rec.index in self.on_belt or rec.attempts \
                    else "run ended before it arrived"
        return self.records

    def _check_arm_contacts(self) -> None:
        d, arm_of = self.world.data, self.world.index.geom_arm
        for c in d.contact[: d.ncon]:
            a1, a2 = arm_of[c.geom1], arm_of[c.geom2]
            if a1 >= 0 and a2 >= 0 and a1 != a2 and c.dist < 0:
                n1 = mujoco.mj_id2name(self.world.model, mujoco.mjtObj.mjOBJ_GEOM, int(c.geom1))
                n2 = mujoco.mj_id2name(self.world.model, mujoco.mjtObj.mjOBJ_GEOM, int(c.geom2))
                self.arm_contacts.append((float(d.time), f"{n1}-{n2}"))


def run_conveyor(policy, cfg: CellConfig, seed: int, env: EnvConfig, seq: SequenceConfig = SequenceConfig(),
                 noise: float = 0.0, reach: str = "policy", plots_dir=None, video=None, on_object=None,
                 progress: bool = False) -> tuple[dict, list[str]]:
    """One conveyor run, end to end: the summary (``report.summarize``) and the files written
    (``--plots``: timeline and throughput PNGs; ``video``: a ``report.CellVideo``, closed here).
    ``on_object(line)`` gets each object's line once the run is over, in arrival order."""
    from mjx_grasp.cell import report

    bar = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(total=0, desc="conveyor", unit="sim s", bar_format="{l_bar}{bar}| {n:.0f}/{total:.0f} sim s [{elapsed}]")

    def tick(t: float, horizon: float) -> None:
        bar.total = round(horizon)
        bar.n = round(t)
        bar.refresh()

    cell = Cell(policy, cfg, seed, env, seq, noise=noise, reach=reach, frame_callback=video,
                progress=tick if bar is not None else None)
    try:
        records = cell.run()
    except BaseException:
        if video is not None:
            video.discard()
        raise
    finally:
        if bar is not None:
            bar.close()
    written = []
    if video is not None:
        path = video.close()
        if path is not None:
            written.append(str(path))
    if plots_dir is not None:
        written.append(str(report.plot_timeline(cell, plots_dir / "conveyor_timeline.png")))
        written.append(str(report.plot_throughput(cell, plots_dir / "conveyor_throughput.png")))
    if on_object is not None:
        for rec in records:
            on_object(rec.line())
    return {**report.summarize(cell), "seed": seed, "reach": reach, "noise": noise}, written
