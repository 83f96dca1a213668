"""One episode in the replay world: the policy's reach, then the plan, under the fence.

While running, a safety check (the paper's "virtual fence") stops the arms before a command
that leaves the joint limits or brings the two arms' links within ``fence_margin``. The joint
controller ramps each set-point with velocity feed-forward and integral action
(docs/replay_physics.md).

Success: the object ends at rest inside the placement area, was never dropped, and no arm
touched the other arm, the belt, the platform, the placement table or a coal lump.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field

import mujoco
import numpy as np

from mjx_grasp import kinematics, reach_tasks
from mjx_grasp import reach as reach_core
from mjx_grasp import reward as reward_lib
from mjx_grasp.config import EnvConfig, SceneConfig, SequenceConfig
from mjx_grasp.observation import ACT_SIZE, N_AGENTS
from mjx_grasp.pick_place.plan import (
    PHASES,
    NoFeasibleTask,
    Plan,
    carry_options,
    grasp_wrist3_options,
    lerp,
    make_carry_plan,
    make_plan,
    plan_is_clear,
    release_fingers,
    sample_pick_place_task,
)
from mjx_grasp.pick_place.servo import FenceStop, Setpoints, check_joint_limits, integrate, servo_command
from mjx_grasp.pick_place.task import PickPlaceTask, grasp_task, shift_task
from mjx_grasp.pick_place.world import FINGERS_OPEN, PickPlaceWorld, site_pose

OUTCOMES = ("success", "reach_timeout", "missed", "grip_failed", "dropped", "collision", "fence", "missed_placement",
            "not_at_rest", "no_window")
IK_TRACK_STEP = 0.04  # s: a step of the IK reach's tracking on a moving belt (not blocking)
REACHES = ("policy", "oracle", "ik")  # what drives the reach: the trained actors, the ceiling's controller, a scripted move
MEET_WAIT_STEP = 0.1  # s: the longest held step while the arms wait at the intercept
RIDE_STEP = 0.2  # s: a gripping arm rides the belt this long between looks for a clear carry


@dataclass
class EpisodeLog:
    """Per control step: phase, simulated time at its end (s), measured joint angles (2, 6), TCP
    positions (2, 3), and the object's centre; what the plots and the tests read."""

    phase: list[int] = field(default_factory=list)
    time: list[float] = field(default_factory=list)
    q: list[np.ndarray] = field(default_factory=list)
    tcp: list[np.ndarray] = field(default_factory=list)
    object_pos: list[np.ndarray] = field(default_factory=list)

    def arrays(self) -> dict[str, np.ndarray]:
        return {"phase": np.array(self.phase), "time": np.array(self.time), "q": np.array(self.q), "tcp": np.array(self.tcp),
                "object_pos": np.array(self.object_pos)}


@dataclass
class EpisodeResult:
    kind: str
    grasp: str  # single | dual
    outcome: str  # one of OUTCOMES
    reach_steps: int
    total_steps: int
    detail: str = ""
    redraws: int = 0
    max_slip: float = 0.0  # m the object moved in the gripper while carried
    sim_time: float = 0.0  # simulated seconds
    phase_time: dict[str, float] = field(default_factory=dict)  # simulated seconds per phase
    meet_wait: float = 0.0  # s the arms held at the intercept point for the object (part of the reach)
    reach_end: str = ""  # how an intercept ended (``Episode.reach_end``)
    carry_search: float = 0.0  # s the grip rode the belt before a clear carry was found (``Episode._ride_to_a_carry``)
    log: EpisodeLog | None = None

    @property
    def cycle_time(self) -> float | None:
        """Simulated seconds of one pick, from the start of the reach to the end of the release
        (None unless the release was reached)."""
        if "release" not in self.phase_time:
            return None
        return sum(self.phase_time.get(p, 0.0) for p in PHASES[: PHASES.index("release") + 1])

    @property
    def success(self) -> bool:
        return self.outcome == "success"

    def summary(self) -> dict:
        return {"kind": self.kind, "grasp": self.grasp, "outcome": self.outcome, "success": self.success,
                "reach_steps": self.reach_steps, "total_steps": self.total_steps, "detail": self.detail,
                "redraws": self.redraws, "max_slip_mm": round(1000 * self.max_slip, 1), "sim_time_s": round(self.sim_time, 2),
                "phase_time_s": {p: round(t, 3) for p, t in self.phase_time.items()},
                "meet_wait_s": round(self.meet_wait, 3), "reach_end": self.reach_end,
                "carry_search_s": round(self.carry_search, 3),
                "cycle_time_s": None if self.cycle_time is None else round(self.cycle_time, 2)}


class Episode:
    """Runs one task in the replay world: the policy's reach, then the plan, under the fence."""

    def __init__(self, world: PickPlaceWorld, policy, seq: SequenceConfig = SequenceConfig(),
                 noise: float = 0.0, rng: np.random.Generator | None = None, frame_callback=None,
                 obs_noise: float = 0.0, delay: bool = False, meet: np.ndarray | None = None) -> None:
        """``noise``: sigma on the policy's normalised actions; ``obs_noise``: m, sigma of the
        camera's error on each observed pre-grasp point; ``delay``: actions one step late;
        ``meet`` (2, 3): on a moving belt, the intercept: where the arms wait for the object's
        pre-grasp points (None: they track the points from the start)."""
        self.world, self.policy, self.seq, self.meet = world, policy, seq, meet
        self.meet_wait = 0.0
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
        move = Setpoints(q_from, q_cmd, self.world.env, self.seq, w.model.opt.timestep, w.belt_speed, settle,
                         duration, ride)
        t_start = d.time
        goal = self._move(move)
        if ride is not None:
            self.q_cmd = goal.copy()  # where the tracking has taken the command
        self.sim_time = d.time
        self.phase_time[phase] = self.phase_time.get(phase, 0.0) + d.time - t_start
        # integral action of the joint controller: the set-point drifts to cancel steady errors
        # under load (a held object's weight, two arms sharing a rod), as an industrial
        # controller's payload compensation does
        err = self.q_cmd - d.qpos[w.index.arm_qpos]
        # a rate per second, so short scripted steps integrate no faster; at most half the
        # error per step keeps the discrete update from overshooting after a long settle
        self.integral = integrate(self.integral, err, d.time - t_start, self.seq)
        # fingers may touch the object from the descent on (straddling it, holding it, letting go)
        hits = w.arm_collisions(d, fingers_on_object=PHASES.index(phase) >= PHASES.index("descend"))
        if hits:
            self.collisions.extend(f"{phase}: {h}" for h in hits)
        self.log.phase.append(PHASES.index(phase))
        self.log.time.append(float(d.time))
        self.log.q.append(d.qpos[w.index.arm_qpos].copy())
        self.log.tcp.append(d.site_xpos[w.index.tcp_site].copy())
        self.log.object_pos.append(d.xpos[w.object_body].copy())
        if self.frame_callback is not None:
            self.frame_callback(w.model, d)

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

    # -- the reach ------------------------------------------------------------------------
    def reach(self, oracle: bool = False) -> tuple[bool, int]:
        """The policy drives the arms to the pre-grasp points under the reaching step's rules
        (``mjx_grasp.reach``, as in training); True once every targeted agent is done. With
        ``oracle`` the ceiling's controller (``reach.oracle_action``: the IK solution of the
        true points) acts instead of the policy, at its step size, under the same noise.

        The servos carry out each joint command (``control``); contacts are judged by the
        replay itself (any arm contact ends the episode), so the reach's reward is not used.

        Wrist 3 is the controller's, not the policy's: with the tool down and the TCP on its
        axis, no observation, distance or target of the reach depends on it, and the policy's
        commands to it would only spin the gripper and lengthen every step. The controller turns
        it toward the grasp yaw instead, within each step's time, so the align move that follows
        is short (docs/replay_physics.md, "Cycle time").

        On a moving belt with an intercept (``meet``) the targets are the meeting points, still,
        and the policy sees a stopped belt; arms that hold them wait there for the object, and
        if it arrives first the targets become its moving points, tracked, from then on."""
        w, d, env = self.world, self.world.data, self.world.env
        has_target = np.zeros(N_AGENTS, bool)
        has_target[list(w.task.arms)] = True
        tcp = d.site_xpos[w.index.tcp_site].copy()
        meeting = self.meet is not None and w.belt_speed > 0  # until the object reaches the meeting points
        # the idle arm's target is its own TCP: it is done from the start
        targets = np.where(has_target[:, None], self._meeting_points() if meeting else w.task.pregrasp, tcp)
        goal = reach_tasks.Task(targets=targets, has_target=has_target, mode=np.int32(w.task.mode), coal_pos=np.zeros((0, 3)),
                          coal_quat=np.zeros((0, 4)), coal_lo=np.zeros((0, 3)), coal_hi=np.zeros((0, 3)),
                          valid=np.array(True))  # the coal lies in the replay world
        levels = reach_core.Levels(action_noise=self.noise, target_noise=self.obs_noise,
                                   target_offset=np.zeros((N_AGENTS, 3)), delayed=np.array(self.delay))
        belt = np.array([0.0, w.belt_speed, 0.0], np.float32)
        state = reach_core.initial_state(self.q_cmd.copy(), d.xanchor[w.index.arm_joint_ids].copy(), tcp, goal,
                                         self.policy.step_size, levels, self._target_draw(),
                                         None, reward_lib.term_names(env.reward), np,
                                         belt=belt * (not meeting), cfg=env)
        no_contact = np.zeros(N_AGENTS, bool)
        options = grasp_wrist3_options(w, self.q_cmd)
        wrist_goal = self.q_cmd[:, kinematics.WRIST3].copy()
        for a, angles in (options or {}).items():
            wrist_goal[a] = angles[0]
        tracking = w.belt_speed > 0 and env.belt_tracking  # the controller's conveyor tracking
        for k in range(env.episode_length):
            active = ~state.done
            actions = np.zeros((N_AGENTS, ACT_SIZE), np.float32)
            noise = np.zeros((N_AGENTS, ACT_SIZE)) if self.noise > 0 else None
            commanded = state.replace(q=self.q_cmd)  # the controller's command, where the servos head
            best = reach_core.oracle_action(commanded, w.bases, env, np) if oracle else None
            for a in np.flatnonzero(active):  # done agents hold still: their actions are not asked for
                actions[a] = best[a] if oracle else self.policy.act(a, state.obs[a])
                if noise is not None:
                    noise[a] = self.rng.normal(0.0, self.noise, ACT_SIZE)
            q, pending = reach_core.disturbed_command(commanded, actions, noise, env, np)
            q[:, kinematics.WRIST3] = self._turn_wrist(q, wrist_goal)
            self.control(q, self.finger_cmd, "reach", ride=has_target if tracking and not meeting else None)
            out_of_area = None
            if meeting and self._arrived():  # the object is here before the arms hold
                meeting = False
                now = self._on_object(w.task.pregrasp)
                gap = np.linalg.norm(d.site_xpos[w.index.tcp_site] - now, axis=-1)[list(w.task.arms)]
                if np.all(gap < env.reward.done_radius):  # the arms are on its points: the approach starts
                    self.reach_end = "arrived"
                    return True, k + 1
                self.reach_end = "tracked"  # else the arms track its moving points from now on
                state = state.replace(belt=belt)
            if w.belt_speed > 0:  # the targets are where the belt took the object (or will take it)
                points = self._meeting_points() if meeting else self._on_object(w.task.pregrasp)
                targets = np.where(has_target[:, None], points, tcp)
                state = state.replace(task=state.task.replace(targets=targets))
                out_of_area, entered = reach_core.area_exit(state.entered, targets, w.scene, np)
                state = state.replace(entered=entered)
            state = reach_core.advance(state.replace(pending=pending), q, d.xanchor[w.index.arm_joint_ids].copy(),
                                       d.site_xpos[w.index.tcp_site].copy(), no_contact, self._target_draw(), env,
                                       np, out_of_area)
            if state.terminated:  # every targeted arm holds, or one missed its target
                self.missed = bool(np.any(state.failed))
                if meeting and not self.missed:
                    self.reach_end = "held"
                    self._wait_for_object()
                return not self.missed, k + 1
        return False, env.episode_length

    def _meeting_points(self) -> np.ndarray:
        """The object's pre-grasp points as they are now, carried along the belt to the meeting
        line (``meet``'s y): a still target once the object has settled on the belt (a lump
        may tip from its drawn rest pose in its first second there)."""
        lead = self.world.task.arms[0]
        now = self._on_object(self.world.task.pregrasp)
        return now + np.array([0.0, self.meet[lead, 1] - now[lead, 1], 0.0])

    def _arrived(self) -> bool:
        """The object's pre-grasp points have reached the meeting points (along the belt)."""
        lead = self.world.task.arms[0]
        return bool(self._on_object(self.world.task.pregrasp)[lead, 1] >= self.meet[lead, 1])

    def _wait_for_object(self) -> None:
        """Hold the reached pose until the belt brings the object's pre-grasp points to the
        meeting points, in steps of at most ``MEET_WAIT_STEP`` (contacts are judged each step)."""
        w, lead = self.world, self.world.task.arms[0]
        left = (self.meet[lead, 1] - self._on_object(w.task.pregrasp)[lead, 1]) / w.belt_speed
        if left <= 0.0:
            return
        n = int(np.ceil(left / MEET_WAIT_STEP))
        for _ in range(n):
            self.control(self.q_cmd.copy(), self.finger_cmd, "reach", left / n, settle=False)
        self.meet_wait += left

    def _first_plan(self) -> Plan | None:
        """The scripted sequence from the reached pose. On a moving belt its carry is planned
        again at the grip (the sampler checked one there: ``plan.pickable_downstream``), so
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
        grasp = np.array([w.tcp_of(a, self.q_cmd[a]) for a in range(N_AGENTS)])
        for lift, offset, turn in carry_options(w, grasp, self.seq):
            plan = make_carry_plan(w, self.q_cmd.copy(), self.seq, offset, turn=turn, lift=lift)
            if plan is not None and plan_is_clear(w, plan, attached_pose=w.data, fence_margin=self.seq.fence_margin):
                return plan
        return None

    def _ride_to_a_carry(self, q_grip: np.ndarray, fingers: np.ndarray, t_plan: float) -> Plan | None:
        """The carry from the grip on a moving belt (``_carry_plan``); while there is none, the
        gripping arms ride on with the belt, holding the object, and look again every
        ``RIDE_STEP`` for up to ``seq.carry_search_time`` (a carry that sweeps an arm at one place
        along the belt may clear it a few cm on). ``q_grip``: the plan's grip pose, tracked
        from ``t_plan`` as the approach was. None if none was found in time."""
        w = self.world
        deadline = w.data.time + self.seq.carry_search_time
        while True:
            carry = self._carry_plan()
            if carry is not None or w.data.time + RIDE_STEP > deadline + 1e-9:
                return carry
            shift = np.array([0.0, w.belt_speed * (w.data.time + RIDE_STEP - t_plan), 0.0])
            try:
                q = self._track(q_grip, shift)
            except FenceStop:  # the belt would carry the grip out of reach: no carry from here on
                return None
            self.control(q, fingers, "grip", RIDE_STEP)
            if self.collisions or not w.holding(w.data, w.task.arms):
                return None
            self.carry_search += RIDE_STEP

    def _turn_wrist(self, q: np.ndarray, goal: np.ndarray) -> np.ndarray:
        """Wrist 3's command for a reach step to ``q`` (2, 6): toward ``goal`` (2,), by no more
        than the step's largest other joint move or one shortest step at the speed limit, so
        turning it never lengthens a step."""
        move = np.abs(q[:, :kinematics.WRIST3] - self.q_cmd[:, :kinematics.WRIST3]).max()
        limit = max(move, kinematics.MAX_JOINT_SPEED * self.world.env.min_step_time)  # as reach.step_time
        return self.q_cmd[:, kinematics.WRIST3] + np.clip(goal - self.q_cmd[:, kinematics.WRIST3], -limit, limit)

    def _on_object(self, points: np.ndarray) -> np.ndarray:
        """``points`` (2, 3) given at the object's pose at the start, where they are now."""
        w, d = self.world, self.world.data
        rot = d.xmat[w.object_body].reshape(3, 3) @ self.object_rot0.T
        return (points - self.object_pos0) @ rot.T + d.xpos[w.object_body]

    def _reanchor(self) -> None:
        """The task's grasp and pre-grasp points moved to where the object is now, and the
        object's pose now the reference of ``_on_object``."""
        w, task = self.world, self.world.task
        task.pregrasp, task.grasp = self._on_object(task.pregrasp), self._on_object(task.grasp)
        self.object_pos0 = w.data.xpos[w.object_body].copy()
        self.object_rot0 = w.data.xmat[w.object_body].reshape(3, 3).copy()

    def _grasp_as_settled(self) -> None:
        """The grasp planned again for the object as it lies now (a lump may tip or turn from
        its drawn rest pose on a running belt: its top then stands higher, its width lies
        otherwise): the grasp and pre-grasp points and the fingers' yaw by the drawn task's
        rules (``task.grasp_task``; a rod keeps its grasp separation)."""
        w, task = self.world, self.world.task
        d = w.data
        rot = d.xmat[w.object_body].reshape(3, 3).copy()
        turn = rot @ task.target.rot.T  # from the drawn pose to now
        axis = turn @ np.array([np.cos(task.target.yaw), np.sin(task.target.yaw), 0.0])
        placed = dataclasses.replace(task.target, pos=d.xpos[w.object_body].copy(), rot=rot,
                                     yaw=float(np.arctan2(axis[1], axis[0])))
        sep = float(np.linalg.norm(np.diff(task.grasp[:, :2], axis=0))) if task.dual else None
        fresh = grasp_task(placed, task.arms, w.scene, w.env, self.seq, separation=sep, check_reach=False)
        if fresh is None:
            return
        task.target, task.grasp, task.pregrasp, task.finger_yaw = placed, fresh.grasp, fresh.pregrasp, fresh.finger_yaw

    def _track(self, q_plan: np.ndarray, shift: np.ndarray) -> np.ndarray:
        """The planned joint targets (2, 6) with the gripping TCPs moved by ``shift`` (3,) m, the
        fingers' world yaw kept: the approach follows the object on a moving belt, and what
        follows a placement that touched down early starts where it touched."""
        w = self.world
        q = q_plan.copy()
        for a in w.task.arms:
            p = w.tcp_of(a, q_plan[a]) + shift
            qa, ok = kinematics.tool_down_ik(p - w.bases[a])
            if not ok:
                raise FenceStop(f"arm{a + 1}: the belt carried the grasp point out of reach")
            qa = kinematics.unwrap_near(qa, q_plan[a], joints=(0, 3))
            qa[kinematics.WRIST3] = kinematics.wrist3_for_yaw(qa[0], kinematics.finger_yaw(q_plan[a]),
                                               near=q_plan[a][kinematics.WRIST3])
            q[a] = qa
        return q

    def _target_draw(self) -> np.ndarray:
        """Standard normals of the camera's error on the next observation (none drawn without it,
        so episodes without camera noise keep their random numbers)."""
        return self.rng.standard_normal((N_AGENTS, 3)) if self.obs_noise > 0 else np.zeros((N_AGENTS, 3))

    # -- the whole episode ----------------------------------------------------------------
    def reach_by_ik(self) -> tuple[bool, int]:
        """Diagnostic stand-in for the policy: joint-space moves straight to the IK solution of
        each pre-grasp point (separates the policy's failures from the script's)."""
        w = self.world
        steps = 40  # on a stopped belt: a straight joint move in this many steps
        moving = w.belt_speed > 0
        for i in range(w.env.episode_length):  # each step a share of the way left to where the point is now
            q_goal = self.q_cmd.copy()
            points = w.task.pregrasp
            if moving:  # streamed 40 ms moves that aim where the point will be at the step's end
                points = self._on_object(points) + np.array([0.0, w.belt_speed * IK_TRACK_STEP, 0.0])
            reachable = True
            for a in w.task.arms:
                q, ok = kinematics.tool_down_ik(points[a] - w.bases[a])
                if ok:  # else (still upstream, out of reach) the arm waits
                    q_goal[a] = kinematics.unwrap_near(q, self.q_cmd[a])
                reachable &= bool(ok)
            if not (reachable or moving):  # on a stopped belt it never comes into reach
                return False, 0
            self.control(lerp(self.q_cmd, q_goal, max(1, steps - i))[0], self.finger_cmd, "reach",
                         IK_TRACK_STEP if moving else None, settle=not moving)
            if i >= steps - 1 and reachable:
                if not moving:
                    return True, 0
                tcp, now = w.data.site_xpos[w.index.tcp_site], self._on_object(w.task.pregrasp)
                if all(np.linalg.norm(tcp[a] - now[a]) < 5e-3 for a in w.task.arms):
                    return True, 0
        return False, 0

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
                    q_k = self._track(q_k, np.array([0.0, w.belt_speed * (w.data.time + plan.duration[k] - t_plan), 0.0]))
                elif touched is not None:
                    q_k = self._track(q_k, touched)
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
                        lead = task.arms[0]
                        obj_in_grip = np.linalg.inv(site_pose(d, w.index.tcp_site[lead]))[:3] @ np.r_[d.xpos[w.object_body], 1]
                        continue
                    if k + 1 == plan.attached_from:
                        return result("grip_failed", reach_steps, f"fingers did not hold within {seq.grip_timeout} s")
                elif plan.attached_from <= k < plan.attached_until and phase != "release":
                    lead = task.arms[0]
                    now = np.linalg.inv(site_pose(d, w.index.tcp_site[lead]))[:3] @ np.r_[d.xpos[w.object_body], 1]
                    slip = float(np.linalg.norm(now - obj_in_grip))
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
        ``obj``, by default the task's object)."""
        w, d, scene = self.world, self.world.data, self.world.scene
        obj = obj if obj is not None else w.task.target.obj
        rot = d.xmat[w.object_body].reshape(3, 3)
        v = obj.mesh.vertices @ rot.T + d.xpos[w.object_body]
        if not w.inside_placement(d, margin=-1e-3, obj=obj):
            return "missed_placement", f"object at {np.round(d.xpos[w.object_body], 3).tolist()}"
        if abs(v[:, 2].min() - scene.belt_top) > 0.01:
            return "missed_placement", f"object bottom {v[:, 2].min():.3f} m, table top {scene.belt_top:.3f} m"
        speed = float(np.linalg.norm(d.cvel[w.object_body][3:]))
        if speed > self.seq.rest_speed:
            return "not_at_rest", f"object still moving at {speed:.3f} m/s"
        return "success", ""


@dataclass(frozen=True)
class BeltStart:
    """Where a drawn task starts on a running belt (``belt_start``), all in m along the belt."""

    shift: float  # upstream of its drawn pose, where the object starts
    drift: float  # past its drawn pose, where the belt will have carried it at the grip
    meet: float | None  # upstream of the drawn pre-grasp points, where the arms wait for it (None: tracked from the start)


def belt_start(task: PickPlaceTask, belt_speed: float, scene: SceneConfig, env: EnvConfig,
               seq: SequenceConfig) -> BeltStart:
    """Where a drawn task starts on a belt at ``belt_speed``, so that it is gripped about at its
    drawn (planned and swept) pose. The reach's lead is ``env.belt_lead_time`` (two arms':
    ``seq.dual_reach_time``), the approach's ``seq.approach_lead_time``.

    ``seq.belt_reach`` "intercept": the arms wait for the object where its pre-grasp points
    will be when the approach starts, the approach's travel upstream of the drawn pose, and the
    object starts the reach's travel further up (it may lie outside the arms' areas then).
    "track": the object starts both leads upstream, as the arms chase it from the start.
    Either way the meeting (or the start) never lies further up than where the task enters its
    arms' window (``reach.window_entry``; for a meeting, that of its grasp points too, the
    descent's end), and what that clips off the lead is the drift."""
    has_target = np.isin(np.arange(N_AGENTS), task.arms)
    targets = np.where(has_target[:, None], task.pregrasp, 0.0)
    reach = seq.dual_reach_time if task.dual else env.belt_lead_time
    approach = belt_speed * seq.approach_lead_time
    if seq.belt_reach == "intercept":  # the descent from the meeting must be in reach too
        grasp = np.where(has_target[:, None], task.grasp, 0.0)
        meet = float(min(reach_core.upstream_shift(points, has_target, belt_speed, seq.approach_lead_time, scene, np)
                         for points in (targets, grasp)))
        return BeltStart(shift=belt_speed * reach + meet, drift=approach - meet, meet=meet)
    shift = float(reach_core.upstream_shift(targets, has_target, belt_speed, reach + seq.approach_lead_time, scene, np))
    return BeltStart(shift=shift, drift=belt_speed * reach + approach - shift, meet=None)


def run_episode(policy, kind: str, rng: np.random.Generator,
                seq: SequenceConfig = SequenceConfig(),
                scene: SceneConfig = SceneConfig(), env: EnvConfig = EnvConfig(),
                noise: float = 0.0, frame_callback=None, reach: str = "policy", obs_noise: float = 0.0,
                delay: bool = False, belt_speed: float = 0.0) -> EpisodeResult:
    """Draw a task of ``kind``, build its world and run the whole sequence. On a moving belt
    (``belt_speed`` m/s) the object starts upstream of the drawn (planned and swept) pose
    (``belt_start``), so it is gripped about at that pose; where its arms' window keeps it from
    starting that far up, the draw must have its pick where the belt will have carried it by
    then (``plan.pickable_downstream``; else it is redrawn, and "no_window" if no draw has one)."""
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
