"""The reach: the policy (or the ceiling's controller, or a scripted IK move) drives the arms
to the pre-grasp points under the reaching step's rules (``mjx_grasp.reach``, as in training),
and on a moving belt the intercept: the arms wait where the object will be, or track it.

``ReachPhase`` is a base class of ``episode.Episode`` and runs on the episode's state: its
world, sequence config, policy and disturbances, the commands ``q_cmd`` and ``finger_cmd``,
the reach's report (``missed``, ``reach_end``, ``meet_wait``, ``met_again``), and its hooks
``control`` (one commanded step), ``_on_object`` (where given points are now) and
``_meet_again`` (what the arms do when the object comes before they hold), which a subclass
may override.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from mjx_grasp import kinematics, reach_tasks
from mjx_grasp import reach as reach_core
from mjx_grasp import reward as reward_lib
from mjx_grasp.config import SequenceConfig
from mjx_grasp.observation import ACT_SIZE, N_AGENTS
from mjx_grasp.pick_place.plan import grasp_wrist3_options
from mjx_grasp.pick_place.trajectory import lerp
from mjx_grasp.pick_place.world import PickPlaceWorld


class ReachPhase:
    """The episode's reach (see the module); ``Episode`` supplies the state and the hooks."""

    # the episode's state the reach reads and writes (set by ``Episode.__init__``)
    world: PickPlaceWorld
    seq: SequenceConfig
    policy: Any
    noise: float
    obs_noise: float
    delay: bool
    rng: np.random.Generator
    meet: np.ndarray | None
    meet_wait: float
    met_again: int
    reach_end: str
    missed: bool
    q_cmd: np.ndarray
    finger_cmd: np.ndarray

    def reach(self, oracle: bool = False) -> tuple[bool, int]:
        """The policy drives the arms to the pre-grasp points under the reaching step's rules
        (``mjx_grasp.reach``, as in training); True once every targeted agent is done. With
        ``oracle`` the ceiling's controller (``reach.oracle_action``: the IK solution of the
        true points) acts instead of the policy, at its step size, under the same noise.

        The servos carry out each joint command (``control``); contacts are judged by the
        pick and place itself (any arm contact ends the episode), so the reach's reward is not used.

        Wrist 3 is the controller's, not the policy's: with the tool down and the TCP on its
        axis, no observation, distance or target of the reach depends on it, and the policy's
        commands to it would only spin the gripper and lengthen every step. The controller turns
        it toward the grasp yaw instead, within each step's time, so the align move that follows
        is short (docs/pick_place_physics.md, "Cycle time").

        On a moving belt with an intercept (``meet``) the targets are the meeting points, still,
        and the policy sees a stopped belt; arms that hold them wait there for the object, and
        if it arrives first the targets become its moving points, tracked, from then on (or,
        where ``_meet_again`` says so, still points further along the belt)."""
        w, env = self.world, self.world.env
        has_target = np.zeros(N_AGENTS, bool)
        has_target[list(w.task.arms)] = True
        anchors, tcp = self._observed()
        meeting = self.meet is not None and w.belt_speed > 0  # until the object reaches the meeting points
        # the idle arm's target is its own TCP: it is done from the start
        targets = np.where(has_target[:, None], self._meeting_points() if meeting else w.task.pregrasp, tcp)
        goal = reach_tasks.Task(targets=targets, has_target=has_target, mode=np.int32(w.task.mode), coal_pos=np.zeros((0, 3)),
                                coal_quat=np.zeros((0, 4)), coal_lo=np.zeros((0, 3)), coal_hi=np.zeros((0, 3)),
                                valid=np.array(True))  # the coal lies in the pick-and-place world
        levels = reach_core.Levels(action_noise=self.noise, target_noise=self.obs_noise,
                                   target_offset=np.zeros((N_AGENTS, 3)), delayed=np.array(self.delay))
        belt = np.array([0.0, w.belt_speed, 0.0], np.float32)
        state = reach_core.initial_state(self.q_cmd.copy(), anchors, tcp, goal,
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
            anchors, tcp_now = self._observed()
            if meeting and self._arrived():  # the object is here before the arms hold
                now = self._on_object(w.task.pregrasp)
                gap = np.linalg.norm(tcp_now - now, axis=-1)[list(w.task.arms)]
                if np.all(gap < self._arrival_radius()):  # the arms are on its points: the approach starts
                    self.reach_end = "arrived"
                    return True, k + 1
                ahead = self._meet_again()
                if ahead is None:  # the arms track its moving points from now on
                    meeting = False
                    self.reach_end = "tracked"
                    state = state.replace(belt=belt)
                else:  # or meet it again, still, that much further along the belt
                    self.meet = self.meet + np.array([0.0, ahead, 0.0])
            if w.belt_speed > 0:  # the targets are where the belt took the object (or will take it)
                points = self._meeting_points() if meeting else self._on_object(w.task.pregrasp)
                targets = np.where(has_target[:, None], points, tcp)
                state = state.replace(task=state.task.replace(targets=targets))
                out_of_area, entered = reach_core.area_exit(state.entered, targets, w.scene, np)
                state = state.replace(entered=entered)
            state = reach_core.advance(state.replace(pending=pending), q, anchors, tcp_now, no_contact,
                                       self._target_draw(), env, np, out_of_area)
            if state.terminated:  # every targeted arm holds, or one missed its target
                self.missed = bool(np.any(state.failed))
                if meeting and not self.missed:
                    self.reach_end = "held"
                    self._wait_for_object()
                return not self.missed, k + 1
        return False, env.episode_length

    def _observed(self) -> tuple[np.ndarray, np.ndarray]:
        """The arms' joint anchors (2, 6, 3) and TCPs (2, 3) the policy observes after a step:
        the simulator's, the arms having settled on their command (each step does)."""
        w, d = self.world, self.world.data
        return d.xanchor[w.index.arm_joint_ids].copy(), d.site_xpos[w.index.tcp_site].copy()

    def _arrival_radius(self) -> float:
        """How near its points (m) arms that have not held them yet must be, when the object
        reaches the meeting points, for the approach to start: the reach's done radius."""
        return self.world.env.reward.done_radius

    def _meet_again(self) -> float | None:
        """Where the object reached the meeting points before the arms held them: None, the
        arms track its moving points from there (the pick and place's rule); a distance (m),
        the meeting points move that far along the belt and the arms hold them, still, again."""
        return None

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
        meeting points, in steps of at most ``seq.meet_wait_step`` (contacts are judged each step)."""
        w, lead = self.world, self.world.task.arms[0]
        left = (self.meet[lead, 1] - self._on_object(w.task.pregrasp)[lead, 1]) / w.belt_speed
        if left <= 0.0:
            return
        n = int(np.ceil(left / self.seq.meet_wait_step))
        for _ in range(n):
            self.control(self.q_cmd.copy(), self.finger_cmd, "reach", left / n, settle=False)
        self.meet_wait += left

    def _turn_wrist(self, q: np.ndarray, goal: np.ndarray) -> np.ndarray:
        """Wrist 3's command for a reach step to ``q`` (2, 6): toward ``goal`` (2,), by no more
        than the step's largest other joint move or one shortest step at the speed limit, so
        turning it never lengthens a step."""
        move = np.abs(q[:, :kinematics.WRIST3] - self.q_cmd[:, :kinematics.WRIST3]).max()
        limit = max(move, kinematics.MAX_JOINT_SPEED * self.world.env.min_step_time)  # as reach.step_time
        return self.q_cmd[:, kinematics.WRIST3] + np.clip(goal - self.q_cmd[:, kinematics.WRIST3], -limit, limit)

    def _target_draw(self) -> np.ndarray:
        """Standard normals of the camera's error on the next observation (none drawn without it,
        so episodes without camera noise keep their random numbers)."""
        return self.rng.standard_normal((N_AGENTS, 3)) if self.obs_noise > 0 else np.zeros((N_AGENTS, 3))

    def reach_by_ik(self) -> tuple[bool, int]:
        """Diagnostic stand-in for the policy: joint-space moves straight to the IK solution of
        each pre-grasp point (separates the policy's failures from the script's)."""
        w = self.world
        steps = 40  # on a stopped belt: a straight joint move in this many steps
        moving = w.belt_speed > 0
        for i in range(w.env.episode_length):  # each step a share of the way left to where the point is now
            q_goal = self.q_cmd.copy()
            points = w.task.pregrasp
            if moving:  # streamed moves of ``seq.ik_track_step`` that aim where the point will be at the step's end
                points = self._on_object(points) + np.array([0.0, w.belt_speed * self.seq.ik_track_step, 0.0])
            reachable = True
            for a in w.task.arms:
                q, ok = kinematics.ik_near(points[a] - w.bases[a], self.q_cmd[a])
                if ok:  # else (still upstream, out of reach) the arm waits
                    q_goal[a] = q
                reachable &= ok
            if not (reachable or moving):  # on a stopped belt it never comes into reach
                return False, 0
            self.control(lerp(self.q_cmd, q_goal, max(1, steps - i))[0], self.finger_cmd, "reach",
                         self.seq.ik_track_step if moving else None, settle=not moving)
            if i >= steps - 1 and reachable:
                if not moving:
                    return True, 0
                tcp, now = w.data.site_xpos[w.index.tcp_site], self._on_object(w.task.pregrasp)
                if all(np.linalg.norm(tcp[a] - now[a]) < 5e-3 for a in w.task.arms):
                    return True, 0
        return False, 0

