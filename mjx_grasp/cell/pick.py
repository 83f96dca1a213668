"""One pick in the conveyor cell: the pick and place's episode (``pick_place.Episode``: the policy's
reach, the scripted approach, grip, carry and place, the fence) run on a moving stream with
the other arm busy with picks of its own.

The episode's logic is the pick and place's, unchanged; what differs is where it looks and how its
moves reach the servos:

- **From the camera.** The task (grasp and pre-grasp points) is planned from the detected box,
  and until the grip the object is believed to be where the belt has carried that detection
  (the belt's speed is known: its drive's encoder); planning and motion never read the true
  pose (the episode's judges of a drop and of the placement do, as in the pick and place). After the
  grip, the carry's landing is checked with the detected box carried by the gripper.
- **Shared time.** The episode runs as a coroutine of the cell's loop (a thread that runs only
  while the loop waits for it): each commanded move is handed to the loop, which steps the
  physics for both arms' moves at once (``Setpoints``) and hands control back when this move
  is done. Its own arms' commands are its; the other arm's rows follow that arm.
- **The fence waits.** A single-arm command that would bring the arms within the fence's margin
  waits for the other arm (in steps of ``CellConfig.wait_step``) for up to
  ``CellConfig.fence_wait`` seconds before the pick is given up; a two-arm pick's own fence
  stop is immediate, as in the replay.
- **Back home, or on from the bin.** After its episode the arm returns to the home pose (the
  reach's start), raised first if it is low (from over a bin it has just dropped into: straight,
  where that is clear), at the CR5's limits (two arms that carried a rod: back along the carry
  only as far as a clear joint move home needs, ``CellPick._go_home``). A block's pick that the
  cell lets stay over its bin (``stays_at_bin``) ends at the release instead; the next pick of
  that arm then starts from there (``_transit``), or ``Return`` takes the idle arm home.

**One interface each way.** The loop drives a pick by ``start``, ``servo_targets`` (its arms'
actuator targets for the next physics step), ``move_over``, ``resume`` and ``cancel``; the pick
sees the cell only through ``PickHost``.
"""

from __future__ import annotations

import dataclasses
import itertools
import math
import threading
from collections.abc import Iterator, Sequence
from contextlib import AbstractContextManager
from typing import Protocol

import numpy as np

from mjx_grasp import kinematics, objects
from mjx_grasp.cell.cell_world import CellWorld
from mjx_grasp.config import CellConfig, SequenceConfig
from mjx_grasp.observation import N_AGENTS
from mjx_grasp.pick_place import (
    FINGERS_OPEN,
    PHASES,
    Episode,
    EpisodeResult,
    PickPlaceWorld,
    Placed,
    Plan,
    Unreachable,
    carry_options,
    ik_path,
    lerp,
    make_carry_plan,
    make_plan,
    plan_is_clear,
    step_durations,
    transfer_turns,
)
from mjx_grasp.pick_place.outcome import placement_outcome
from mjx_grasp.pick_place.servo import FenceStop, Setpoints, Streamed, check_joint_limits, servo_command

PARTING = 1e-4  # m: a command that widens the arms' distance by more than this moves them apart
ALL_ARMS = tuple(range(N_AGENTS))


class PickHost(Protocol):
    """What a pick sees of the cell it runs in (``cell.Cell`` is one): every arm's commanded
    joints (2, 6) and fingers (2,) between moves, by arm (a pick sets its own arms' and reads
    the other's; the getters return copies); the cell's tunables; the planner's probe (the
    pick's world with the detected box as its object); and an object's true shape, for the
    scoring only."""

    cfg: CellConfig

    def joints_of(self, arms: Sequence[int]) -> np.ndarray: ...
    def set_joints(self, arms: Sequence[int], q: np.ndarray) -> None: ...
    def fingers_of(self, arms: Sequence[int]) -> np.ndarray: ...
    def set_fingers(self, arms: Sequence[int], fingers: np.ndarray) -> None: ...
    def probing(self, view: PickPlaceWorld, box: Placed) -> AbstractContextManager[PickPlaceWorld]: ...
    def true_object(self, index: int) -> objects.ForeignObject: ...


def joint_move(q_from: np.ndarray, q_to: np.ndarray, cfg: CellConfig) -> np.ndarray:
    """Joint targets (K, 2, 6) from ``q_from`` (exclusive) to ``q_to``: ``cfg.return_steps`` of
    them, or more, so that no joint moves more than ``cfg.return_step_rad`` between two."""
    steps = max(cfg.return_steps, int(np.ceil(np.abs(q_to - q_from).max() / cfg.return_step_rad)))
    return lerp(q_from, q_to, steps)


class Cancelled(BaseException):
    """The cell's run ended while this pick was under way (not an outcome: the thread stops)."""


class CellPick(Episode):
    """The pick and place's episode as one arm's (or both arms') pick in the cell; see the module."""

    # whether a move of both arms that widens their distance may pass the fence inside its
    # margin (a two-arm pick's fence stop is immediate, as in the pick and place)
    parts_arms = False

    def __init__(self, cell: PickHost, world: CellWorld, index: int, arms: tuple[int, ...], planned_at: float,
                 policy, seq: SequenceConfig, rng: np.random.Generator, noise: float = 0.0, reach: str = "policy",
                 meet_at: float | None = None, grip_by: float | None = None, stays_at_bin: bool = False) -> None:
        super().__init__(world, policy, seq, noise, rng)
        self.meet_at = meet_at  # s: with an intercept, when the arms meet the object (``dispatch.Window``)
        self.grip_by = grip_by  # s: the last moment its window allows the grip (``dispatch.Window.closes``)
        self.cell, self.index, self.arms, self.reach_mode = cell, index, tuple(arms), reach
        self._rows = list(self.arms)  # this pick's rows of the (2, ...) arrays
        self.cfg = cell.cfg
        self.others = [a for a in range(N_AGENTS) if a not in self.arms]
        self.q_cmd = cell.joints_of(ALL_ARMS)
        self.finger_cmd = cell.fingers_of(ALL_ARMS)
        self.planned_at = planned_at  # the task's points are where the belt had the object then
        self._setpoints: Setpoints | None = None  # the move handed to the loop, and its physics steps so far
        self._steps = 0
        self.result: EpisodeResult | None = None
        self.error: BaseException | None = None
        self.return_time = 0.0
        self.wait_time = 0.0
        self.started = float(world.data.time)
        self.finished: float | None = None
        self.cancelled = False
        self.stuck: str | None = None  # why the arm could not get home (it is then out of service)
        self._to_pick, self._to_cell = threading.Semaphore(0), threading.Semaphore(0)
        self._thread = threading.Thread(target=self._main, daemon=True)
        self.carry = None  # the carry planned at the grip (a two-arm pick goes back along it)
        self.dropped_at: float | None = None  # s: when the object was let go over a bin
        # whether the arm starts over a bin (the last pick's drop) and whether it stays over its
        # own after the drop, for the next job (``CellConfig.chain_picks``: a block's pick only,
        # ``dispatch.ends_at_bin``; the cell judges the drop)
        self.over_bin = False  # the cell says so where it starts a pick from there
        self.from_bin = False  # whether it set off from over a bin (``_transit``) ...
        self.transit = ""  # ... and how: "direct" to the rehearsed reach's end, or "home" first
        self.stays_at_bin = stays_at_bin
        self.at_bin = False  # it ended there, the object let go and still falling
        self.free_at = math.inf  # s: when the dispatcher expects this pick's arms free (``dispatch.free_at``)
        self.home_s: float | None = None  # s its way home from the bin is predicted to take (``dispatch.Candidate.home``)
        self._stream: tuple[np.ndarray, np.ndarray] | None = None  # a streamed reach's set-points and velocity, moving
        self._rehearsing = False  # the policy's reach run in the kinematics alone (``_rehearse``)

    # -- the coroutine ----------------------------------------------------------------------
    def start(self) -> None:
        """Run the pick until its first move is handed over (or it ends)."""
        self._thread.start()
        self._to_cell.acquire()

    def servo_targets(self) -> np.ndarray:
        """The actuator targets (len(arms), 6) of this pick's arms for the next physics step of
        its current move (the pick and place's servo law, ``servo_command``)."""
        self._steps += 1
        point, feed = self._setpoints.at(self._steps)
        return servo_command(point, feed, self.integral, self.world.servo_lead)[self._rows]

    def move_over(self) -> bool:
        """Whether the current move is done after the physics step just taken: its joints
        settled, or its steps used up."""
        move, n = self._setpoints, self._steps
        if n >= move.substeps:
            return True
        if not move.checks_settle(n):  # most steps: no need to read the joints
            return False
        w = self.world
        return move.settled(n, w.data.qpos[w.index.arm_qpos.ravel()], self._rows)

    def resume(self) -> None:
        """The current move is done: run the pick until it hands over the next (or ends)."""
        self._to_pick.release()
        self._to_cell.acquire()

    def cancel(self) -> None:
        self.cancelled = True
        if self._thread.is_alive():
            self._to_pick.release()
            self._thread.join()

    @property
    def done(self) -> bool:
        return self.finished is not None

    def _main(self) -> None:
        try:
            self._episode()
            if self.stays_at_bin and self.dropped_at is not None and self.result.outcome == "success":
                self.at_bin = True  # free for its next job from here; the cell judges the drop
            else:
                try:
                    self._go_home()
                except FenceStop as e:
                    self.stuck = f"return home: {e}"
                if self.dropped_at is not None and self.result.outcome == "success":
                    self._judge_drop()
        except Cancelled:
            return
        except BaseException as e:  # noqa: BLE001 - handed to the cell's loop, which raises it
            self.error = e
        self.finished = float(self.world.data.time)
        self._setpoints = None
        self._to_cell.release()

    def _episode(self) -> None:
        self._reanchor()  # the detection's points, where the belt has them now
        if self.meet_at is not None:  # and where it will have them when the arms meet it
            ahead = self.world.belt_speed * max(self.meet_at - self.planned_at, 0.0)
            self.meet = self.world.task.pregrasp + np.array([0.0, ahead, 0.0])
        self.result = self.run(self.reach_mode)
        self.world.set_servo_stiffness(1.0)  # a two-arm pick that ended mid-carry leaves them soft

    def _move(self, move: Setpoints) -> np.ndarray:
        """Hand the move to the cell's loop; come back when it is done."""
        w, d = self.world, self.world.data
        for a in self.arms:
            d.ctrl[w.index.finger_act[a]] = self.finger_cmd[a]
        self.cell.set_joints(self.arms, move.q_cmd[list(self.arms)])
        self.cell.set_fingers(self.arms, self.finger_cmd[list(self.arms)])
        self._setpoints, self._steps = move, 0
        self._to_cell.release()
        self._to_pick.acquire()
        if self.cancelled:
            raise Cancelled
        goal = move.goal
        self.cell.set_joints(self.arms, goal[list(self.arms)])
        return goal

    # -- the episode's hooks ----------------------------------------------------------------
    def control(self, q_cmd: np.ndarray, fingers: np.ndarray, phase: str, duration: float | None = None,
                settle: bool | None = None, ride: np.ndarray | None = None) -> None:
        """The episode's control step with the other arm's rows taken from that arm; a step
        that is not streamed (``_streams``) first lets a streamed reach come to rest. While the
        reach is rehearsed (``_rehearse``) a step only sets the command."""
        if self._rehearsing:
            self.q_cmd = q_cmd.copy()
            self.q_cmd[self.others] = self.cell.joints_of(self.others)
            return
        if not self._streams(phase, duration, settle, ride):
            self._brake()
        q_cmd, fingers = q_cmd.copy(), np.asarray(fingers, float).copy()
        q_cmd[self.others] = self.q_cmd[self.others] = self.cell.joints_of(self.others)
        fingers[self.others] = self.cell.fingers_of(self.others)
        super().control(q_cmd, fingers, phase, duration, settle, ride)

    def _streams(self, phase: str, duration: float | None, settle: bool | None, ride: np.ndarray | None) -> bool:
        """Whether a control step is one of the reach's streamed steps (``CellConfig.stream_reach``):
        a policy step (no duration, settling) towards still points (not riding the belt)."""
        return self.cfg.stream_reach and phase == "reach" and duration is None and settle is not False and ride is None

    def _setpoints_for(self, q_from: np.ndarray, q_cmd: np.ndarray, phase: str, settle: bool, duration: float | None,
                       ride: np.ndarray | None) -> Setpoints:
        """A streamed reach step (``servo.Streamed``) goes on from where the last left the set-points."""
        if not self._streams(phase, duration, settle, ride):
            return super()._setpoints_for(q_from, q_cmd, phase, settle, duration, ride)
        w = self.world
        start, velocity = self._stream if self._stream is not None else (q_from, np.zeros_like(q_from))
        move = Streamed(start, velocity, q_cmd, self._rows, self.seq, w.model.opt.timestep, w.env.min_step_time)
        self._stream = move.end
        return move

    def _brake(self) -> None:
        """A streamed reach comes to rest on its last command and settles there (counted to
        the reach; contacts judged as after any step)."""
        if self._stream is None:
            return
        (start, velocity), self._stream = self._stream, None
        w, d = self.world, self.world.data
        t0 = float(d.time)
        self._move(Streamed(start, velocity, self.q_cmd, self._rows, self.seq, w.model.opt.timestep,
                            w.env.min_step_time, stop=True))
        self._counted_to_reach(t0)

    def _counted_to_reach(self, t0: float) -> None:
        """Moves made outside ``control`` since ``t0`` (a stream's braking, the way from a bin)
        counted to the reach: their time, the contacts after them, the log."""
        w = self.world
        self.phase_time["reach"] = self.phase_time.get("reach", 0.0) + float(w.data.time) - t0
        self.collisions.extend(f"reach: {h}" for h in w.arm_collisions(w.data, fingers_on_object=False))
        self.log.record("reach", w)

    def _observed(self) -> tuple[np.ndarray, np.ndarray]:
        """While the reach streams, the policy observes the arms where they are commanded (the
        kinematics of its last command, as in training, where the arm is where it was told):
        their set-points are still on the way there; so does a rehearsal."""
        if self._stream is None and not self._rehearsing:
            return super()._observed()
        anchors, tcp = kinematics.chain_points(self.q_cmd)
        bases = self.world.bases
        return anchors + bases[:, None], tcp + bases

    def reach(self, oracle: bool = False) -> tuple[bool, int]:
        """The pick and place's reach; an arm that starts away from home (over the bin of its
        last pick) first goes to where that reach would take it from home (``_transit``)."""
        if self._away_from_home():
            self._transit(oracle)
        return super().reach(oracle)

    def _away_from_home(self) -> bool:
        return bool(np.abs(self.q_cmd[self._rows] - self.world.home_q[self._rows]).max() > 1e-9)

    def _transit(self, oracle: bool) -> None:
        """From over a bin to the reach's end: the policy was trained to reach from home, so its
        reach is run from there in the kinematics alone (``_rehearse``) and the arm goes by one
        joint move at the CR5's limits from where it is to that reach's last command, swept and
        under the fence (the reach that follows then holds there, the policy's own test). Where
        the rehearsed reach fails or the move is not clear, the arm goes home first and the
        reach starts there. Counted to the reach."""
        w = self.world
        t0 = float(w.data.time)
        self.from_bin = self.over_bin
        self.finger_cmd[self._rows] = FINGERS_OPEN
        goal = self._rehearse(oracle)
        path = None if goal is None else joint_move(self.q_cmd, goal, self.cfg)
        self.transit = "direct" if path is not None and self._swept_clear(path) and self._keeps_margin(path) else "home"
        if self.transit == "direct":
            self._run_path(path, self.finger_cmd)
        else:
            for part in self._way_home(self.arms):
                self._run_path(part, self.finger_cmd)
        self.over_bin = False
        self._counted_to_reach(t0)

    def _rehearse(self, oracle: bool) -> np.ndarray | None:
        """The joint command (2, 6) the reach ends on when run from home in the kinematics
        alone: each step the policy observes its arm where it was commanded, as in training and
        in the streamed reach; the meeting points are still, so no time need pass. None where
        that reach fails or its targets move (no intercept)."""
        if self.meet is None:
            return None
        kept = (self.q_cmd.copy(), self.missed, self.reach_end, self.meet.copy(), self.met_again, self.meet_wait)
        self.q_cmd[self._rows] = self.world.home_q[self._rows]
        self._rehearsing = True
        try:
            reached, _ = super().reach(oracle)
            goal = self.q_cmd.copy() if reached and not self.missed else None
        finally:
            self._rehearsing = False
            self.q_cmd, self.missed, self.reach_end, self.meet, self.met_again, self.meet_wait = kept
        return goal

    def _arrived(self) -> bool:
        return False if self._rehearsing else super()._arrived()

    def fence(self, q_cmd: np.ndarray) -> None:
        """The pick and place's fence, shared with the other arm: a command that would bring the arms
        within the margin waits for it, unless it moves this arm away from the other (two
        arms that came close, each waiting for the other, could otherwise never part). The
        other arm counts both where it is commanded and where its joints are (``_distance``)."""
        check_joint_limits(q_cmd, self.arms)
        waited = 0.0
        margin = self.seq.fence_margin
        while True:
            dist = self._distance(q_cmd)
            if dist >= margin:
                return
            if (len(self.arms) < N_AGENTS or self.parts_arms) and dist > self._distance(self.q_cmd) + PARTING:
                return
            if len(self.arms) == N_AGENTS or waited >= self.cfg.fence_wait:
                raise FenceStop(f"arms would come within {dist * 1000:.0f} mm of each other")
            self._hold(self.cfg.wait_step)
            waited += self.cfg.wait_step
            self.wait_time += self.cfg.wait_step

    def _distance(self, q_cmd: np.ndarray) -> float:
        """Least distance (capped at the fence's margin) between this pick's arms at ``q_cmd``
        and the other arm, both where it is commanded and where its joints are: a servo lags its
        command (most on the way home, at the CR5's limits): judged by its command alone, an arm
        could move into the place the other is still leaving."""
        margin = self.seq.fence_margin
        q = self.cell.joints_of(ALL_ARMS)
        q[list(self.arms)] = q_cmd[list(self.arms)]
        dist = self.world.arm_distance(q, margin)
        if self.others and dist >= margin:
            w = self.world
            q[self.others] = w.data.qpos[w.index.arm_qpos[self.others]]
            dist = min(dist, w.arm_distance(q, margin))
        return dist

    def _hold(self, seconds: float) -> None:
        self._brake()
        w = self.world
        self._move(Setpoints(self.q_cmd, self.q_cmd, w.env, self.seq, w.model.opt.timestep, w.belt_speed, False,
                             seconds))

    def _on_object(self, points: np.ndarray) -> np.ndarray:
        """Where the belt has carried points planned at ``planned_at`` (the camera's belief)."""
        return points + np.array([0.0, self.world.belt_speed * (self.world.data.time - self.planned_at), 0.0])

    def _reanchor(self) -> None:
        task = self.world.task
        task.pregrasp, task.grasp = self._on_object(task.pregrasp), self._on_object(task.grasp)
        task.target.pos = self._on_object(task.target.pos[None])[0]
        self.planned_at = float(self.world.data.time)

    def _arrival_radius(self) -> float:
        """``CellConfig.arrival_radius``: the approach is planned from the reached pose, so arms
        a little off their points when the object comes start it from there."""
        return self.cfg.arrival_radius if self.cfg.arrival_radius is not None else super()._arrival_radius()

    def _meet_again(self) -> float | None:
        """The object came before the arms held its meeting points: they meet it again
        ``CellConfig.late_meeting_s`` of belt further on, still (a policy settles on a still
        point sooner than it catches a moving one); they track its moving points where that is
        None, or where the grip after that meeting (the approach's lead later) would fall after
        its window closes (tracking grips as soon as the arms catch it)."""
        later = self.cfg.late_meeting_s
        if later is None:
            return None
        if self.grip_by is not None and float(self.world.data.time) + later + self.seq.approach_lead_time > self.grip_by:
            return None
        self.met_again += 1
        return self.world.belt_speed * later

    def _grasp_as_settled(self) -> None:
        """The cell plans from its camera's detection, never from the true pose: the grasp
        stays the one planned from the detected box."""

    def _believed(self) -> Placed:
        """The detected box where the belt has carried it by now."""
        t = self.world.task.target
        return Placed(obj=t.obj, pos=self._on_object(t.pos[None])[0], rot=t.rot, yaw=t.yaw)

    def _clear(self, plan) -> bool:
        """The plan swept with the detected box in the grippers: no arm touches anything else
        (a neighbour on the belt, coal, the other arm), the box touches nothing on the way
        (the coal and the neighbours moving on with the belt), and it lands inside the
        placement area."""
        with self.cell.probing(self.world, self._believed()) as probe:
            return plan_is_clear(probe, plan, fence_margin=self.seq.fence_margin, belt_speed=self.world.belt_speed)

    def _first_plan(self):
        """As the pick and place's, with the landing kept inside the placement area for the detected
        box (an object may lie anywhere across the belt), and swept with it; the fingers turn
        on the way down (``CellConfig.turn_descending``) and close to a gap about the box
        (``CellConfig.pre_close``), the carry into a bin is blended (``CellConfig.blends``),
        where such a plan is clear. The carry is planned again at the grip, where the belt will
        have taken the object, so where no whole sequence from here is clear the approach alone
        will do (swept; the carry's own sweep then comes at the grip)."""
        box = self._believed()
        footprint = objects.posed(box.obj.mesh.vertices, box.rot, box.pos)
        drop = self._drop()
        lift = None if drop is None else self.cfg.drop_lifts[0]  # into a bin: the low lift the carry tries first
        cfg = self.cfg
        approaches = dict.fromkeys([(cfg.turn_descending, cfg.pre_close), (cfg.turn_descending, False), (False, False)])
        for descending, pre_close in approaches:  # the faster approach first
            for turn in transfer_turns(self.world, self.world.task.grasp):
                plan = make_plan(self.world, self.q_cmd.copy(), self.seq, turn=turn, footprint=footprint, drop=drop,
                                 turn_descending=descending, lift=lift, pre_close=pre_close, blend=cfg.blends)
                if plan is None:  # the carry is planned again at the grip: the approach is what must exist now
                    plan = make_plan(self.world, self.q_cmd.copy(), self.seq, turn=turn, drop=drop,
                                     turn_descending=descending, pre_close=pre_close)
                if plan is not None and self._clear(plan):
                    return plan
        plan = make_plan(self.world, self.q_cmd.copy(), self.seq, carry=False)
        if plan is not None and not self._clear(plan):
            raise FenceStop("the approach from the reached pose would touch something (swept with the detected box)")
        return plan

    def _carry_plan(self):
        """As the pick and place's, from the camera's box: the landing keeps the detected box inside the
        placement area, and the sweep carries the box (the object's true shape is not the
        controller's to know)."""
        box = self._believed()
        footprint = objects.posed(box.obj.mesh.vertices, box.rot, box.pos)
        grasp = np.array([self.world.tcp_of(a, self.q_cmd[a]) for a in range(N_AGENTS)])
        drop = self._drop(grasp)
        options = list(carry_options(self.world, grasp, self.seq))
        if drop is not None:  # one landing, the bin: only the lifts and the ways round differ,
            # and first the low lifts (the bins' rims are the belt top)
            options = list(dict.fromkeys([(low, 0.0, turn) for low in self.cfg.drop_lifts for _, _, turn in options]
                                         + [(lift, 0.0, turn) for lift, _, turn in options]))
        blends = dict.fromkeys((self.cfg.blends and drop is not None, False))  # blended first, where it is clear
        for (lift, offset, turn), blend in itertools.product(options, blends):
            plan = make_carry_plan(self.world, self.q_cmd.copy(), self.seq, offset, turn=turn, lift=lift,
                                   footprint=footprint, drop=drop, blend=blend)
            if plan is not None and self._clear(plan):
                self.carry = plan
                return plan
        return None

    def _drop(self, grasp: np.ndarray | None = None) -> np.ndarray | None:
        """With chutes, where the object is let go from the grasp points ``grasp`` (2, 3;
        default the task's): ``CellWorld.drop_point``; None where it goes to the table."""
        w = self.world
        return w.drop_point(w.task.grasp if grasp is None else grasp)

    def judge_placement(self, obj=None) -> tuple[str, str]:
        """Judged on the object's true hull (the scoring, not the controller). An object let go
        over a bin is still falling: it is judged once the arm has left (``_judge_drop``), and
        the episode ends as a success until then."""
        if self._drop() is not None:
            self.dropped_at = float(self.world.data.time)
            self.over_bin = True
            return "success", ""
        return super().judge_placement(self.cell.true_object(self.index))

    def _judge_drop(self) -> None:
        """The dropped object judged where it has come to rest (inside its bin, on its floor,
        still): after the way home, and if it is still moving then, after waits of 0.1 s at
        home until ``CellConfig.chute_rest_wait`` has passed since the release."""
        w = self.world
        outcome = placement_outcome(w, self.seq, self.cell.true_object(self.index))
        while outcome[0] != "success" and float(w.data.time) - self.dropped_at < self.cfg.chute_rest_wait - 1e-9:
            self._hold(0.1)
            outcome = placement_outcome(w, self.seq, self.cell.true_object(self.index))
        self.result = dataclasses.replace(self.result, outcome=outcome[0], detail=outcome[1])

    # -- after the episode ------------------------------------------------------------------
    def _go_home(self) -> None:
        """Back to the home pose, fingers open, at the CR5's limits: the gripper up first if it
        is low, then a joint move home, which swings an arm back the way its transfer came. A
        two-arm pick that placed its object first goes back along its transfer, both arms in
        lock step (their bases turned inwards to carry it: swung home from the placement area
        they would pass through each other), until a joint move of both straight home keeps the
        fence's margin and touches nothing; that far back and then home is one move. Failing
        that, it goes all the way back and sends its arms home together or one after the
        other, in the order that keeps them the fence's margin apart, each step under the fence."""
        w = self.world
        t0 = float(w.data.time)
        fingers = self.finger_cmd.copy()
        fingers[list(self.arms)] = FINGERS_OPEN
        self.finger_cmd = fingers
        behind = all(w.tcp_of(a, self.q_cmd[a])[0] < w.bases[a][0] for a in self.arms)  # over the placement side
        if len(self.arms) == N_AGENTS and behind and self.carry is not None:
            # the transfer's joint path backwards, from above the landing to above the belt,
            # as far as needed: from the first of its waypoints whose joint move home is clear
            # the arms go straight home, all in one move
            transfer = np.flatnonzero(self.carry.phase == PHASES.index("transfer"))
            back = self.carry.q[np.r_[transfer[::-1], transfer[0] - 1]]
            back = np.concatenate([joint_move(self.q_cmd, back[0], self.cfg), back[1:]])
            for k in range(0, len(back), self.cfg.shortcut_stride):
                home = joint_move(back[k], w.home_q, self.cfg)
                if self._swept_clear(home):
                    self._run_path(np.concatenate([back[: k + 1], home]), fingers)
                    self.return_time = float(w.data.time) - t0
                    return
            self._run_path(back, fingers)
        # both arms at once where that way keeps the fence's margin all along, else one arm
        # after the other, in the first order whose whole way keeps it
        # the joint move home first, then the same with each arm folded first (its base turned
        # last: a folded arm sweeps a smaller circle past the other, which frees arms that
        # stopped close together behind the bases)
        orders = [self.arms, self.arms[::-1]] if len(self.arms) == N_AGENTS else [self.arms]
        together = len(self.arms) == N_AGENTS

        def ways() -> Iterator[list[np.ndarray]]:  # built one at a time: the first usually does
            for fold in (False, True):
                if together:
                    yield self._way_home_together(fold)
                for o in orders:
                    yield self._way_home(o, fold)

        first = way = None
        for candidate in ways():
            first = candidate if first is None else first
            if self._keeps_margin(np.concatenate(candidate)):
                way = candidate
                break
        way = first if way is None else way  # none keeps it: the first, which the fence stops
        for part in way:  # each part from rest to rest
            self._run_path(part, fingers)
        self.return_time = float(w.data.time) - t0

    def _folded(self, q: np.ndarray, arms: Sequence[int]) -> np.ndarray:
        """Joint angles ``q`` (2, 6) with the arms ``arms`` folded: every joint but the base at home."""
        out = q.copy()
        for a in arms:
            out[a, 1:] = self.world.home_q[a, 1:]
        return out

    def _way_home(self, order: tuple[int, ...], fold: bool = False) -> list[np.ndarray]:
        """The moves (joint targets (K, 2, 6) each) that take the arms of ``order`` home one
        after the other: each up first if its gripper is low (``_straight_home`` aside), then
        a joint move (with ``fold``: folded first, then its base turned home)."""
        w = self.world
        q = self.q_cmd.copy()
        parts = []
        for a in order:
            home = q.copy()
            home[a] = w.home_q[a]
            low = w.tcp_of(a, q[a])[2] < w.scene.belt_top + self.cfg.return_safe_height
            raised = self._raised(a, q) if low and not self._straight_home(q, home, fold) else None
            if raised is not None:  # else straight to the joint move
                parts.append(raised)
                q = raised[-1].copy()
            if fold:
                folded = self._folded(q, (a,))
                parts.append(joint_move(q, folded, self.cfg))
                q = folded
            home = q.copy()
            home[a] = w.home_q[a]
            parts.append(joint_move(q, home, self.cfg))
            q = home
        return parts

    def _straight_home(self, q: np.ndarray, home: np.ndarray, fold: bool) -> bool:
        """Whether a low gripper may go home by the joint move alone, not raised first: only
        from over a bin it has dropped into (elsewhere the rule of the raise stands), and
        only where that move's sweep touches nothing."""
        return self.over_bin and not fold and self._swept_clear(joint_move(q, home, self.cfg))

    def _way_home_together(self, fold: bool = False) -> list[np.ndarray]:
        """Both arms home at once: each gripper that is low up first (both together), then one
        joint move of both (the moves ``_way_home`` makes one arm after the other; with
        ``fold``: both folded first)."""
        w = self.world
        q = self.q_cmd.copy()
        parts = []
        low = [w.tcp_of(a, q[a])[2] < w.scene.belt_top + self.cfg.return_safe_height for a in range(N_AGENTS)]
        straight = any(low) and self._straight_home(q, w.home_q.copy(), fold)
        raised = [self._raised(a, q) if low[a] and not straight else None for a in range(N_AGENTS)]
        if any(r is not None for r in raised):
            path = q[None].repeat(self.cfg.return_steps, 0)
            for a, r in enumerate(raised):
                if r is not None:
                    path[:, a] = r[:, a]
            parts.append(path)
            q = path[-1].copy()
        if fold:
            folded = self._folded(q, range(N_AGENTS))
            parts.append(joint_move(q, folded, self.cfg))
            q = folded
        parts.append(joint_move(q, w.home_q.copy(), self.cfg))
        return parts

    def _swept_clear(self, path: np.ndarray) -> bool:
        """Both arms along ``path`` (K, 2, 6), fingers open, swept as the planner sweeps a plan
        without the object (``plan_is_clear``): the fence's margin kept between them, and
        neither touching the belt, the platform, the table, the coal or any object."""
        k = len(path)
        sweep = Plan(q=path, fingers=np.repeat(self.finger_cmd[None], k, 0), phase=np.zeros(k, int),
                     tcp=np.zeros((k, N_AGENTS, 3)), attached_from=0, attached_until=0, duration=np.zeros(k))
        return plan_is_clear(self.world, sweep, attach=False, fence_margin=self.seq.fence_margin)

    def _raised(self, a: int, q: np.ndarray) -> np.ndarray | None:
        """Arm ``a``'s TCP straight up ``cfg.return_raise`` from joint angles ``q`` (2, 6), as
        joint targets (K, 2, 6); None if that path is out of reach."""
        w, steps = self.world, self.cfg.return_steps
        p = w.tcp_of(a, q[a])
        path = q[None].repeat(steps, 0)
        try:
            path[:, a] = ik_path(lerp(p, p + np.array([0.0, 0.0, self.cfg.return_raise]), steps), w.bases[a], q[a])
        except Unreachable:
            return None
        return path

    def _keeps_margin(self, path: np.ndarray) -> bool:
        """Every waypoint of ``path`` keeps the arms the fence's margin apart (the other arm
        where it is commanded now), or, for a move that may part them (``parts_arms``), at
        least no nearer than the waypoint before while inside it: what the fence will let pass."""
        margin = self.seq.fence_margin
        before = self.world.arm_distance(self.cell.joints_of(ALL_ARMS), margin) if self.parts_arms else 0.0
        for q in path:
            q = q.copy()
            q[self.others] = self.cell.joints_of(self.others)
            dist = self.world.arm_distance(q, margin)
            if dist < margin and not (self.parts_arms and dist > before + PARTING):
                return False
            before = dist
        return True

    def _run_path(self, path: np.ndarray, fingers: np.ndarray) -> None:
        """Joint targets (K, 2, 6) for this pick's arms, timed by the scripted segments' law."""
        self._brake()
        w = self.world
        seconds = step_durations(path, np.repeat(fingers[None], len(path), 0), self.q_cmd, fingers, self.seq)
        for q_k, dt_k in zip(path, seconds):
            q_k = q_k.copy()
            q_k[self.others] = self.cell.joints_of(self.others)
            self.fence(q_k)
            move = Setpoints(self.q_cmd, q_k, w.env, self.seq, w.model.opt.timestep, w.belt_speed, False, float(dt_k))
            self.q_cmd = q_k
            self._move(move)


class Homing(CellPick):
    """An arm (or both) that could not get home after a pick, sent home again: the way home of
    ``CellPick`` alone, from where the arm stopped, under the same fence. The cell tries it
    when the other arm is idle (or stuck too, then both go together); if the fence stops it
    again the arm stays out of service until the next try."""

    parts_arms = True  # two arms stuck close together go home by moves that part them

    def __init__(self, cell: PickHost, world: CellWorld, arms: tuple[int, ...], seq: SequenceConfig) -> None:
        super().__init__(cell, world, -1, arms, float(world.data.time), None, seq, np.random.default_rng(0))

    def _episode(self) -> None:
        """No pick: straight to the way home."""


class Return(Homing):
    """An arm left over its bin after a drop with no job to start from there, sent home (the
    reach's start) to wait: the way home of ``CellPick`` from over a bin."""

    parts_arms = False

    def __init__(self, cell: PickHost, world: CellWorld, arms: tuple[int, ...], seq: SequenceConfig) -> None:
        super().__init__(cell, world, arms, seq)
        self.over_bin = True
