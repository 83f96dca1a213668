"""The reaching step (SPEC 3), written once for numpy and jax.numpy (``xp``).

Three backends run it: the MJX environment (``env.ReachEnv``), the classic twin
(``twin.ClassicReachEnv``) and the policy reach of the classic replay
(``pick_place.episode``). Each step is the same three stages:

  command   the action, clipped and disturbed, moves the joint command (limits, tool-down
            constraint; done arms hold still)                                  ``command``
  physics   the backend moves the arms and reports joint anchors, TCPs and collisions
  judge     distances, the hold rule, done flags, reward terms, episode end    ``advance``

``command`` and ``advance`` are the only definitions of those rules, so a rule changed here
changes in every backend. ``State`` is the one state type: the MJX env keeps its
``mjx.Data`` in ``data``, the twin leaves it None.
"""

from __future__ import annotations

from typing import Any

from flax import struct

from mjx_grasp import kinematics
from mjx_grasp import reward as reward_lib
from mjx_grasp.config import EnvConfig, RewardConfig
from mjx_grasp.observation import observe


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
    hold: Any  # (2,) consecutive steps within the done radius
    dist: Any  # (2,) |target - TCP|
    step_count: Any  # () steps taken in this episode
    step_size: Any  # () rad per unit action (the trainer's schedule sets it)
    action_noise: Any  # () sigma of Gaussian noise on the executed action
    collided: Any  # (2,) collision in the last step
    rng: Any  # this episode's random stream
    metrics: dict[str, Any]  # episode statistics, kept by wrappers.AutoReset ({} without it)
    data: Any = None  # the MJX backend's mjx.Data


def initial_state(q: Any, anchors: Any, tcp: Any, task: Any, step_size: Any, action_noise: Any, rng: Any,
                  term_names: tuple[str, ...], xp: Any, data: Any = None) -> State:
    """The first state of an episode on ``task`` with the arms at ``q`` (reached joint
    ``anchors`` and ``tcp``); an arm without a target is done from the start."""
    done = ~task.has_target
    zeros = xp.zeros(done.shape[0])
    obs = observe(anchors, tcp, task.targets, done, xp)
    return State(q=q, obs=obs, final_obs=obs, reward=zeros, terms={k: zeros for k in term_names}, done=done,
                 was_active=xp.zeros(done.shape[0], bool), terminated=xp.array(False), truncated=xp.array(False),
                 task=task, hold=xp.zeros(done.shape[0], xp.int32), dist=xp.linalg.norm(task.targets - tcp, axis=-1),
                 step_count=xp.array(0, xp.int32), step_size=step_size, action_noise=action_noise,
                 collided=xp.zeros(done.shape[0], bool), rng=rng, metrics={}, data=data)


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


def update_hold(hold: Any, dist: Any, cfg: RewardConfig, xp: Any) -> Any:
    """Consecutive steps within the done radius (back to 0 on leaving it)."""
    return xp.where(dist < cfg.done_radius, hold + 1, 0)


def judge(hold: Any, done: Any, dist: Any, prev_dist: Any, collided: Any, active: Any, cfg: RewardConfig,
          xp: Any) -> tuple[Any, Any, dict[str, Any], Any]:
    """The hold rule, done flags and reward of one step: (hold, done, terms, reward)."""
    hold = update_hold(hold, dist, cfg, xp)
    newly_done = active & (hold >= cfg.done_hold_steps)
    terms = reward_lib.reward_terms(dist, prev_dist, collided, newly_done, active, cfg, xp)
    return hold, done | newly_done, terms, reward_lib.total_reward(terms, cfg, xp)


def advance(state: State, q: Any, anchors: Any, tcp: Any, collided: Any, cfg: EnvConfig, xp: Any) -> State:
    """The state after a step: ``q`` was commanded and the physics reached joint ``anchors``
    (2, 6, 3), ``tcp`` (2, 3) and ``collided`` (2,)."""
    active = ~state.done
    dist = xp.linalg.norm(state.task.targets - tcp, axis=-1)
    hold, done, terms, r = judge(state.hold, state.done, dist, state.dist, collided, active, cfg.reward, xp)
    obs = observe(anchors, tcp, state.task.targets, done, xp)
    steps = state.step_count + 1
    terminated = xp.all(done)
    truncated = (steps >= cfg.episode_length) & ~terminated
    return state.replace(q=q, obs=obs, final_obs=obs, reward=r, terms=terms, done=done, was_active=active,
                         terminated=terminated, truncated=truncated, hold=hold, dist=dist, step_count=steps,
                         collided=collided)
