"""The conveyor cell: arrivals, the camera, the dispatcher and both arms, in one loop.

Each physics step (2 ms) of the loop (``Cell.run``): lay due arrivals on the belt; render the
camera when a frame is due and update each object's track from complete views
(``perception.look``); retire objects that left downstream or fell; every
``CellConfig.dispatch_period`` ask the dispatcher for jobs for the free arms (the candidates
and the clash rule from ``windows.WindowPlanner``); then step the physics with every pick's
current move (``pick.CellPick.servo_targets``) and hand each pick the control back when its
move is over. Arm-arm contacts are counted on every ``CellConfig.contact_check`` th step (the
cell's own rule is zero).

The cell is the picks' ``pick.PickHost``: it holds what each arm is commanded between the
moves (an idle arm's servos hold it), which a pick sets for its own arms and reads for the other.
"""

from __future__ import annotations

import copy
import dataclasses
import math
import time
from collections.abc import Iterator, Sequence
from contextlib import AbstractContextManager

import mujoco
import numpy as np

from mjx_grasp import objects
from mjx_grasp.cell import dispatch, perception
from mjx_grasp.cell.camera import Camera, Detection
from mjx_grasp.cell.cell_world import CellWorld
from mjx_grasp.cell.pick import CellPick, Homing, Return
from mjx_grasp.cell.records import Attempt, ObjectRecord, why_missed
from mjx_grasp.cell.stream import Stream, draw_stream
from mjx_grasp.cell.windows import WindowPlanner
from mjx_grasp.config import CellConfig, EnvConfig, SceneConfig, SequenceConfig
from mjx_grasp.observation import N_AGENTS
from mjx_grasp.pick_place import FINGERS_OPEN, PickPlaceTask, PickPlaceWorld, Placed
from mjx_grasp.pick_place.outcome import placement_outcome


def cell_leads(cfg: CellConfig, policy_hold: int, seq: SequenceConfig) -> CellConfig:
    """``cfg`` with its leads (start to grip: ``reach_lead``, ``rod_reach_lead``, for the pick
    and place's reach: the policy's own hold of ``policy_hold`` steps, every step at rest) moved
    by what the cell's reach takes off or adds: its hold (``reach_hold_steps``, ``held_step_s``
    a step) and its streamed steps (``stream_reach``, ``streamed_reach_s``); never shorter than
    the approach. Without it a faster reach only makes the arms wait at the meeting point
    (measured: docs/conveyor_cell.md)."""
    fewer = 0 if cfg.reach_hold_steps is None else policy_hold - cfg.reach_hold_steps
    block, rod = cfg.held_step_s
    streamed_block, streamed_rod = cfg.streamed_reach_s if cfg.stream_reach else (0.0, 0.0)
    floor = seq.approach_lead_time
    return dataclasses.replace(cfg, reach_lead=max(floor, cfg.reach_lead - fewer * block - streamed_block),
                               rod_reach_lead=max(floor, cfg.rod_reach_lead - fewer * rod - streamed_rod))


class Cell:
    """One run of the conveyor cell (``CellConfig``) with a policy; ``run()`` returns the records."""

    def __init__(self, policy, cfg: CellConfig, seed: int, env: EnvConfig, seq: SequenceConfig = SequenceConfig(),
                 scene: SceneConfig = SceneConfig(), noise: float = 0.0, reach: str = "policy",
                 frame_callback=None, progress=None, stream: Stream | None = None) -> None:
        cfg.validate()
        seq.validate()
        cfg = cell_leads(cfg, env.reward.done_hold_steps, seq)
        if cfg.reach_hold_steps is not None:  # the picks' reach ends after this hold (the policy acts the same)
            env = dataclasses.replace(env, reward=dataclasses.replace(env.reward, done_hold_steps=cfg.reach_hold_steps))
        self.cfg, self.env, self.seq, self.scene, self.policy = cfg, env, seq, scene, policy
        self.intercept = seq.belt_reach == "intercept"  # the arms may set off before an object is in reach
        self.noise, self.reach_mode, self.frame_callback, self.progress = noise, reach, frame_callback, progress
        root = np.random.SeedSequence(seed)
        s_stream, s_camera, s_picks = root.spawn(3)
        self.stream = stream if stream is not None else draw_stream(np.random.default_rng(s_stream), cfg, scene, env)
        self.pick_rng = np.random.default_rng(s_picks)
        self.world = CellWorld(self.stream, cfg, scene, env)
        w = self.world
        self.commands = w.home_q.copy()  # each arm's commanded joints (2, 6) between moves
        self.fingers = np.full(N_AGENTS, FINGERS_OPEN)  # and fingers (2,)
        self.camera = Camera(w.model, cfg.camera, scene, w.geoms, w.arm_geoms, np.random.default_rng(s_camera))
        self.geom_to_index = {int(g): i for i, g in enumerate(w.geoms)}
        self.records = []
        for a in self.stream.arrivals:
            self.records.append(ObjectRecord(index=a.index, kind=a.kind, true_mode=a.placed.obj.grasp.label,
                                             true_shape=a.placed.obj.shape.value, arrival=a.time))
        self.on_belt: set[int] = set()
        self.tracks: dict[int, Detection] = {}  # the latest complete view of each object on the belt
        self.jobs: dict[int, CellPick] = {}  # by arm
        self._jobs_changed = True  # since the loop last listed the picks under way
        self.finished_jobs: list[CellPick] = []
        self.out_of_service: dict[int, str] = {}  # arms that could not get home, and why
        self.service_log: list[list] = []  # [arm, out since, back at (None: still out), why]
        self.homings: list[Homing] = []  # ways home of arms that were out of service, and of idle ones from their bin
        self.idle_at_bin: dict[int, CellPick] = {}  # idle arms left over their bin by their last pick (``chain_picks``)
        self.falling: list[CellPick] = []  # picks whose object was let go over a bin, not yet judged
        self._at_rest: dict[int, int] = {}  # by object: how many of the last judgements found it at rest
        self._stuck_views: dict[int, PickPlaceWorld] = {}  # the world view each stuck arm's pick had
        self._next_home_try = 0.0
        self.arm_contacts: list[tuple[float, str]] = []
        self.wall_time = 0.0
        self.frames_skipped = 0  # camera frames due that could have changed nothing (``needs_a_view``)
        self.planner = WindowPlanner(w, cfg, seq, scene, env)

    @property
    def windows(self) -> dict[int, dict[tuple[int, ...], dispatch.Candidate]]:
        """Each object's first pick window per arm option, as the camera's views gave them."""
        return self.planner.windows

    def true_windows(self) -> dict[int, list[dispatch.Candidate]]:
        """Every arrival's windows from a perfect view of it as it lands (``WindowPlanner.true_windows``)."""
        return self.planner.true_windows(self.stream.arrivals)

    # -- what a pick sees of the cell (pick.PickHost) --------------------------------------
    def joints_of(self, arms: Sequence[int]) -> np.ndarray:
        return self.commands[list(arms)]  # an index array: a copy

    def set_joints(self, arms: Sequence[int], q: np.ndarray) -> None:
        self.commands[list(arms)] = q

    def fingers_of(self, arms: Sequence[int]) -> np.ndarray:
        return self.fingers[list(arms)]

    def set_fingers(self, arms: Sequence[int], fingers: np.ndarray) -> None:
        self.fingers[list(arms)] = fingers

    def probing(self, view: PickPlaceWorld, box: Placed) -> AbstractContextManager[PickPlaceWorld]:
        return self.world.probing(view, box)

    def true_object(self, index: int) -> objects.ForeignObject:
        return self.stream.arrivals[index].placed.obj

    # -- the dispatcher -------------------------------------------------------------------
    def _picks(self) -> Iterator[CellPick]:
        """Each job under way once (a rod's pick holds both arms), in the order of ``jobs``."""
        return iter({id(p): p for p in self.jobs.values()}.values())

    def _send_home(self) -> None:
        """Try again to bring home the arms that could not get there after a pick, once the
        other arm is idle or stuck too (then both go together)."""
        now = float(self.world.data.time)
        stuck = tuple(sorted(a for a in self.out_of_service if a not in self.jobs))
        if not stuck or now < self._next_home_try:
            return
        if any(a in self.jobs for a in range(N_AGENTS) if a not in stuck):
            return  # the other arm is at work: its moves would block the way or be blocked by it
        self._next_home_try = now + self.cfg.home_retry
        homing = Homing(self, self._stuck_views[stuck[0]], stuck, self.seq)
        homing.free_at = now + dispatch.busy(stuck, self.cfg)  # no planned motion to predict from: the constant
        self._launch(homing)

    def _dispatch(self) -> None:
        if self.out_of_service:
            self._send_home()
        self._start_jobs()
        for a in [a for a in self.idle_at_bin if a not in self.jobs]:  # no job from over its bin: home to wait
            self._return(a)

    def _return(self, a: int) -> None:
        """Send arm ``a`` home from over its bin (``pick.Return``), in the time its pick predicted."""
        last = self.idle_at_bin.pop(a)
        ret = Return(self, last.world, (a,), self.seq)
        ret.free_at = float(self.world.data.time) + (last.home_s or 0.0)
        self._launch(ret)

    def _start_jobs(self) -> None:
        if not self.tracks:
            return
        found = self.planner.candidates(self.tracks, {j.index for j in self.jobs.values()})
        now = float(self.world.data.time)
        for c, _, _ in found:
            if c.window.opens <= now <= dispatch.last_start(c, self.cfg):
                self.records[c.key].had_window = True
                if not any(a in self.out_of_service for a in c.arms):
                    self.records[c.key].had_window_in_service = True
        free = tuple(a for a in range(N_AGENTS) if a not in self.jobs and a not in self.out_of_service)
        if not free:
            return
        busy_until = {a: math.inf for a in self.out_of_service}
        at_bin = {a: pick.home_s for a, pick in self.idle_at_bin.items()}
        for a, pick in self.jobs.items():  # when each pick under way is expected free, and where
            busy_until[a] = pick.free_at
            if pick.stays_at_bin:
                at_bin[a] = pick.home_s
        for key, arms in dispatch.choose([c for c, _, _ in found], free, now, self.cfg, busy_until, self.running(),
                                         self.planner.clash, at_bin):
            c, task, det = next((c, t, d) for c, t, d in found if c.key == key and c.arms == arms)
            self._start(c, task, det)

    def picked(self) -> set[int]:
        """The objects a pick holds (an arm on its way back into service holds none)."""
        return {p.index for p in self.jobs.values() if not isinstance(p, Homing)} | {p.index for p in self.falling}

    def needs_a_view(self) -> bool:
        """Whether the camera's next frame can change anything: some object on the belt that no
        pick holds has no complete view yet. A pick is planned from the first complete view
        since the object's last attempt and later views of it are not read, so a frame with
        nothing else to show is not rendered (a frame costs more than the physics of its
        interval on a CPU)."""
        busy = self.picked()
        return any(i not in busy and i not in self.tracks for i in self.on_belt)

    def running(self) -> tuple[tuple[int, tuple[int, ...], float], ...]:
        """(object, arms, start) of each pick under way (an arm on its way back into service
        is not one: it has no object on the belt)."""
        picks = {id(p): p for p in self.jobs.values() if not isinstance(p, Homing)}.values()
        return tuple((p.index, p.arms, p.started) for p in picks)

    def _start(self, c: dispatch.Candidate, task: PickPlaceTask, det: Detection) -> None:
        i, arms, win = c.key, c.arms, c.window
        task = copy.deepcopy(task)  # the pick moves its points with the belt
        view = self.world.view(i, task, arms)
        meet_at = None
        if self.intercept:  # where the arms wait for it: its pre-grasp points at the meeting time
            now = float(self.world.data.time)
            meet_at = win.meeting_time(now, dispatch.lead(arms, self.cfg) - self.seq.approach_lead_time)
        pick = CellPick(self, view, i, arms, det.time, self.policy, self.seq,
                        np.random.default_rng(self.pick_rng.integers(2**63)), self.noise, self.reach_mode, meet_at,
                        grip_by=win.closes, stays_at_bin=dispatch.ends_at_bin(c, self.cfg))
        pick.over_bin = any(self.idle_at_bin.pop(a, None) is not None for a in arms)  # it sets off from there
        pick.free_at = dispatch.free_at(c, float(self.world.data.time), self.cfg)  # for the dispatcher's plans
        pick.home_s = c.home
        self.records[i].attempts.append(Attempt(arms=arms, start=float(self.world.data.time)))
        self.tracks.pop(i, None)
        self._launch(pick)

    def _launch(self, pick: CellPick) -> None:
        """Give ``pick`` its arms and run it to its first move (or to its end)."""
        for a in pick.arms:
            self.jobs[a] = pick
        self._jobs_changed = True
        pick.start()
        if pick.done:
            self._finish(pick)

    def _finish(self, pick: CellPick) -> None:
        if pick.error is not None:
            raise pick.error
        for a in pick.arms:
            self.jobs.pop(a, None)
        self._jobs_changed = True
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
        if pick.at_bin:  # free from over its bin; its object is judged where it comes to rest
            self.idle_at_bin[pick.arms[0]] = pick
            self.falling.append(pick)
            return
        self._conclude(pick)

    def _judge_drops(self, final: bool = False) -> None:
        """Each object let go over a bin by a pick that stayed there, judged on every call (the
        loop's ``retire_period``) from the release on: a success once it rests inside its bin on
        two calls in a row (one still moment, so soon after the drop, may be a bounce's top),
        else what it is ``CellConfig.chute_rest_wait`` after the release (or at the run's end)."""
        now = float(self.world.data.time)
        for pick in list(self.falling):
            outcome, detail = placement_outcome(pick.world, self.seq, self.true_object(pick.index))
            still = self._at_rest.get(pick.index, 0) + 1 if outcome == "success" else 0
            self._at_rest[pick.index] = still
            if still >= 2 or final or now - pick.dropped_at >= self.cfg.chute_rest_wait - 1e-9:
                pick.result = dataclasses.replace(pick.result, outcome=outcome, detail=detail)
                self.falling.remove(pick)
                self._at_rest.pop(pick.index)
                self._conclude(pick)

    def _conclude(self, pick: CellPick) -> None:
        """The finished pick's attempt and its object's record."""
        self.planner.replan(pick.index)  # a retry is planned from a new view
        rec = self.records[pick.index]
        att = rec.attempts[-1]
        res = pick.result
        att.end, att.outcome, att.detail = pick.finished, res.outcome, res.detail
        att.cycle_time, att.phase_time, att.from_bin = res.cycle_time, dict(res.phase_time), pick.from_bin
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

    # -- the belt -------------------------------------------------------------------------
    def _on_belt_at(self, pos: np.ndarray) -> bool:
        s = self.scene
        return bool(s.belt_x[0] - 0.02 <= pos[0] <= s.belt_x[1] + 0.02 and pos[2] > s.belt_top - self.cfg.fell_below)

    def _retire(self, i: int) -> None:
        self.world.remove(i)
        self.on_belt.discard(i)
        self.tracks.pop(i, None)

    def _retire_departed(self) -> None:
        busy = {j.index for j in self.jobs.values()} | {p.index for p in self.falling}
        for i in sorted(self.on_belt):
            if i in busy:
                continue
            pos, _ = self.world.pose(i)
            rec = self.records[i]
            if pos[1] > self.cfg.exit_y:
                rec.outcome, rec.left = "missed", float(self.world.data.time)
                rec.reason = why_missed(rec, "passed")
                self._retire(i)
            elif not self._on_belt_at(pos):
                rec.outcome, rec.left = "missed", float(self.world.data.time)
                rec.reason = "fell off the belt"
                self._retire(i)

    # -- the loop -------------------------------------------------------------------------
    def run(self, until: float | None = None) -> list[ObjectRecord]:
        w, m, d = self.world, self.world.model, self.world.data
        horizon = self.stream.horizon if until is None else until
        arrivals = list(self.stream.arrivals)
        arm_act = w.index.arm_act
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
                    if self.needs_a_view():
                        perception.look(self)
                    else:
                        self.frames_skipped += 1
                    next_frame += frame_period
                if t >= next_retire - 1e-9:
                    self._judge_drops()
                    self._retire_departed()
                    next_retire += self.cfg.retire_period
                if t >= next_dispatch - 1e-9:
                    self._dispatch()
                    next_dispatch += self.cfg.dispatch_period
                if self._jobs_changed:  # the picks under way and the idle arms, as the jobs have them now
                    picks = list(self._picks())
                    idle = [a for a in range(N_AGENTS) if a not in self.jobs]
                    idle_act = arm_act[idle].ravel()
                    self._jobs_changed = False
                d.ctrl[idle_act] = self.commands[idle].ravel()  # an idle arm's servos hold its command
                for p in picks:
                    d.ctrl[arm_act[list(p.arms)]] = p.servo_targets()
                mujoco.mj_step(m, d)
                step += 1
                if step % self.cfg.contact_check == 0:
                    self._check_arm_contacts()
                for p in picks:
                    if p.move_over():
                        p.resume()
                        if p.done:
                            self._finish(p)
                if self.frame_callback is not None:
                    self.frame_callback(m, d)
                if self.progress is not None and t - last_report >= 1.0:
                    self.progress(t, horizon)
                    last_report = t
        finally:
            for p in self._picks():
                p.cancel()
            self.camera.close()
            self.wall_time = time.perf_counter() - t_wall
        self._judge_drops(final=True)
        for rec in self.records:
            if rec.outcome == "pending":
                rec.outcome = "missed"
                rec.reason = why_missed(rec, "run ended") if rec.index in self.on_belt or rec.attempts \
                    else "run ended before it arrived"
        return self.records

    def _check_arm_contacts(self) -> None:
        d, arm_of = self.world.data, self.world.index.geom_arm
        if d.ncon == 0:
            return
        g1, g2 = d.contact.geom1[: d.ncon], d.contact.geom2[: d.ncon]  # arrays over the contacts: no Python loop
        a1, a2 = arm_of[g1], arm_of[g2]
        for k in np.flatnonzero((a1 >= 0) & (a2 >= 0) & (a1 != a2) & (d.contact.dist[: d.ncon] < 0)):
            n1 = mujoco.mj_id2name(self.world.model, mujoco.mjtObj.mjOBJ_GEOM, int(g1[k]))
            n2 = mujoco.mj_id2name(self.world.model, mujoco.mjtObj.mjOBJ_GEOM, int(g2[k]))
            self.arm_contacts.append((float(d.time), f"{n1}-{n2}"))
