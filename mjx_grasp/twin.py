"""The classic-MuJoCo twin of the reaching environment (numpy, one world, no JAX in the step).

It shares the constraint (``kinematics.apply_tool_down``) and the reward (``reward.reward``)
with the MJX environment, and takes its tasks from the same sampler, so the same task and the
same actions give the same observations and rewards (tests/test_env.py checks it). The replay
of trained policies in classic MuJoCo builds on it.
"""

from __future__ import annotations

from dataclasses import dataclass

import mujoco
import numpy as np

from mjx_grasp import kinematics, reward as reward_lib, scene as scene_lib
from mjx_grasp.config import EnvConfig, SceneConfig
from mjx_grasp.observation import N_AGENTS, observe


@dataclass
class TwinStep:
    obs: np.ndarray  # (2, 22)
    reward: np.ndarray  # (2,)
    done: np.ndarray  # (2,)
    collided: np.ndarray  # (2,)
    terminated: bool
    truncated: bool
    dist: np.ndarray  # (2,)


class ClassicReachEnv:
    def __init__(self, env: EnvConfig = EnvConfig(), scene: SceneConfig = SceneConfig(),
                 model: mujoco.MjModel | None = None) -> None:
        env.validate()
        self.cfg, self.scene = env, scene
        self.model = model if model is not None else scene_lib.load_reach_model()
        self.data = mujoco.MjData(self.model)
        self.index = scene_lib.SceneIndex.of(self.model)
        self.home_q = np.tile(kinematics.apply_tool_down(np.array(env.home_pose)), (N_AGENTS, 1))
        self.step_size = env.step_size
        self.rng = np.random.default_rng(0)

    def _observe(self) -> np.ndarray:
        d = self.data
        return observe(d.xanchor[self.index.arm_joint_ids], d.site_xpos[self.index.tcp_site], self.targets, self.done, np)

    def _collisions(self) -> np.ndarray:
        out = np.zeros(N_AGENTS, bool)
        arm_of = self.index.geom_arm
        for c in self.data.contact[: self.data.ncon]:
            if c.dist < 0:
                for g in (c.geom1, c.geom2):
                    if arm_of[g] >= 0:
                        out[arm_of[g]] = True
        return out

    def _kinematics(self) -> None:
        d = self.data
        d.qpos[self.index.arm_qpos.ravel()] = self.q.ravel()
        mujoco.mj_kinematics(self.model, d)
        mujoco.mj_collision(self.model, d)

    def reset(self, task) -> np.ndarray:
        """Start an episode on ``task`` (a ``tasks.Task`` of numpy arrays)."""
        self.task = task
        mujoco.mj_resetDataKeyframe(self.model, self.data, 0)
        self.data.mocap_pos[self.index.coal_mocap] = np.asarray(task.coal_pos)
        self.data.mocap_quat[self.index.coal_mocap] = np.asarray(task.coal_quat)
        self.targets = np.asarray(task.targets, dtype=float)
        self.done = ~np.asarray(task.has_target, bool)
        self.q = self.home_q.copy()
        self.hold = np.zeros(N_AGENTS, int)
        self.steps = 0
        self._kinematics()
        self.dist = np.linalg.norm(self.targets - self.data.site_xpos[self.index.tcp_site], axis=-1)
        return self._observe()

    def step(self, action: np.ndarray, noise: np.ndarray | None = None) -> TwinStep:
        cfg, rcfg = self.cfg, self.cfg.reward
        a = np.clip(np.asarray(action, float), cfg.action_low, cfg.action_high)
        if noise is not None:
            a = a + noise
        active = ~self.done
        q_new = np.clip(self.q + self.step_size * a, kinematics.JOINT_LIMITS[:, 0], kinematics.JOINT_LIMITS[:, 1])
        q_new = kinematics.apply_tool_down(q_new)
        self.q = np.where(active[:, None], q_new, self.q)
        self._kinematics()
        collided = self._collisions()
        dist = np.linalg.norm(self.targets - self.data.site_xpos[self.index.tcp_site], axis=-1)
        self.hold = reward_lib.update_hold(self.hold, dist, rcfg, np)
        newly_done = active & (self.hold >= rcfg.done_hold_steps)
        r = reward_lib.reward(dist, self.dist, collided, newly_done, active, rcfg, np)
        self.done = self.done | newly_done
        self.dist = dist
        self.steps += 1
        terminated = bool(np.all(self.done))
        truncated = self.steps >= cfg.episode_length and not terminated
        return TwinStep(obs=self._observe(), reward=r, done=self.done.copy(), collided=collided,
                        terminated=terminated, truncated=truncated, dist=dist)
