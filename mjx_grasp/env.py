"""The batched MJX reaching environment for both arms (SPEC 3).

Playground-style and purely functional: ``env.reset(key) -> State`` and
``env.step(state, action) -> State``, both jittable and vmappable; a step auto-resets an
episode that ended, keeping the last observation before the reset in ``State.final_obs``.

Physics: ``kinematic`` (default) sets the joint angles and runs MJX kinematics and collision
detection on the scene's filtered pairs; ``dynamic`` drives position actuators through
``mjx.step`` substeps. bench/env_throughput.py measures the kinematic path.
"""

from __future__ import annotations

from typing import Any

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
from flax import struct
from mujoco import mjx

from mjx_grasp import kinematics, reward as reward_lib, scene as scene_lib, tasks
from mjx_grasp.config import EnvConfig, SceneConfig

from mjx_grasp.observation import N_AGENTS, OBS_SIZE, observe


# fields of mjx.Data that the physics reads from the previous step (everything else it rewrites)
_CARRIED = ("time", "qpos", "qvel", "act", "ctrl", "mocap_pos", "mocap_quat", "qacc_warmstart")


@struct.dataclass
class State:
    """One environment; every field gets a leading batch axis under vmap.

    After an auto-reset ``data`` holds the new episode's joint angles and coal lumps; its
    derived fields (body positions, contacts) are those of the last step until the next one."""

    data: mjx.Data
    q: jax.Array  # (2, 6) commanded joint angles (tool-down constraint applied); the dynamic
    #               physics tracks them with position actuators, the kinematic one sets them
    obs: jax.Array  # (2, 22) observation at the start of the next step
    final_obs: jax.Array  # (2, 22) observation reached by the last step, before any auto-reset
    reward: jax.Array  # (2,) reward of the last step
    done: jax.Array  # (2,) agent done (target held 50 steps): terminal for that agent
    was_active: jax.Array  # (2,) the agent had a live target during the last step
    terminated: jax.Array  # () every targeted agent is done
    truncated: jax.Array  # () the step limit ended the episode
    task: tasks.Task
    hold: jax.Array  # (2,) consecutive steps within the done radius
    dist: jax.Array  # (2,) |target - TCP|
    step_count: jax.Array  # () steps taken in this episode
    step_size: jax.Array  # () rad per unit action (the trainer's schedule sets it)
    action_noise: jax.Array  # () sigma of Gaussian noise on the executed action (robustness tests)
    collided: jax.Array  # (2,) collision in the last step
    rng: jax.Array
    metrics: dict[str, jax.Array]  # finished-episode statistics of the last step


class ReachEnv:
    """Holds the static parts (models, index arrays, configs); its methods are pure."""

    def __init__(self, env: EnvConfig = EnvConfig(), scene: SceneConfig = SceneConfig(),
                 model: mujoco.MjModel | None = None) -> None:
        env.validate()
        self.cfg, self.scene = env, scene
        self.mj_model = model if model is not None else scene_lib.load_reach_model()
        self.index = scene_lib.SceneIndex.of(self.mj_model)
        # this process's own device: under jax.distributed the default could be another host's
        self.device = jax.local_devices()[0]
        self.mjx_model = mjx.put_model(self.mj_model, device=self.device)
        self.home_q = np.tile(kinematics.apply_tool_down(np.array(env.home_pose)), (N_AGENTS, 1))
        d = mujoco.MjData(self.mj_model)
        mujoco.mj_resetDataKeyframe(self.mj_model, d, 0)
        d.qpos[self.index.arm_qpos.ravel()] = self.home_q.ravel()
        d.ctrl[self.index.arm_act.ravel()] = self.home_q.ravel()
        mujoco.mj_forward(self.mj_model, d)
        self.home_anchors = d.xanchor[self.index.arm_joint_ids].copy()  # (2, 6, 3)
        self.home_tcp = d.site_xpos[self.index.tcp_site].copy()  # (2, 3)
        self._home_data = mjx.put_data(self.mj_model, d, device=self.device)
        self._home_data = jax.jit(lambda d: mjx.collision(self.mjx_model, mjx.kinematics(self.mjx_model, d)))(self._home_data)
        # which contact slots belong to which arm (slots are fixed by the static pair list)
        slot_geoms = np.asarray(self._home_data._impl.contact.geom)
        arm_of = self.index.geom_arm
        self.slot_agent = np.stack([(arm_of[slot_geoms[:, 0]] == a) | (arm_of[slot_geoms[:, 1]] == a)
                                    for a in range(N_AGENTS)])  # (2, ncon)
        self.q_low = np.asarray(kinematics.JOINT_LIMITS[:, 0])
        self.q_high = np.asarray(kinematics.JOINT_LIMITS[:, 1])

    # ----------------------------------------------------------------------- helpers ----
    def _read(self, data: mjx.Data) -> tuple[jax.Array, jax.Array, jax.Array]:
        anchors = data.xanchor[self.index.arm_joint_ids]
        tcp = data.site_xpos[self.index.tcp_site]
        dist = data._impl.contact.dist
        collided = jnp.any(jnp.asarray(self.slot_agent) & (dist < 0)[None, :], axis=-1)
        return anchors, tcp, collided

    def _fresh(self, k_task: jax.Array, k_next: jax.Array, step_size: jax.Array, mode: Any = -1) -> State:
        """A new episode at the home pose; the home pose's kinematics is precomputed.
        ``k_task`` draws the task, ``k_next`` becomes the episode's own random stream."""
        task = tasks.sample_task(k_task, self.scene, self.cfg, mode)
        data = self._home_data.replace(mocap_pos=self._home_data.mocap_pos.at[self.index.coal_mocap].set(task.coal_pos),
                                       mocap_quat=self._home_data.mocap_quat.at[self.index.coal_mocap].set(task.coal_quat))
        done = ~task.has_target  # an idle arm is done from the start and holds its home pose
        tcp = jnp.asarray(self.home_tcp, jnp.float32)
        obs = observe(jnp.asarray(self.home_anchors, jnp.float32), tcp, task.targets, done, jnp)
        dist = jnp.linalg.norm(task.targets - tcp, axis=-1)
        zero2 = jnp.zeros(N_AGENTS)
        return State(data=data, q=jnp.asarray(self.home_q), obs=obs, final_obs=obs, reward=zero2, done=done,
                     was_active=jnp.zeros(N_AGENTS, bool), terminated=jnp.array(False), truncated=jnp.array(False),
                     task=task, hold=jnp.zeros(N_AGENTS, jnp.int32), dist=dist, step_count=jnp.array(0, jnp.int32),
                     step_size=jnp.asarray(step_size, jnp.float32),
                     action_noise=jnp.asarray(self.cfg.action_noise, jnp.float32),
                     collided=jnp.zeros(N_AGENTS, bool), rng=k_next,
                     metrics=self._empty_metrics())

    @staticmethod
    def _empty_metrics() -> dict[str, jax.Array]:
        return {"episode_return": jnp.zeros(N_AGENTS), "running_return": jnp.zeros(N_AGENTS),
                "episode_done": jnp.array(False), "episode_success": jnp.array(False),
                "episode_steps": jnp.array(0, jnp.int32), "episode_mode": jnp.array(0, jnp.int32),
                "episode_collisions": jnp.zeros(N_AGENTS, jnp.int32), "running_collisions": jnp.zeros(N_AGENTS, jnp.int32)}

    # ------------------------------------------------------------------------ public ----
    def reset(self, key: jax.Array, mode: Any = -1) -> State:
        """A new episode; ``mode`` tasks.SINGLE or tasks.DUAL, or -1 for the training mix."""
        k_task, k_next = jax.random.split(key)
        return self._fresh(k_task, k_next, jnp.asarray(self.cfg.step_size, jnp.float32), mode)

    def physics(self, data: mjx.Data, q: jax.Array) -> mjx.Data:
        """Move the arms to joint angles ``q`` (2, 6) and run kinematics + collision."""
        qpos_idx = jnp.asarray(self.index.arm_qpos.ravel())
        if self.cfg.physics == "kinematic":
            data = data.replace(qpos=data.qpos.at[qpos_idx].set(q.ravel()))
            return mjx.collision(self.mjx_model, mjx.kinematics(self.mjx_model, data))
        data = data.replace(ctrl=data.ctrl.at[jnp.asarray(self.index.arm_act.ravel())].set(q.ravel()))
        data = jax.lax.fori_loop(0, self.cfg.dynamic_substeps, lambda _, d: mjx.step(self.mjx_model, d), data)
        return mjx.collision(self.mjx_model, mjx.kinematics(self.mjx_model, data))

    def step(self, state: State, action: jax.Array) -> State:
        cfg, rcfg = self.cfg, self.cfg.reward
        # one split for the whole step, auto-reset included (each PRNG call is compile time)
        k_noise, k_task, k_episode, k_next = jax.random.split(state.rng, 4)
        a = jnp.clip(action, cfg.action_low, cfg.action_high)
        a = a + state.action_noise * jax.random.normal(k_noise, a.shape)
        active = ~state.done
        q_new = jnp.clip(state.q + state.step_size * a, self.q_low, self.q_high)
        q_new = kinematics.apply_tool_down(q_new, jnp)
        q_new = jnp.where(active[:, None], q_new, state.q)  # done agents hold still
        data = self.physics(state.data, q_new)
        anchors, tcp, collided = self._read(data)
        dist = jnp.linalg.norm(state.task.targets - tcp, axis=-1)
        hold = reward_lib.update_hold(state.hold, dist, rcfg, jnp)
        newly_done = active & (hold >= rcfg.done_hold_steps)
        done = state.done | newly_done
        r = reward_lib.reward(dist, state.dist, collided, newly_done, active, rcfg, jnp)
        obs = observe(anchors, tcp, state.task.targets, done, jnp)
        steps = state.step_count + 1
        terminated = jnp.all(done)
        truncated = (steps >= cfg.episode_length) & ~terminated
        ended = terminated | truncated
        m = state.metrics
        ret = m["running_return"] + r
        cols = m["running_collisions"] + collided.astype(jnp.int32)
        metrics = {"episode_return": jnp.where(ended, ret, m["episode_return"]),
                   "running_return": jnp.where(ended, 0.0, ret),
                   "episode_done": ended, "episode_success": terminated,
                   "episode_steps": steps, "episode_mode": state.task.mode,
                   "episode_collisions": jnp.where(ended, cols, m["episode_collisions"]),
                   "running_collisions": jnp.where(ended, 0, cols)}
        stepped = State(data=data, q=q_new, obs=obs, final_obs=obs, reward=r, done=done, was_active=active,
                        terminated=terminated, truncated=truncated, task=state.task, hold=hold, dist=dist,
                        step_count=steps, step_size=state.step_size, action_noise=state.action_noise,
                        collided=collided, rng=k_next, metrics=metrics)
        fresh = self._fresh(k_task, k_episode, state.step_size).replace(action_noise=state.action_noise)
        # auto-reset: the new episode's fields, but this step's outcome (reward, flags, final_obs)
        fresh = fresh.replace(final_obs=obs, reward=r, was_active=active, terminated=terminated, truncated=truncated,
                              collided=collided, metrics=metrics)
        pick = lambda f, s: jnp.where(ended, f, s)  # noqa: E731
        # Of mjx.Data only the fields that carry state from step to step are reset; the rest
        # (positions, contacts, ...) is derived and recomputed by the next step's physics.
        data = stepped.data.replace(**{k: pick(getattr(fresh.data, k), getattr(stepped.data, k)) for k in _CARRIED})
        out = jax.tree_util.tree_map(pick, fresh.replace(data=None), stepped.replace(data=None))
        return out.replace(data=data)

    # ------------------------------------------------------------------- conveniences ----
    @staticmethod
    def global_state(obs: jax.Array) -> jax.Array:
        """The critics' 44-float global state: both agents' observations (..., 2, 22) -> (..., 44)."""
        return obs.reshape(*obs.shape[:-2], N_AGENTS * OBS_SIZE)

    def rollout(self, state: State, actions: jax.Array) -> tuple[State, State]:
        """Step through ``actions`` (T, 2, 6) with lax.scan; returns the last state and all states."""
        def body(s, a):
            s = self.step(s, a)
            return s, s
        return jax.lax.scan(body, state, actions)
