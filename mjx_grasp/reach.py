"""The reaching step (SPEC 3), written once for numpy and jax.numpy (``xp``).

Three backends run it: the MJX environment (``env.ReachEnv``), the classic twin
(``twin.ClassicReachEnv``) and the policy reach of the classic-MuJoCo pick and place
(``pick_place.episode``). Each step is the same three stages:

  command   the action, late by a step if the episode has latency, clipped and disturbed by
            noise, moves the joint command (limits, tool-down; done arms hold still) ``command``
  belt      the step lasts as long as the CR5 needs for that joint move; a moving belt
            carries the targets and the coal that far, and a target it carries out of its
            arm's reachable area is missed                                        ``ride_belt``
  physics   the backend moves the arms and reports joint anchors, TCPs and collisions
  judge     distances, the completion rule, done and missed flags, reward terms, episode end,
            and the observation, whose target carries the camera's error, as the
            controller's estimator corrects it (``mjx_grasp.estimator``)        ``advance``

These functions are the only definitions of those rules and of the disturbance model
(``Levels``), so a rule changed here changes in every backend. Random numbers come in as
standard normals, drawn by each backend with its own generator (``Noise``). ``State`` is the
one state type: the MJX env keeps its ``mjx.Data`` in ``data``, the twin leaves it None.
"""

from __future__ import annotations

from typing import Any

from flax import struct

from mjx_grasp import estimator, kinematics, reach_tasks
from mjx_grasp import reward as reward_lib
from mjx_grasp.config import DisturbanceConfig, EnvConfig, RewardConfig, SceneConfig
from mjx_grasp.observation import observe

# rad: the most conveyor tracking may move a joint in one step (a belt moves a TCP a few cm a
# step; a larger change means the IK's elbow-up solution is another branch than the arm's pose)
TRACK_MAX_JUMP = 0.5
WINDOW_STEP = 0.01  # m: the resolution of a tracking window's upstream end (``window_entry``)


@struct.dataclass
class Levels:
    """The disturbances of one episode, drawn at its start (``draw_levels``)."""

    action_noise: Any  # () sigma of Gaussian noise on the normalised executed action
    target_noise: Any  # () m: sigma of each observation's target error
    target_offset: Any  # (2, 3) m: this episode's fixed error of each arm's observed target
    delayed: Any  # () bool: each action is executed one step late


@struct.dataclass
class Spec:
    """Fixed disturbance levels for every episode (an evaluation's), instead of the config's ranges."""

    action_noise: Any = 0.0
    target_noise: Any = 0.0
    target_bias: Any = 0.0
    delay_prob: Any = 0.0
    belt_speed: Any = 0.0  # m/s: the belt's speed (a stopped belt unless set)


@struct.dataclass
class Noise:
    """Standard normal (and uniform) draws for one episode's levels or one step."""

    levels: Any  # (3,) uniforms: the episode's action noise, target noise and bias levels
    offset: Any  # (2, 3) normals: the direction of the target offset
    delay: Any  # () uniform: the latency coin
    action: Any = None  # (2, 6) normals of a step's action noise
    target: Any = None  # (2, 3) normals of an observation's target error


@struct.dataclass
class State:
    """One environment; every field gets a leading batch axis under vmap."""

    q: Any  # (2, 6) commanded joint angles (tool-down constraint applied)
    obs: Any  # (2, 22) observation at the start of the next step
    final_obs: Any  # (2, 22) observation the last step reached, before any auto-reset
    reward: Any  # (2,) reward of the last step
    terms: dict[str, Any]  # (2,) each reward term of the last step (reward.term_names)
    done: Any  # (2,) agent done (target held, or missed): terminal for that agent
    failed: Any  # (2,) the agent's target left its reachable area before it was held
    entered: Any  # (2,) the agent's target has been in its reachable area (one upstream is not yet)
    was_active: Any  # (2,) the agent had a live target during the last step
    terminated: Any  # () every targeted agent is done
    truncated: Any  # () the step limit ended the episode
    task: Any  # reach_tasks.Task
    hold: Any  # (2,) steps within the done radius, as the completion rule counts them
    dist: Any  # (2,) |target - TCP|
    step_count: Any  # () steps taken in this episode
    step_size: Any  # () rad per unit action (the trainer's schedule sets it)
    levels: Levels  # this episode's disturbances
    belt: Any  # (3,) m/s: the belt's velocity (zero on a stopped belt), which targets and coal ride
    disturbed: Any  # () bool: new episodes draw disturbances (the trainer's curriculum turns it on)
    belt_cap: Any  # () in [0, 1]: how much of the belt-speed range new episodes draw from (the curriculum)
    pending: Any  # (2, 6) the action received last step (executed now if the episode is delayed)
    camera_mean: Any  # (2, 3) the camera filter's mean error of the frames so far (standard normals)
    collided: Any  # (2,) collision in the last step
    rng: Any  # this episode's random stream
    metrics: dict[str, Any]  # episode statistics, kept by wrappers.AutoReset ({} without it)
    data: Any = None  # the MJX backend's mjx.Data


def draw_levels(noise: Noise, cfg: DisturbanceConfig, spec: Spec | None, xp: Any) -> Levels:
    """An episode's disturbances: each level uniform in its configured range (or fixed by
    ``spec``), the target offset a Gaussian of the bias level, latency with its probability."""
    if spec is None:
        pick = lambda u, rng: rng[0] + u * (rng[1] - rng[0])
        action = pick(noise.levels[0], cfg.action_noise)
        target = pick(noise.levels[1], cfg.target_noise)
        bias = pick(noise.levels[2], cfg.target_bias)
        delay_prob = cfg.delay_prob
    else:
        action, target, bias, delay_prob = spec.action_noise, spec.target_noise, spec.target_bias, spec.delay_prob
    return Levels(action_noise=xp.asarray(action, xp.float32) + xp.zeros((), xp.float32),
                  target_noise=xp.asarray(target, xp.float32) + xp.zeros((), xp.float32),
                  target_offset=bias * noise.offset, delayed=noise.delay < delay_prob)


def gate(levels: Levels, on: Any, xp: Any) -> Levels:
    """``levels`` where ``on``, no disturbance at all where not."""
    return Levels(action_noise=xp.where(on, levels.action_noise, 0.0), target_noise=xp.where(on, levels.target_noise, 0.0),
                  target_offset=xp.where(on, levels.target_offset, 0.0), delayed=levels.delayed & on)


def observed_targets(targets: Any, levels: Levels, z_target: Any) -> Any:
    """The targets as the camera reports them: this episode's offset plus this frame's error."""
    return targets + levels.target_offset + levels.target_noise * z_target


def draw_belt(u: Any, cfg: EnvConfig, spec: Spec | None, xp: Any, cap: Any = 1.0) -> Any:
    """The episode's belt velocity (3,): along +y at a speed uniform in ``cfg.belt_speed``'s
    first ``cap`` (``u`` a uniform draw; cap 1 is the whole range), or ``spec.belt_speed``."""
    lo, hi = cfg.belt_speed
    speed = lo + u * cap * (hi - lo) if spec is None else spec.belt_speed
    return xp.asarray([0.0, 1.0, 0.0], xp.float32) * xp.asarray(speed, xp.float32)


def belt_moves(cfg: EnvConfig) -> bool:
    """Whether any episode of ``cfg`` can have a moving belt (a static choice: a stopped belt
    runs none of the belt's code, so it stays bit for bit the paper's environment)."""
    return cfg.belt_speed[1] > 0


def target_velocity(belt: Any, cfg: EnvConfig) -> Any:
    """What the observation shows of the belt: the targets' velocity, if the layout has it."""
    return belt if cfg.observe_belt else None


def initial_state(q: Any, anchors: Any, tcp: Any, task: Any, step_size: Any, levels: Levels, z_target: Any,
                  rng: Any, term_names: tuple[str, ...], xp: Any, data: Any = None, belt: Any = None,
                  cfg: EnvConfig | None = None) -> State:
    """The first state of an episode on ``task`` with the arms at ``q`` (reached joint
    ``anchors`` and ``tcp``); an arm without a target is done from the start. ``belt`` (3,)
    is the belt's velocity (None: stopped); ``cfg`` picks the observation layout."""
    done = ~task.has_target
    n = done.shape[0]
    zeros = xp.zeros(n)
    belt = xp.zeros(3, xp.float32) if belt is None else belt
    velocity = None if cfg is None else target_velocity(belt, cfg)
    filtered = cfg is not None and cfg.estimator.filter_camera  # the first frame is the filter's first mean
    camera_mean = z_target if filtered else xp.zeros((n, 3), xp.float32)
    obs = observe(anchors, tcp, observed_targets(task.targets, levels, z_target), done, xp, velocity)
    return State(q=q, obs=obs, final_obs=obs, reward=zeros, terms={k: zeros for k in term_names}, done=done,
                 failed=xp.zeros(n, bool), entered=xp.zeros(n, bool), was_active=xp.zeros(n, bool),
                 terminated=xp.array(False),
                 truncated=xp.array(False), task=task, hold=xp.zeros(n, xp.int32),
                 dist=xp.linalg.norm(task.targets - tcp, axis=-1), step_count=xp.array(0, xp.int32),
                 step_size=step_size, levels=levels, belt=belt, disturbed=xp.array(True), belt_cap=xp.array(1.0, xp.float32),
                 pending=xp.zeros(q.shape, xp.float32), camera_mean=camera_mean, collided=xp.zeros(n, bool), rng=rng,
                 metrics={}, data=data)


def step_time(q_from: Any, q_to: Any, cfg: EnvConfig, xp: Any) -> Any:
    """Seconds of a step from joint angles ``q_from`` to ``q_to`` (2, 6): the CR5's point-to-point
    move of the joints that place the TCP (1 to 5; wrist 3 only turns the gripper about its
    axis), from rest to rest at its speed and acceleration limits (``kinematics.move_time`` of
    the largest move), and at least ``cfg.min_step_time``. Both arms move at once."""
    move = xp.max(xp.abs(q_to[:, :5] - q_from[:, :5]))
    return xp.maximum(cfg.min_step_time, kinematics.move_time(move, xp=xp))


def in_reach_area(targets: Any, scene: SceneConfig, xp: Any) -> Any:
    """(..., 2) whether each arm's target lies over the belt and within that arm's tool-down reach."""
    x, y = targets[..., 0], targets[..., 1]
    on_belt = (x >= scene.belt_x[0]) & (x <= scene.belt_x[1]) & (y >= scene.belt_y[0]) & (y <= scene.belt_y[1])
    bases = xp.asarray(scene.arm_bases, targets.dtype)
    return on_belt & reach_tasks.reachable(targets, bases, scene, xp)


def ride_belt(task: Any, belt: Any, seconds: Any, xp: Any) -> Any:
    """``task`` after the belt ran ``seconds`` at velocity ``belt`` (3,): targets and coal moved."""
    shift = belt * seconds
    return task.replace(targets=task.targets + shift, coal_pos=task.coal_pos + shift,
                        coal_lo=task.coal_lo + shift, coal_hi=task.coal_hi + shift)


def command(q: Any, action: Any, noise: Any | None, active: Any, step_size: Any, cfg: EnvConfig, xp: Any) -> Any:
    """The next joint command (Eq. 5-6): the action clipped to [low, high], plus ``noise``
    (already scaled; None adds nothing), times the step size, inside the joint limits, with
    the tool-down constraint; agents that are not ``active`` keep ``q``."""
    a = xp.clip(action, cfg.action_low, cfg.action_high)
    if noise is not None:
        a = a + noise
    q_new = xp.clip(q + step_size * a, kinematics.JOINT_LIMITS[:, 0], kinematics.JOINT_LIMITS[:, 1])
    q_new = kinematics.apply_tool_down(q_new, xp)
    return xp.where(active[:, None], q_new, q)


def disturbed_command(state: State, action: Any, noise: Any | None, cfg: EnvConfig, xp: Any) -> tuple[Any, Any]:
    """``command`` under the episode's disturbances: the executed action is last step's if the
    episode is delayed, plus ``noise`` (``levels.action_noise`` times standard normals; None
    adds nothing). Returns the joint command and the new pending action."""
    executed = xp.where(state.levels.delayed, state.pending, action)
    return command(state.q, executed, noise, ~state.done, state.step_size, cfg, xp), action


def update_hold(hold: Any, dist: Any, cfg: RewardConfig, xp: Any) -> Any:
    """Steps within the done radius: consecutive ones (``hold``: back to 0 on leaving it) or
    all of the episode's (``count``, the paper's Eq. 19)."""
    inside = dist < cfg.done_radius
    if cfg.completion_rule == "count":
        return hold + inside.astype(hold.dtype)
    return xp.where(inside, hold + 1, 0)


def judge(hold: Any, done: Any, dist: Any, prev_dist: Any, collided: Any, active: Any, cfg: RewardConfig,
          xp: Any, out_of_area: Any = None) -> tuple[Any, Any, Any, dict[str, Any], Any]:
    """The completion rule, done flags and reward of one step: (hold, done, missed, terms,
    reward). An active agent whose target is ``out_of_area`` (None: every target stays) misses
    it, unless the hold completed in the same step."""
    hold = update_hold(hold, dist, cfg, xp)
    newly_done = active & (hold >= cfg.done_hold_steps)
    missed = xp.zeros_like(newly_done) if out_of_area is None else active & out_of_area & ~newly_done
    terms = reward_lib.reward_terms(dist, prev_dist, collided, newly_done, active, cfg, xp, missed)
    return hold, done | newly_done | missed, missed, terms, reward_lib.total_reward(terms, cfg, xp)


def advance(state: State, q: Any, anchors: Any, tcp: Any, collided: Any, z_target: Any, cfg: EnvConfig,
            xp: Any, out_of_area: Any = None) -> State:
    """The state after a step: ``q`` was commanded and the physics reached joint ``anchors``
    (2, 6, 3), ``tcp`` (2, 3) and ``collided`` (2,); ``z_target`` (2, 3) draws the camera's
    error of the next observation; ``out_of_area`` (2,) flags targets the belt carried out of
    reach (``ride_belt``; None on a stopped belt). ``state.pending`` is the action just
    received, the one a delayed episode executes next."""
    active = ~state.done
    dist = xp.linalg.norm(state.task.targets - tcp, axis=-1)
    hold, done, missed, terms, r = judge(state.hold, state.done, dist, state.dist, collided, active, cfg.reward, xp,
                                         out_of_area)
    steps = state.step_count + 1
    camera_mean, camera = state.camera_mean, z_target
    if cfg.estimator.filter_camera:
        camera_mean = camera = estimator.average_frames(state.camera_mean, z_target, steps + 1)
    if cfg.estimator.predict_latency:
        q_next = command(q, state.pending, None, ~done, state.step_size, cfg, xp)
        anchors, tcp = estimator.shown_pose(anchors, tcp, q, q_next, state.levels.delayed, xp)
    obs = observe(anchors, tcp, observed_targets(state.task.targets, state.levels, camera), done, xp,
                  target_velocity(state.belt, cfg))
    terminated = xp.all(done)
    truncated = (steps >= cfg.episode_length) & ~terminated
    return state.replace(q=q, obs=obs, final_obs=obs, reward=r, terms=terms, done=done, failed=state.failed | missed,
                         was_active=active, terminated=terminated, truncated=truncated, hold=hold, dist=dist,
                         step_count=steps, collided=collided, camera_mean=camera_mean)


ORACLE_JOINTS = (1.0, 1.0, 1.0, 0.0, 0.0, 0.0)  # the wrists follow the pose constraint; wrist 3 leaves the TCP


def oracle_action(state: State, bases: Any, cfg: EnvConfig, xp: Any) -> Any:
    """The ceiling's controller (``evaluation.oracle_act``, the pick and place's ``--reach oracle``):
    the action (..., 2, 6) that commands the tool-down IK solution of the true targets, from
    where the action still pending leaves the arms in a delayed episode. The action noise of
    the step it is in is what no policy can cancel. ``bases`` (2, 3): the arms' base origins."""
    goal, _ = kinematics.tool_down_ik(state.task.targets - bases, 0.0, xp)
    step = xp.asarray(state.step_size)[..., None, None]
    pending = xp.clip(state.pending, cfg.action_low, cfg.action_high)
    start = state.q + xp.where(xp.asarray(state.levels.delayed)[..., None, None], step * pending, 0.0)
    return xp.clip((goal - start) / step, -1.0, 1.0) * xp.asarray(ORACLE_JOINTS, goal.dtype)


def succeeded(state: State, xp: Any) -> Any:
    """The episode ended with every targeted arm holding its target (none missed)."""
    return state.terminated & ~xp.any(state.failed, axis=-1)


def belt_step(state: State, q: Any, cfg: EnvConfig, scene: SceneConfig, xp: Any) -> tuple[Any, Any, Any, Any]:
    """The belt's part of a step to joint command ``q``: the task moved over the step's
    duration, the command as the controller's conveyor tracking moves it (``track_belt``, if
    ``cfg.belt_tracking``), which targets have now left their arm's area after having been in
    it (None on a stopped belt), and which have been in it."""
    if not belt_moves(cfg):
        return state.task, q, None, state.entered
    seconds = step_time(state.q, q, cfg, xp)
    task = ride_belt(state.task, state.belt, seconds, xp)
    if cfg.belt_tracking:
        q = track_belt(q, state.belt * seconds, state.task.has_target, xp)
    return (task, q, *area_exit(state.entered, task.targets, scene, xp))


def track_belt(q: Any, shift: Any, tracking: Any, xp: Any) -> Any:
    """Conveyor tracking, as industrial controllers do it: the joint command ``q`` (..., 2, 6)
    of each ``tracking`` arm moved so its TCP shifts by ``shift`` (3,) m (the belt's travel),
    tool down, wrist 3 kept; the policy's moves then act relative to the belt. An arm whose
    shifted point is out of its tool-down reach, or that the elbow-up solution would make jump
    (a pose on another branch), keeps ``q``. The arms' base frames are translations of the
    world's, so a shift is the same in each."""
    moved, ok = kinematics.tool_down_ik(kinematics.tool_down_tcp(q, xp) + shift, q[..., 5], xp)
    r0 = q[..., :1] + kinematics.wrap_angle(moved[..., :1] - q[..., :1], xp)  # the base turns the short way
    moved = xp.concatenate([r0, moved[..., 1:]], axis=-1)
    near = xp.max(xp.abs(moved[..., :3] - q[..., :3]), axis=-1) < TRACK_MAX_JUMP
    return xp.where((ok & near & tracking)[..., None], moved, q)


def area_exit(entered: Any, targets: Any, scene: SceneConfig, xp: Any) -> tuple[Any, Any]:
    """(out_of_area, entered) for targets (2, 3) that moved: a target leaves its arm's area only
    after it has been in it (one still upstream is not yet in reach, nor missed)."""
    inside = in_reach_area(targets, scene, xp)
    return entered & ~inside, entered | inside


def window_entry(targets: Any, has_target: Any, scene: SceneConfig, xp: Any) -> Any:
    """How far upstream (m, against the belt's +y) of ``targets`` (2, 3) their arms' tracking
    window begins: the largest shift, in ``WINDOW_STEP`` steps, from which every targeted point
    stays in its arm's area all the way down to ``targets`` (0 if they are not in it)."""
    shifts = WINDOW_STEP * xp.arange(int(round((scene.belt_y[1] - scene.belt_y[0]) / WINDOW_STEP)) + 2)
    moved = targets[None] - shifts[:, None, None] * xp.asarray([0.0, 1.0, 0.0], targets.dtype)
    inside = xp.all(in_reach_area(moved, scene, xp) | ~has_target, axis=-1)  # (shifts,)
    first_out = xp.where(xp.all(inside), inside.shape[0], xp.argmin(inside))
    return shifts[xp.maximum(first_out - 1, 0)]


def upstream_shift(targets: Any, has_target: Any, speed: Any, lead_time: Any, scene: SceneConfig, xp: Any) -> Any:
    """How far (m) upstream of its drawn ``targets`` a task on a belt at ``speed`` starts:
    ``lead_time`` seconds of belt, so the arms meet the object about at its drawn pose, but
    never further up than where it enters its arms' tracking window (``window_entry``), as
    conveyor tracking takes an object when it comes into reach."""
    return xp.minimum(speed * lead_time, window_entry(targets, has_target, scene, xp))


def upstream(task: Any, belt: Any, cfg: EnvConfig, scene: SceneConfig, xp: Any) -> tuple[Any, Any]:
    """A drawn task as a running belt brings it (``upstream_shift``), and which targets are in
    reach there (a target upstream of its arm's area is not yet in reach, nor missed)."""
    shift = upstream_shift(task.targets, task.has_target, belt[1], cfg.belt_lead_time, scene, xp)
    task = ride_belt(task, xp.asarray([0.0, -1.0, 0.0], task.targets.dtype) * shift, 1.0, xp)
    return task, in_reach_area(task.targets, scene, xp)
