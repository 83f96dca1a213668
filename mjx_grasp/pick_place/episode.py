"""One episode in the pick-and-place world: the reach (``reach_phase``), then the plan, under the fence.

While running, a safety check (the paper's "virtual fence") stops the arms before a command
that leaves the joint limits or brings the two arms' links within ``fence_margin``. The joint
controller ramps each set-point with velocity feed-forward and integral action (``servo``,
docs/pick_place_physics.md). What the episode ends as is judged by ``outcome``; on a running belt
the object starts upstream and the plan follows it (``belt``).

``Episode`` is also the conveyor cell's pick (``cell.pick.CellPick``): its hooks (``control``,
``_move``, ``fence``, ``_on_object``, ``_reanchor``, ``_grasp_as_settled``, ``_first_plan``,
``_carry_plan``, ``judge_placement``, ``run``) are always called through ``self`` so that a
subclass's override takes effect.
"""

from __future__ import annotations

import dataclasses

import mujoco
import numpy as np

from mjx_grasp import objects
from mjx_grasp.config import EnvConfig, SceneConfig, SequenceConfig
from mjx_grasp.observation import N_AGENTS
from mjx_grasp.pick_place.belt import BeltStart, belt_start, grasp_as_settled, track
from mjx_grasp.pick_place.landing import carry_options
from mjx_grasp.pick_place.outcome import OUTCOMES, EpisodeLog, EpisodeResult, object_in_grip, placement_outcome
from mjx_grasp.pick_place.plan import make_carry_plan, make_plan, release_fingers
from mjx_grasp.pick_place.reach_phase import ReachPhase
from mjx_grasp.pick_place.sampling import NoFeasibleTask, sample_pick_place_task
from mjx_grasp.pick_place.script import PHASES, Plan
from mjx_grasp.pick_place.servo import FenceStop, Setpoints, check_joint_limits, integrate, servo_command
from mjx_grasp.pick_place.sweep import plan_is_clear
from mjx_grasp.pick_place.task import shift_task
from mjx_grasp.pick_place.world import FINGERS_OPEN, PickPlaceWorld

# what the cell and the tests import from here, besides the episode itself
__all__ = ["OUTCOMES", "BeltStart", "Episode", "EpisodeLog", "EpisodeResult", "belt_start", "run_episode"]

REACHES = ("policy", "oracle", "ik")  # what drives the reach: the trained actors, the ceiling's controller, a scripted move


class Episode(ReachPhase):
    """Runs one task in the pick-and-place world: the policy's reach, then the plan, under the fence."""

    def __init__(self, world: PickPlaceWorld, policy, seq: SequenceConfig = SequenceConfig(),
                 noise: float = 0.0, rng: np.random.Generator | None = None, frame_callback=None,
                 obs_noise: float = 0.0, delay: bool = False, meet: np.ndarray | None = None) -> None:
        """``noise``: sigma on the policy's normalised actions; ``obs_noise``: m, sigma of the
        camera's error on each observed pre-grasp point; ``delay``: actions one step late;
        ``meet`` (2, 3): on a moving belt, the intercept: where the arms wait for the object's
        pre-grasp points (None: they track the points from the start)."""
        self.world, self.policy, self.seq, self.meet = world, policy, seq, meet
        self.meet_wait = 0.0
        self.met_again = 0  # with an intercept: how often the meeting points moved on (``_meet_again``)
        self.reach_end = ""  # with an intercept: "held" (then waited), "arrived" (on the points) or "tracked"
        self.carry_search = 0.0  # s the gripping arms rode the belt looking for a clear carry
        self.noise, self.obs_noise, self.delay = noise, obs_noise, delay
        self.rng = rng if rng is not None else np.random.default_rng(0)
        self.frame_callback = frame_callback
        self.log = EpisodeLog()
        self.collisions: list[str] = []
        self.q_cmd = world.home_q.copy()
        self.max_slip = 0.0  # how far the object moved in the gripper while carried
        self.integral = np.zeros_like(self.q_cmd)
        self.sim_time = 0.0
        self.phase_time: dict[str, float] = {}
        self.finger_cmd = np.full(N_AGENTS, FINGERS_OPEN)
        self.object_pos0 = world.data.xpos[world.object_body].copy()  # where the task's points were given
        self.object_rot0 = world.data.xmat[world.object_body].reshape(3, 3).copy()
        self.missed = False

    # -- one control step -----------------------------------------------------------------
    def fence(self, q_cmd: np.ndarray) -> None:
        """The safety check before a command: inside the joint limits, the arms' links apart by the fence's margin."""
        check_joint_limits(q_cmd, range(N_AGENTS))
        dist = self.world.arm_distance(q_cmd, self.seq.fence_margin)
        if dist < self.seq.fence_margin:
            raise FenceStop(f"arms would come within {dist * 1000:.0f} mm of each other")

    def control(self, q_cmd: np.ndarray, fingers: np.ndarray, phase: str, duration: float | None = None,
                settle: bool | None = None, ride: np.ndarray | None = None) -> None:
        """Check the command, move to it, log the result.

        In the reach the set-point follows the CR5's point-to-point move (``reach.step_time``'s
        profile) and the move then blocks until the joints settle (the policy's step
        semantics); a scripted step is ramped linearly over its planned ``duration`` (the
        plan's time law) and the next follows without stopping, so a held object is carried
        smoothly. ``ride`` (2,) flags the arms the controller's conveyor tracking moves with a
        running belt (``reach.track_belt``) all through the step, settling included."""
        self.fence(q_cmd)
        w, d = self.world, self.world.data
        q_from = self.q_cmd
        self.q_cmd = q_cmd.copy()
        self.finger_cmd = np.asarray(fingers, float).copy()
        settle = phase == "reach" if settle is None else settle
        move = self._setpoints_for(q_from, q_cmd, phase, settle, duration, ride)
        t_start = d.time
        goal = self._move(move)
        if ride is not None:
            self.q_cmd = goal.copy()  # where the tracking has taken the command
        self.sim_time = d.time
        self.phase_time[phase] = self.phase_time.get(phase, 0.0) + d.time - t_start
        # the joint controller's integral action (``servo.integrate``): the set-point drifts to
        # cancel steady errors under load
        if move.integrates:
            err = self.q_cmd - d.qpos[w.index.arm_qpos]
            self.integral = integrate(self.integral, err, d.time - t_start, self.seq)
        # fingers may touch the object from the descent on (straddling it, holding it, letting go)
        hits = w.arm_collisions(d, fingers_on_object=PHASES.index(phase) >= PHASES.index("descend"))
        if hits:
            self.collisions.extend(f"{phase}: {h}" for h in hits)
        self.log.record(phase, w)
        if self.frame_callback is not None:
            self.frame_callback(w.model, d)

    def _setpoints_for(self, q_from: np.ndarray, q_cmd: np.ndarray, phase: str, settle: bool, duration: float | None,
                       ride: np.ndarray | None) -> Setpoints:
        """The servo set-points of a control step (``control``'s rules; the conveyor cell streams its reach's)."""
        w = self.world
        return Setpoints(q_from, q_cmd, w.env, self.seq, w.model.opt.timestep, w.belt_speed, settle, duration, ride)

    def _move(self, move: Setpoints) -> np.ndarray:
        """Run the physics through one commanded move (both arms); returns its final goal."""
        w, d = self.world, self.world.data
        d.ctrl[w.index.finger_act[:, 0]] = self.finger_cmd
        d.ctrl[w.index.finger_act[:, 1]] = self.finger_cmd
        arm_qpos, arm_act = w.index.arm_qpos.ravel(), w.index.arm_act.ravel()
        for n in range(1, move.substeps + 1):
            point, feed = move.at(n)
            # velocity feed-forward: a position servo with damping kv lags a ramp by kv/kp * velocity
            d.ctrl[arm_act] = servo_command(point, feed, self.integral, w.servo_lead).ravel()
            mujoco.mj_step(w.model, d)
            if move.settled(n, d.qpos[arm_qpos]):
                break
        return move.goal

    # -- the plans ------------------------------------------------------------------------
    def _first_plan(self) -> Plan | None:
        """The scripted sequence from the reached pose. On a moving belt its carry is planned
        again at the grip (the sampler checked one there: ``sampling.pickable_downstream``), so
        where none exists from here, upstream of the grip, the approach alone will do."""
        w = self.world
        plan = make_plan(w, self.q_cmd.copy(), self.seq, turn=w.task.transfer_turn)
        if plan is None and w.belt_speed > 0:
            plan = make_plan(w, self.q_cmd.copy(), self.seq, carry=False)
        return plan

    def _carry_plan(self) -> Plan | None:
        """The first feasible, collision-free carry from the grip (``carry_options``: landings,
        the transfer's ways round, lift heights)."""
        w = self.world
        grasp = w.tcp_points(self.q_cmd)
        for lift, offset, turn in carry_options(w, grasp, self.seq):
            plan = make_carry_plan(w, self.q_cmd.copy(), self.seq, offset, turn=turn, lift=lift)
            if plan is not None and plan_is_clear(w, plan, attached_pose=w.data, fence_margin=self.seq.fence_margin,
                                                  placement_margin=self.seq.placement_plan_margin):
                return plan
        return None

    def _ride_to_a_carry(self, q_grip: np.ndarray, fingers: np.ndarray, t_plan: float) -> Plan | None:
        """The carry from the grip on a moving belt (``_carry_plan``); while there is none, the
        gripping arms ride on with the belt, holding the object, and look again every
        ``seq.ride_step`` for up to ``seq.carry_search_time`` (a carry that sweeps an arm at one
        place along the belt may clear it a few cm on). ``q_grip``: the plan's grip pose, tracked
        from ``t_plan`` as the approach was. None if none was found in time."""
        w, step = self.world, self.seq.ride_step
        deadline = w.data.time + self.seq.carry_search_time
        while True:
            carry = self._carry_plan()
            if carry is not None or w.data.time + step > deadline + 1e-9:
                return carry
            shift = np.array([0.0, w.belt_speed * (w.data.time + step - t_plan), 0.0])
            try:
                q = track(w, q_grip, shift)
            except FenceStop:  # the belt would carry the grip out of reach: no carry from here on
                return None
            self.control(q, fingers, "grip", step)
            if self.collisions or not w.holding(w.data, w.task.arms):
                return None
            self.carry_search += step

    # -- the object on a running belt -----------------------------------------------------
    def _on_object(self, points: np.ndarray) -> np.ndarray:
        """``points`` (2, 3) given at the object's pose at the start, where they are now."""
        w, d = self.world, self.world.data
        rot = d.xmat[w.object_body].reshape(3, 3) @ self.object_rot0.T
        return objects.posed(points - self.object_pos0, rot, d.xpos[w.object_body])

    def _reanchor(self) -> None:
        """The task's grasp and pre-grasp points moved to where the object is now, and the
        object's pose now the reference of ``_on_object``."""
        w, task = self.world, self.world.task
        task.pregrasp, task.grasp = self._on_object(task.pregrasp), self._on_object(task.grasp)
        self.object_pos0 = w.data.xpos[w.object_body].copy()
        self.object_rot0 = w.data.xmat[w.object_body].reshape(3, 3).copy()

    def _grasp_as_settled(self) -> None:
        """The grasp planned again for the object as it lies now (``belt.grasp_as_settled``)."""
        grasp_as_settled(self.world, self.seq)

    # -- the whole episode ----------------------------------------------------------------
    def run(self, reach: str = "policy", plan_hook=None) -> EpisodeResult:
        """The whole episode. ``reach``: "policy" (the trained actors), "oracle" (the ceiling's
        controller through the same reach step) or "ik" (a scripted move, diagnostic).
        ``plan_hook(plan) -> plan`` may edit the scripted plan (tests force failures with it)."""
        w, seq = self.world, self.seq
        task = w.task
        kind = task.target.obj.kind
        grasp = task.mode.label

        def result(outcome: str, reach_steps: int, detail: str = "") -> EpisodeResult:
            return EpisodeResult(kind=kind, grasp=grasp, outcome=outcome, reach_steps=reach_steps,
                                 total_steps=len(self.log.phase), detail=detail, redraws=task.redraws,
                                 max_slip=self.max_slip, sim_time=self.sim_time, phase_time=dict(self.phase_time),
                                 meet_wait=self.meet_wait, reach_end=self.reach_end,
                                 carry_search=self.carry_search, log=self.log)

        try:
            reached, reach_steps = self.reach_by_ik() if reach == "ik" else self.reach(oracle=reach == "oracle")
        except FenceStop as e:
            return result("fence", len(self.log.phase), f"reach: {e}")
        if self.missed:
            return result("missed", reach_steps, "the belt carried a target out of its arm's reach")
        if not reached:
            return result("reach_timeout", reach_steps)
        if self.collisions:
            return result("collision", reach_steps, self.collisions[0])
        moving = w.belt_speed > 0
        if moving:  # plan the approach to where the object is now; it follows the belt from here
            self._reanchor()
            self._grasp_as_settled()
        t_plan = w.data.time
        try:
            plan = self._first_plan()
        except FenceStop as e:
            return result("fence", reach_steps, f"plan: {e}")
        if plan is None:
            return result("fence", reach_steps, "no joint-limit-safe plan from the reached pose")
        if plan_hook is not None:
            plan = plan_hook(plan)
        obj_in_grip = None
        lost = 0.0  # s the fingers have not held the carried object
        gripped = 0.0  # s both fingers have held it in the grip
        k = 0
        following = moving  # the approach and the grip follow the belt until the carry is planned
        touched = None  # how far above its planned low point the object touched down (place)
        opening = False  # the release has started
        try:
            while k < len(plan.q):
                phase = PHASES[plan.phase[k]]
                if phase == "release" and not opening:  # open from where the fingers stand on the object
                    opening = True
                    standing = w.data.qpos[w.index.finger_qpos[list(task.arms)]].mean(axis=1)
                    plan = dataclasses.replace(plan, fingers=release_fingers(plan, k, task.arms, standing, seq))
                if task.dual:  # two arms on one rigid rod: compliant servos, so they do not fight
                    carrying = PHASES.index("grip") <= plan.phase[k] <= PHASES.index("release")
                    w.set_servo_stiffness(seq.shared_carry_stiffness if carrying else 1.0)
                q_k = plan.q[k]
                if following:  # where the belt will have taken the object by the end of this step
                    q_k = track(w, q_k, np.array([0.0, w.belt_speed * (w.data.time + plan.duration[k] - t_plan), 0.0]))
                elif touched is not None:
                    q_k = track(w, q_k, touched)
                self.control(q_k, plan.fingers[k], phase, plan.duration[k])
                d = w.data
                if self.collisions:  # the first thing that went wrong is the one reported
                    return result("collision", reach_steps, self.collisions[0])
                if phase == "grip":
                    gripped = gripped + plan.duration[k] if w.holding(d, task.arms) else 0.0
                    if gripped >= seq.grip_settle_time:
                        k = plan.attached_from  # the fingers hold: go on to the lift
                        if following:  # lift off the belt from where the object was gripped
                            carry = self._ride_to_a_carry(plan.q[k - 1], plan.fingers[k - 1], t_plan)
                            if self.collisions:
                                return result("collision", reach_steps, self.collisions[0])
                            if carry is None and not w.holding(w.data, task.arms):
                                return result("grip_failed", reach_steps, "the fingers lost the object riding the belt")
                            if carry is None:
                                return result("fence", reach_steps, "no safe, clear carry from the grasp on the belt")
                            plan, k, following = carry, 0, False
                        obj_in_grip = object_in_grip(w, d)
                        continue
                    if k + 1 == plan.attached_from:
                        return result("grip_failed", reach_steps, f"fingers did not hold within {seq.grip_timeout} s")
                elif plan.attached_from <= k < plan.attached_until and phase != "release":
                    slip = float(np.linalg.norm(object_in_grip(w, d) - obj_in_grip))
                    lost = 0.0 if w.holding(d, task.arms) else lost + plan.duration[k]
                    self.max_slip = max(self.max_slip, slip)
                    if lost >= seq.lost_contact_time:
                        return result("dropped", reach_steps, f"{phase}: the fingers lost the object")
                    if slip > seq.drop_distance:
                        return result("dropped", reach_steps, f"{phase}: object moved {slip * 1000:.0f} mm in the gripper")
                    if phase == "place" and touched is None and w.placed(d):
                        # a guarded move: the object is down (it may have slipped lower in the grip
                        # than planned), so the release starts here, the rest raised to match
                        release = int(np.flatnonzero(plan.phase == PHASES.index("release"))[0])
                        lead = task.arms[0]
                        touched = np.array([0.0, 0.0, w.tcp_of(lead, self.q_cmd[lead])[2] - plan.tcp[release - 1, lead, 2]])
                        k = release
                        continue
                k += 1
        except FenceStop as e:
            return result("fence", reach_steps, f"{PHASES[plan.phase[k]]}: {e}")
        outcome, detail = self.judge_placement()
        return result(outcome, reach_steps, detail)

    def judge_placement(self, obj=None) -> tuple[str, str]:
        """Inside the placement area's rim, resting on its table, and still (the hull of
        ``obj``, by default the task's object): ``outcome.placement_outcome``."""
        return placement_outcome(self.world, self.seq, obj)


def run_episode(policy, kind: str, rng: np.random.Generator,
                seq: SequenceConfig = SequenceConfig(),
                scene: SceneConfig = SceneConfig(), env: EnvConfig = EnvConfig(),
                noise: float = 0.0, frame_callback=None, reach: str = "policy", obs_noise: float = 0.0,
                delay: bool = False, belt_speed: float = 0.0) -> EpisodeResult:
    """Draw a task of ``kind``, build its world and run the whole sequence. On a moving belt
    (``belt_speed`` m/s) the object starts upstream of the drawn (planned and swept) pose
    (``belt_start``), so it is gripped about at that pose; where its arms' window keeps it from
    starting that far up, the draw must have its pick where the belt will have carried it by
    then (``sampling.pickable_downstream``; else it is redrawn, and "no_window" if no draw has one)."""
    if reach not in REACHES:
        raise ValueError(f"reach must be one of {REACHES}, got {reach!r}")
    drift = (lambda task: belt_start(task, belt_speed, scene, env, seq).drift) if belt_speed > 0 else None
    try:
        task, _ = sample_pick_place_task(rng, kind, scene, env, seq, drift)
    except NoFeasibleTask as e:
        if drift is None:
            raise
        # the belt takes every pose drawn past its arms before the pick: a failure of the cell, not an error
        return EpisodeResult(kind=kind, grasp=e.mode.label if e.mode is not None else "",
                             outcome="no_window", reach_steps=0, total_steps=0, detail=str(e), redraws=seq.plan_tries)
    meet = None
    if belt_speed > 0:
        start = belt_start(task, belt_speed, scene, env, seq)
        if start.meet is not None:
            meet = task.pregrasp - np.array([0.0, start.meet, 0.0])
        shift_task(task, np.array([0.0, -start.shift, 0.0]))
    world = PickPlaceWorld(task, scene, env, belt_speed)
    return Episode(world, policy, seq, noise, rng, frame_callback, obs_noise, delay, meet).run(reach)
