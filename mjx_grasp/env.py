"""The batched MJX reaching environment for both arms (SPEC 3).

Playground-style and purely functional: ``env.reset(key, mode) -> State`` and
``env.step(state, action) -> State``, both jittable and vmappable. The step's rules are those
of ``mjx_grasp.reach`` (shared with the classic twin and the pick and place); this module adds the MJX
physics. ``wrappers.AutoReset`` starts a new episode when one ends.

Physics: ``kinematic`` (default) sets the joint angles and runs MJX kinematics and collision
detection on the scene's filtered pairs; ``dynamic`` drives position actuators through
``mjx.step`` substeps. bench/env_throughput.py measures the kinematic path.
"""

from __future__ import annotations

import copy
import dataclasses
from typing import NamedTuple

import jax
import jax.numpy as jnp
import mujoco
import numpy as np

from mjx_grasp import compiling, kinematics, reach, reach_tasks
from mjx_grasp import reward as reward_lib
from mjx_grasp import scene as scene_lib
from mjx_grasp.config import EnvConfig, SceneConfig
from mjx_grasp.mjx_quiet import mjx
from mjx_grasp.observation import N_AGENTS
from mjx_grasp.reach import State

# fields of mjx.Data that the physics reads from the previous step (everything else it rewrites)
CARRIED_DATA_FIELDS = ("time", "qpos", "qvel", "act", "ctrl", "mocap_pos", "mocap_quat", "qacc_warmstart")


def carried_only(new: State, old: State) -> State:
    """``new`` whose MJX data keeps, of ``new``, only the fields the next step reads
    (``CARRIED_DATA_FIELDS``) and the rest, derived and recomputed by every step, as in ``old``.
    In a scan that carries the state, XLA then drops what no step reads (most of the contacts'
    fields, the bodies' frames): a smaller program to compile and run, the same bits otherwise
    (docs/benchmarks.md, "Start-up").
    The derived fields of the result are stale: read them from a state ``step`` returned."""
    return new.replace(data=old.data.replace(**{k: getattr(new.data, k) for k in CARRIED_DATA_FIELDS}))


# fold_in constants of the disturbance draws (off the episode's stream and the step's noise key)
LEVELS_STREAM, OFFSET_STREAM, BELT_STREAM, TARGET_STREAM = 1, 2, 3, 1


class StepKeys(NamedTuple):
    """The keys one step splits its state's key into; a reset at the step's end (the
    ``wrappers.AutoReset``) takes its keys from the same split."""

    noise: jax.Array
    reset_task: jax.Array
    reset_stream: jax.Array
    next: jax.Array


def contact_slot_geoms(mj_model: mujoco.MjModel, mjx_model: mjx.Model, data: mjx.Data) -> np.ndarray:
    """The geom pair (ncon, 2) of each of ``mjx.collision``'s contact slots, which its static
    pair list fixes: read from that list (the order ``collision`` lays the slots out in:
    condims ascending, each collision function's contacts repeated per pair) in milliseconds,
    instead of tracing the collision (2-3 s). With a broad phase or a contact cap set in the
    model the slots are chosen at run time, and a program that returns them is run instead.
    ``tests/test_env.py`` holds the two ways equal."""
    from mujoco.mjx._src import collision_driver

    if any(collision_driver._numeric(mj_model, name) > -1 for name in ("max_geom_pairs", "max_contact_points")):
        return traced_slot_geoms(mjx_model, data)
    by_condim: dict[int, list[np.ndarray]] = {}
    for key, pairs in collision_driver._geom_groups(mj_model).items():
        ncon = collision_driver._COLLISION_FUNC[key.types].ncon
        by_condim.setdefault(int(key.condim), []).append(np.repeat(np.asarray(pairs)[:, :2], ncon, axis=0))
    return np.concatenate([g for condim in sorted(by_condim) for g in by_condim[condim]]).astype(np.int32)


def traced_slot_geoms(mjx_model: mjx.Model, data: mjx.Data) -> np.ndarray:
    """The slots' geom pairs as ``mjx.collision`` returns them (a program of its geoms alone)."""
    return np.asarray(compiling.jit(lambda d: mjx.collision(mjx_model, d)._impl.contact.geom)(data))


class ReachEnv:
    """Holds the static parts (models, index arrays, configs); its methods are pure."""

    def __init__(self, env: EnvConfig = EnvConfig(), scene: SceneConfig = SceneConfig(),
                 model: mujoco.MjModel | None = None) -> None:
        env.validate()
        self.cfg, self.scene = env, scene
        self.default_model = model is None  # the scene of the package's own MJCF, all its config says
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
        # the home pose's kinematics are MuJoCo's own (mj_forward above, carried by put_data); its
        # contacts are never read before a step collides again (compiling kinematics + collision
        # for them took 19 s of every cold start)
        self._home_data = mjx.put_data(self.mj_model, d, device=self.device)
        slot_geoms = contact_slot_geoms(self.mj_model, self.mjx_model, self._home_data)
        arm_of = self.index.geom_arm
        self.slot_agent = np.stack([(arm_of[slot_geoms[:, 0]] == a) | (arm_of[slot_geoms[:, 1]] == a)
                                    for a in range(N_AGENTS)])  # (2, ncon)

    def truncated_at(self, steps: int) -> ReachEnv:
        """This env with its episodes truncated after ``steps`` steps; the models and the home
        pose's precomputed data are shared, not built again."""
        out = copy.copy(self)
        out.cfg = dataclasses.replace(self.cfg, episode_length=steps)
        out.cfg.validate()
        return out

    # ------------------------------------------------------------------------ physics ----
    def _read(self, data: mjx.Data) -> tuple[jax.Array, jax.Array, jax.Array]:
        """Joint anchors (2, 6, 3), TCPs (2, 3) and per-arm collision flags (2,)."""
        anchors = data.xanchor[self.index.arm_joint_ids]
        tcp = data.site_xpos[self.index.tcp_site]
        dist = data._impl.contact.dist
        collided = jnp.any(jnp.asarray(self.slot_agent) & (dist < 0)[None, :], axis=-1)
        return anchors, tcp, collided

    def physics(self, data: mjx.Data, q: jax.Array) -> mjx.Data:
        """Move the arms to joint angles ``q`` (2, 6) and run kinematics + collision."""
        qpos_idx = jnp.asarray(self.index.arm_qpos.ravel())
        if self.cfg.physics == "kinematic":
            data = data.replace(qpos=data.qpos.at[qpos_idx].set(q.ravel()))
            return mjx.collision(self.mjx_model, mjx.kinematics(self.mjx_model, data))
        data = data.replace(ctrl=data.ctrl.at[jnp.asarray(self.index.arm_act.ravel())].set(q.ravel()))
        data = jax.lax.fori_loop(0, self.cfg.dynamic_substeps, lambda _, d: mjx.step(self.mjx_model, d), data)
        return mjx.collision(self.mjx_model, mjx.kinematics(self.mjx_model, data))

    # ------------------------------------------------------------------------- public ----
    @property
    def term_names(self) -> tuple[str, ...]:
        return reward_lib.term_names(self.cfg.reward)

    @staticmethod
    def step_keys(rng: jax.Array) -> StepKeys:
        # one split for the whole step, a reset included (each PRNG call is compile time)
        return StepKeys(*jax.random.split(rng, 4))

    def sample_task(self, key: jax.Array, mode: jax.Array | int | None = None) -> reach_tasks.Task:
        """A task of ``mode`` (Mode.SINGLE or Mode.DUAL), or of the training mix if None."""
        return reach_tasks.sample_task(key, self.scene, self.cfg, mode)

    def reset_to_task(self, task: reach_tasks.Task, key: jax.Array, step_size: jax.Array | float | None = None,
                      spec: reach.Spec | None = None, disturbed: jax.Array | bool = True,
                      belt_cap: jax.Array | float = 1.0) -> State:
        """An episode on ``task`` at the home pose (whose kinematics is precomputed); ``key``
        becomes the episode's random stream. Its disturbances are drawn from the config's
        ranges, or fixed by ``spec``; none at all where ``disturbed`` is False. Its belt speed
        is drawn from the first ``belt_cap`` of the configured range (the curriculum)."""
        data = self._home_data.replace(mocap_pos=self._home_data.mocap_pos.at[self.index.coal_mocap].set(task.coal_pos),
                                       mocap_quat=self._home_data.mocap_quat.at[self.index.coal_mocap].set(task.coal_quat))
        step = self.cfg.step_size if step_size is None else step_size
        # the disturbance draws use keys folded off the stream, which they leave as it was
        u = jax.random.uniform(jax.random.fold_in(key, LEVELS_STREAM), (4,))
        z = jax.random.normal(jax.random.fold_in(key, OFFSET_STREAM), (2, N_AGENTS, 3))
        levels = reach.draw_levels(reach.Noise(levels=u[:3], offset=z[0], delay=u[3]), self.cfg.disturbance, spec, jnp)
        levels = reach.gate(levels, disturbed, jnp)  # before the first observation, which carries them
        belt, entered = None, None
        if reach.belt_moves(self.cfg):  # a stopped belt draws nothing, so its streams stay as they were
            belt = reach.draw_belt(jax.random.uniform(jax.random.fold_in(key, BELT_STREAM)), self.cfg, spec, jnp, belt_cap)
            task, entered = reach.upstream(task, belt, self.cfg, self.scene, jnp)
            data = data.replace(mocap_pos=data.mocap_pos.at[self.index.coal_mocap].set(task.coal_pos))
        state = reach.initial_state(jnp.asarray(self.home_q), jnp.asarray(self.home_anchors, jnp.float32),
                                    jnp.asarray(self.home_tcp, jnp.float32), task, jnp.asarray(step, jnp.float32),
                                    levels, z[1], key, self.term_names, jnp, data, belt, self.cfg)
        if entered is not None:
            state = state.replace(entered=entered)
        return state.replace(disturbed=jnp.asarray(disturbed), belt_cap=jnp.asarray(belt_cap, jnp.float32))

    def reset(self, key: jax.Array, mode: jax.Array | int | None = None, spec: reach.Spec | None = None,
              disturbed: jax.Array | bool = True, belt_cap: jax.Array | float = 1.0) -> State:
        """A new episode of ``mode`` (Mode.SINGLE or Mode.DUAL), or of the training mix if None;
        ``spec`` fixes its disturbances (else drawn from the config's ranges; none if not
        ``disturbed``) and its belt speed (else drawn from the range's first ``belt_cap``)."""
        k_task, k_stream = jax.random.split(key)
        return self.reset_to_task(self.sample_task(k_task, mode), k_stream, spec=spec, disturbed=disturbed,
                                  belt_cap=belt_cap)

    def step(self, state: State, action: jax.Array) -> State:
        """One step of the reaching MDP (no reset: see ``wrappers.AutoReset``)."""
        return self.step_with_keys(state, action, self.step_keys(state.rng))

    def step_with_keys(self, state: State, action: jax.Array, keys: StepKeys) -> State:
        """``step`` with the keys of ``step_keys(state.rng)`` already split (a wrapper that
        also resets uses the same split)."""
        noise = state.levels.action_noise * jax.random.normal(keys.noise, action.shape)
        z_target = jax.random.normal(jax.random.fold_in(keys.noise, TARGET_STREAM), (N_AGENTS, 3))
        q, pending = reach.disturbed_command(state, action, noise, self.cfg, jnp)
        task, q, out_of_area, entered = reach.belt_step(state, q, self.cfg, self.scene, jnp)
        data = state.data
        if reach.belt_moves(self.cfg):  # the coal rode the belt too
            data = data.replace(mocap_pos=data.mocap_pos.at[self.index.coal_mocap].set(task.coal_pos))
        data = self.physics(data, q)
        anchors, tcp, collided = self._read(data)
        return reach.advance(state.replace(task=task, pending=pending), q, anchors, tcp, collided, z_target, self.cfg,
                             jnp, out_of_area).replace(data=data, rng=keys.next, entered=entered)
