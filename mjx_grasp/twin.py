"""The classic-MuJoCo twin of the reaching environment (numpy, one world, no JAX in the step).

Same interface and same rules as the MJX environment: ``reset(key, mode) -> State``,
``reset_to_task(task, key) -> State`` and ``step(state, action) -> State``, with the step's
rules from ``mjx_grasp.reach`` and tasks from the same sampler, so the same key and the same
actions give the same observations and rewards (tests/test_env.py checks it). The state is
numpy arrays; the ``MjData`` is a workspace that each step rewrites from the state.
"""

from __future__ import annotations

import jax
import mujoco
import numpy as np

from mjx_grasp import compiling, kinematics, reach, reach_tasks
from mjx_grasp import reward as reward_lib
from mjx_grasp import scene as scene_lib
from mjx_grasp.config import EnvConfig, SceneConfig
from mjx_grasp.observation import N_AGENTS
from mjx_grasp.reach import State

LEVELS_STREAM, STEP_STREAM, BELT_STREAM = 1, 2, 3  # the numpy generators' seeds: the episode's stream plus these


class ClassicReachEnv:
    def __init__(self, env: EnvConfig = EnvConfig(), scene: SceneConfig = SceneConfig(),
                 model: mujoco.MjModel | None = None) -> None:
        env.validate()
        self.cfg, self.scene = env, scene
        self.model = model if model is not None else scene_lib.load_reach_model()
        self.data = mujoco.MjData(self.model)
        self.index = scene_lib.SceneIndex.of(self.model)
        self.home_q = np.tile(kinematics.apply_tool_down(np.array(env.home_pose)), (N_AGENTS, 1))
        self._sample = compiling.jit(lambda key, mode: reach_tasks.sample_task(key, scene, env, mode))
        self._sample_mix = compiling.jit(lambda key: reach_tasks.sample_task(key, scene, env))

    @property
    def term_names(self) -> tuple[str, ...]:
        return reward_lib.term_names(self.cfg.reward)

    # -------------------------------------------------------------------------- physics ----
    def _collisions(self) -> np.ndarray:
        out = np.zeros(N_AGENTS, bool)
        arm_of = self.index.geom_arm
        for c in self.data.contact[: self.data.ncon]:
            if c.dist < 0:
                for g in (c.geom1, c.geom2):
                    if arm_of[g] >= 0:
                        out[arm_of[g]] = True
        return out

    def physics(self, task: reach_tasks.Task, q: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Pose the arms at ``q`` among ``task``'s coal: joint anchors, TCPs, collision flags."""
        d = self.data
        d.mocap_pos[self.index.coal_mocap] = task.coal_pos
        d.mocap_quat[self.index.coal_mocap] = task.coal_quat
        d.qpos[self.index.arm_qpos.ravel()] = q.ravel()
        mujoco.mj_kinematics(self.model, d)
        mujoco.mj_collision(self.model, d)
        return d.xanchor[self.index.arm_joint_ids].copy(), d.site_xpos[self.index.tcp_site].copy(), self._collisions()

    # --------------------------------------------------------------------------- public ----
    def sample_task(self, key: jax.Array, mode: int | None = None) -> reach_tasks.Task:
        """The MJX environment's task for the same key and mode, as numpy arrays."""
        return reach_tasks.to_numpy(self._sample_mix(key) if mode is None else self._sample(key, mode))

    def reset_to_task(self, task: reach_tasks.Task, key: jax.Array | np.ndarray, step_size: float | None = None,
                      spec: reach.Spec | None = None) -> State:
        """An episode on ``task`` (numpy arrays); ``key`` seeds its disturbances, drawn from the
        config's ranges or fixed by ``spec``."""
        task = reach_tasks.to_numpy(task)
        mujoco.mj_resetDataKeyframe(self.model, self.data, 0)
        step = self.cfg.step_size if step_size is None else step_size
        stream = np.asarray(jax.random.key_data(key), np.uint32)
        draw = np.random.default_rng([*stream.tolist(), LEVELS_STREAM])
        u, z = draw.uniform(size=4), draw.standard_normal((2, N_AGENTS, 3))
        levels = reach.draw_levels(reach.Noise(levels=u[:3], offset=z[0], delay=u[3]), self.cfg.disturbance, spec, np)
        belt, entered = None, None
        if reach.belt_moves(self.cfg):
            belt = reach.draw_belt(np.random.default_rng([*stream.tolist(), BELT_STREAM]).uniform(), self.cfg, spec, np)
            task, entered = reach.upstream(task, belt, self.cfg, self.scene, np)
        anchors, tcp, _ = self.physics(task, self.home_q)  # the coal where the episode starts
        state = reach.initial_state(self.home_q.copy(), anchors, tcp, task, float(step), levels, z[1], stream,
                                    self.term_names, np, belt=belt, cfg=self.cfg)
        return state if entered is None else state.replace(entered=entered)

    def reset(self, key: jax.Array, mode: int | None = None, spec: reach.Spec | None = None) -> State:
        """The MJX environment's first task for the same key and mode, in numpy."""
        k_task, k_stream = jax.random.split(key)
        return self.reset_to_task(self.sample_task(k_task, mode), k_stream, spec=spec)

    def step(self, state: State, action: np.ndarray) -> State:
        """One step; the episode's stream and the step number fix its random numbers."""
        noise, z_target = None, np.zeros((N_AGENTS, 3))
        if state.levels.action_noise > 0 or state.levels.target_noise > 0:  # seeding a generator costs time
            draw = np.random.default_rng([*state.rng.tolist(), int(state.step_count), STEP_STREAM])
            z_action, z_target = draw.standard_normal(np.shape(action)), draw.standard_normal((N_AGENTS, 3))
            noise = state.levels.action_noise * z_action if state.levels.action_noise > 0 else None
        q, pending = reach.disturbed_command(state, np.asarray(action, float), noise, self.cfg, np)
        task, q, out_of_area, entered = reach.belt_step(state, q, self.cfg, self.scene, np)
        anchors, tcp, collided = self.physics(task, q)
        return reach.advance(state.replace(task=task, pending=pending), q, anchors, tcp, collided, z_target, self.cfg,
                             np, out_of_area).replace(entered=entered)
