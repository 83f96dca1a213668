"""Drawing a pick-and-place task whose pick exists: object poses are drawn (``task.propose_task``) until
one has a plan that is feasible and clear (``plan.make_plan``, ``sweep.plan_is_clear``), and on
a moving belt also where the belt will have carried it at the grip."""

from __future__ import annotations

import dataclasses
from collections.abc import Callable

import mujoco
import numpy as np

from mjx_grasp import kinematics
from mjx_grasp.config import FOREIGN_KINDS, EnvConfig, SceneConfig, SequenceConfig
from mjx_grasp.modes import Mode
from mjx_grasp.pick_place.landing import carry_options
from mjx_grasp.pick_place.plan import make_carry_plan, make_plan
from mjx_grasp.pick_place.script import Plan
from mjx_grasp.pick_place.sweep import plan_is_clear
from mjx_grasp.pick_place.task import PickPlaceTask, draw_coal, propose_task, rod_points, rod_separations, shift_task
from mjx_grasp.pick_place.transfer import transfer_turns
from mjx_grasp.pick_place.world import PickPlaceWorld


class NoFeasibleTask(RuntimeError):
    """No drawn pose of an object had a feasible, clear pick; ``mode``: how its drawn objects
    would have been taken (None if none was drawn)."""

    def __init__(self, message: str, mode: Mode | None = None) -> None:
        super().__init__(message)
        self.mode = mode


def sample_pick_place_task(rng: np.random.Generator, kind: str,
                           scene: SceneConfig = SceneConfig(),
                           env: EnvConfig = EnvConfig(),
                           seq: SequenceConfig = SequenceConfig(),
                           drift: Callable[[PickPlaceTask], float] | None = None) -> tuple[PickPlaceTask, Plan]:
    """A task whose whole plan is kinematically feasible and collision-free, and that plan.

    ``drift(task)``: on a moving belt, how far (m) downstream of its drawn pose the task will be
    gripped (where its arms' window does not let it start early enough); the pick must exist
    there too (``pickable_downstream``), as the drawn pose's must on a stopped belt.
    Raises NoFeasibleTask (a RuntimeError) if ``seq.plan_tries`` poses in a row fail (a scene
    that cannot work)."""
    if kind not in FOREIGN_KINDS:
        raise ValueError(f"unknown object kind {kind!r}; choose from {FOREIGN_KINDS}")
    mode = None  # how the drawn objects are taken (for the report if none is feasible)
    for redraws in range(seq.plan_tries):
        task = propose_task(rng, kind, scene, env, seq)
        if task is None:
            continue
        mode = task.mode
        if drift is not None and not _reachable(task.pregrasp, task.arms, drift(task), scene):
            continue  # the cheap test first: its pre-grasp points out of reach where it would be gripped
        task.coal = draw_coal(rng, task.target, task.grasp[list(task.arms)], scene, env)
        plan = _clear_plan(task, scene, env, seq)
        if plan is not None and drift is not None and not pickable_downstream(task, drift(task), scene, env, seq):
            continue
        if plan is not None:
            task.redraws = redraws
            return task, plan
    raise NoFeasibleTask(f"no feasible {kind} pose in {seq.plan_tries} draws", mode)


def _reachable(pregrasp: np.ndarray, arms: tuple[int, ...], dy: float, scene: SceneConfig) -> bool:
    """Every gripping arm reaches its pre-grasp point (2, 3) moved ``dy`` m along the belt."""
    bases = np.array(scene.arm_bases)
    return all(kinematics.tool_down_ik(pregrasp[a] + np.array([0.0, max(dy, 0.0), 0.0]) - bases[a])[1] for a in arms)


def _clear_plan(task: PickPlaceTask, scene: SceneConfig, env: EnvConfig, seq: SequenceConfig) -> Plan | None:
    """The plan from the home pose if it is feasible and clear; a rod tries each grasp
    separation in turn (and keeps the points of the one that works), a block each way round of
    its transfer (and keeps the turn in ``task.transfer_turn``)."""
    for sep in rod_separations(task.target, seq) if task.dual else [None]:
        if sep is not None:
            task.grasp = rod_points(task.target, sep, task.grasp[0, 2])
            task.pregrasp[:, :2] = task.grasp[:, :2]
            if not _reachable(task.pregrasp, task.arms, 0.0, scene):
                continue
        world = PickPlaceWorld(task, scene, env)
        for turn in transfer_turns(world, task.grasp):
            plan = make_plan(world, world.home_q.copy(), seq, turn=turn)
            if plan is not None and plan_is_clear(world, plan, fence_margin=seq.fence_margin,
                                                  placement_margin=seq.placement_plan_margin):
                task.transfer_turn = turn
                return plan
    return None


def pickable_downstream(task: PickPlaceTask, dy: float, scene: SceneConfig, env: EnvConfig, seq: SequenceConfig) -> bool:
    """Whether a planned task still has its pick when the belt has carried it ``dy`` m on: as
    the run plans it there, the approach (and the carry to the mirror) inside the joint limits,
    then a clear carry from the grip of those the run tries (``carry_options``). At ``dy`` 0
    too: on a moving belt the carry is planned again at the grip, not taken from the drawn plan."""
    if not _reachable(task.pregrasp, task.arms, dy, scene):
        return False
    moved = dataclasses.replace(task, target=dataclasses.replace(task.target),
                                coal=[dataclasses.replace(c) for c in task.coal])
    shift_task(moved, np.array([0.0, dy, 0.0]))
    world = PickPlaceWorld(moved, scene, env)
    plan = make_plan(world, world.home_q.copy(), seq, turn=moved.transfer_turn)
    if plan is None:
        return False
    q_grip = plan.q[plan.attached_from - 1]
    grasp = world.tcp_points(q_grip)
    # the object hangs from the gripper as gripped at q_grip, as the run's sweep at the grip has it
    gripped = mujoco.MjData(world.model)
    gripped.qpos[:] = world.data.qpos
    gripped.qpos[world.index.arm_qpos.ravel()] = q_grip.ravel()
    mujoco.mj_kinematics(world.model, gripped)
    for lift, offset, turn in carry_options(world, grasp, seq):
        carry = make_carry_plan(world, q_grip.copy(), seq, offset, turn=turn, lift=lift)
        if carry is not None and plan_is_clear(world, carry, attached_pose=gripped, fence_margin=seq.fence_margin,
                                               placement_margin=seq.placement_plan_margin):
            return True
    return False
