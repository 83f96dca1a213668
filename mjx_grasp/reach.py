"""The reaching step (SPEC 3), written once for numpy and jax.numpy (``xp``).

Three backends run it: the MJX environment (``env.ReachEnv``), the classic twin
(``twin.ClassicReachEnv``) and the policy reach of the classic replay
(``pick_place.episode``). Each step is the same three stages:

  command   the action, late by a step if the episode has latency, clipped and disturbed by
            noise, moves the joint command (limits, tool-down; done arms hold still) ``command``
  physics   the backend moves the arms and reports joint anchors, TCPs and collisions
  judge     distances, the completion rule, done flags, reward terms, episode end, and the
            observation, whose target carries the camera's error                ``advance``

These functions are the only definitions of those rules and of the disturbance model
(``Levels``), so a rule changed here changes in every backend. Random numbers come in as
standard normals, drawn by each backend with its own generator (``Noise``). ``State`` is the
one state type: the MJX env keeps its ``mjx.Data`` in ``data``, the twin leaves it None.
"""

from __future__ import annotations

from typing import Any

from flax import struct

from mjx_grasp import kinematics
from mjx_grasp import reward as reward_lib
from mjx_grasp.config import DisturbanceConfig, EnvConfig, RewardConfig
from mjx_grasp.observation import observe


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
    done: Any  # (2,) agent done (target held): terminal for that agent
    was_active: Any  # (2,) the agent had a live target during the last step
    terminated: Any  # () every targeted agent is done
    truncated: Any  # () the step limit ended the episode
    task: Any  # tasks.Task
    hold: Any  # (2,) steps within the done radius, as the completion rule counts them
    dist: Any  # (2,) |target - TCP|
    step_count: Any  # () steps taken in this episode
    step_size: Any  # () rad per unit action (the trainer's schedule sets it)
    levels: Levels  # this episode's disturbances
    disturbed: Any  # () bool: new episodes draw disturbances (the trainer's curriculum turns it on)
    pending: Any  # (2, 6) the action received last step (executed now if the episode is delayed)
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


def initial_state(q: Any, anchors: Any, tcp: Any, task: Any, step_size: Any, levels: Levels, z_target: Any,
                  rng: Any, term_names: tuple[str, ...], xp: Any, data: Any = None) -> State:
    """The first state of an episode on ``task`` with the arms at ``q`` (reached joint
    ``anchors`` and ``tcp``); an arm without a target is done from the start."""
    done = ~task.has_target
    n = done.shape[0]
    zeros = xp.zeros(n)
    obs = observe(anchors, tcp, observed_targets(task.targets, levels, z_target), done, xp)
    return State(q=q, obs=obs, final_obs=obs, reward=zeros, terms={k: zeros for k in term_names}, done=done,
                 was_active=xp.zeros(n, bool), terminated=xp.array(False), truncated=xp.array(False),
                 task=task, hold=xp.zeros(n, xp.int32), dist=xp.linalg.norm(task.targets - tcp, axis=-1),
                 step_count=xp.array(0, xp.int32), step_size=step_size, levels=levels, disturbed=xp.array(True),
                 pending=xp.zeros(q.shape, xp.float32), collided=xp.zeros(n, bool), rng=rng, metrics={}, data=data)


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
          xp: Any) -> tuple[Any, Any, dict[str, Any], Any]:
    """The completion rule, done flags and reward of one step: (hold, done, terms, reward)."""
    hold = update_hold(hold, dist, cfg, xp)
    newly_done = active & (hold >= cfg.done_hold_steps)
    terms = reward_lib.reward_terms(dist, prev_dist, collided, newly_done, active, cfg, xp)
    return hold, done | newly_done, terms, reward_lib.total_reward(terms, cfg, xp)


def advance(state: State, q: Any, anchors: Any, tcp: Any, collided: Any, z_target: Any, cfg: EnvConfig,
            xp: Any) -> State:
    """The state after a step: ``q`` was commanded and the physics reached joint ``anchors``
    (2, 6, 3), ``tcp`` (2, 3) and ``collided`` (2,); ``z_target`` (2, 3) draws the camera's
    error of the next observation."""
    active = ~state.done
    dist = xp.linalg.norm(state.task.targets - tcp, axis=-1)
    hold, done, terms, r = judge(state.hold, state.done, dist, state.dist, collided, active, cfg.reward, xp)
    obs = observe(anchors, tcp, observed_targets(state.task.targets, state.levels, z_target), done, xp)
    steps = state.step_count + 1
    terminated = xp.all(done)
    truncated = (steps >= cfg.episode_length) & ~terminated
    return state.replace(q=q, obs=obs, final_obs=obs, reward=r, terms=terms, done=done, was_active=active,
                         terminated=terminated, truncated=truncated, hold=hold, dist=dist, step_count=steps,
                         collided=collided)
