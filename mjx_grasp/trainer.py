"""The compiled training iteration and the jitted evaluation of the actors.

An iteration is two programs called one after the other, with no transfer to the host:
``collect`` steps N envs K times (scan) and adds the transitions to the replay, ``learn`` runs
U updates (scan) on it. Two, because they compile side by side on two cores (the rollout's MJX
kinematics and collision are most of the compile); their results are those of one program.

With ``num_devices`` > 1 both run data parallel under ``jax.shard_map``.
"""

from __future__ import annotations

import concurrent.futures
import dataclasses
import functools
import threading
from collections.abc import Callable
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

from mjx_grasp import compiling, program_cache
from mjx_grasp.agents import AgentState, MultiAgentTD3, Transition
from mjx_grasp.config import TrainConfig
from mjx_grasp.distributed import DATA_AXIS, commit, place, to_host
from mjx_grasp.env import ReachEnv, carried_only
from mjx_grasp.errors import TrainingError  # noqa: F401 - raised here, re-exported
from mjx_grasp.evaluation import evaluate_actor
from mjx_grasp.modes import Mode
from mjx_grasp.observation import ACT_SIZE, DONE_INDEX, N_AGENTS, obs_size
from mjx_grasp.reach import Spec, State
from mjx_grasp.replay import PrioritizedReplay, ReplayState, UniformReplay, beta_schedule
from mjx_grasp.wrappers import AutoReset


@struct.dataclass
class TrainState:
    agent: AgentState
    replay: ReplayState
    env: State
    rng: jax.Array
    env_steps: jax.Array  # () int32
    iteration: jax.Array  # () int32
    frames_sampled: jax.Array  # () float32, for the PER beta schedule


def belt_cap(cfg: TrainConfig, env_steps: jax.Array) -> jax.Array:
    """How much of the belt-speed range new episodes draw from after ``env_steps`` (the
    curriculum: a stopped belt's reach first, then faster belts, linearly over ``cfg.belt_ramp``)."""
    start, end = cfg.belt_ramp
    frac = jnp.asarray(env_steps).astype(jnp.float32) / cfg.total_env_steps
    if end <= start:
        return jnp.where(frac >= start, 1.0, 0.0).astype(jnp.float32)
    return jnp.clip((frac - start) / (end - start), 0.0, 1.0).astype(jnp.float32)


def schedules(cfg: TrainConfig, env_steps: jax.Array) -> tuple[jax.Array, jax.Array]:
    """Exploration sigma and joint step size after ``env_steps``: the sigma decays linearly over
    ``cfg.schedule_steps`` and the step size switches at its ``step_size_switch``; both hold after it."""
    frac = jnp.clip(jnp.asarray(env_steps).astype(jnp.float32) / cfg.schedule_steps, 0.0, 1.0)
    n0, n1 = cfg.explore_noise
    s0, s1 = cfg.step_size_schedule
    return n0 + frac * (n1 - n0), jnp.where(frac < cfg.step_size_switch, s0, s1)


def to_transition(state: State, action: jax.Array, stepped: State) -> Transition:
    """The replay's record of the step from ``state`` (``stepped``: AutoReset's result):
    terminal for an agent whose task ended in it (the done flag of its final observation,
    held or missed), not for one the step limit cut off."""
    newly = stepped.was_active & ~state.done & (stepped.final_obs[..., DONE_INDEX] > 0.5)
    return Transition(obs=state.obs, action=action, reward=stepped.reward, next_obs=stepped.final_obs, terminal=newly,
                      truncated=stepped.truncated, active=stepped.was_active)


class Trainer:
    """The compiled parts of a training run.

    With ``cfg.num_devices`` = D > 1 the iteration is data parallel over a 1-D mesh of the
    first D devices (all processes' devices under ``jax.distributed``): each device steps
    num_envs / D environments, keeps its own replay of capacity / D, samples batch_size / D
    per update, and the update sums gradients across the devices (``MultiAgentTD3``), so the
    parameters stay identical everywhere. One device is the plain jitted path."""

    def __init__(self, cfg: TrainConfig) -> None:
        cfg.validate()
        self.cfg = cfg
        self.n_dev = cfg.num_devices
        # training draws only the config's disturbances (its evaluation: action noise alone), so
        # the estimator's identities for the others stay out of the step
        self.reach_env = ReachEnv(dataclasses.replace(cfg.env, estimator=cfg.env.estimator.needed(cfg.env.disturbance)))
        # training's episodes may be shorter than the evaluation's (cfg.train_episode_length)
        self.env = AutoReset(self.reach_env.truncated_at(cfg.training_episode_steps))
        buf_cls = PrioritizedReplay if cfg.agent.per else UniformReplay
        self.replay = buf_cls(cfg.replay_capacity // self.n_dev, alpha=cfg.agent.per_alpha, eps=cfg.agent.per_eps)
        self.local_batch = cfg.agent.batch_size // self.n_dev
        if self.n_dev == 1:
            self.mesh = None
            self.agent = MultiAgentTD3(cfg.agent, obs_size=obs_size(cfg.env.observe_belt))
            jit_part = lambda fn: compiling.jit(fn, donate_argnums=0)
        else:
            from jax.sharding import Mesh, NamedSharding
            from jax.sharding import PartitionSpec as P

            devices = jax.devices()
            if len(devices) < self.n_dev:
                raise TrainingError(f"--devices {self.n_dev} asked, but JAX sees {len(devices)} device(s)")
            self.mesh = Mesh(np.array(devices[: self.n_dev]), (DATA_AXIS,))
            self.agent = MultiAgentTD3(cfg.agent, axis_name=DATA_AXIS, obs_size=obs_size(cfg.env.observe_belt))
            specs = self.partition_specs()
            # shardings pinned on both sides: left to XLA, the empty MJX fields (shape [n, 0])
            # come out replicated, the second call misses the cache and compiles it all again
            state_sharding = self.sharding_prefix()

            def jit_part(fn: Callable[[TrainState], tuple[TrainState, dict]]) -> Any:
                # check_vma off: the replay size and the learn/skip branch are the same on every
                # device (equal adds), which the type system cannot know
                sharded = jax.shard_map(fn, mesh=self.mesh, in_specs=(specs,),
                                        out_specs=(specs, jax.sharding.PartitionSpec()), check_vma=False)
                return compiling.jit(sharded, donate_argnums=0, in_shardings=(state_sharding,),
                                     out_shardings=(state_sharding, NamedSharding(self.mesh, P())))
        # an iteration is two programs, compiled side by side on two cores (compile_iteration)
        self._parts = {"collect": jit_part(self._collect), "learn": jit_part(self._learn)}
        self._evaluate_at = compiling.jit(self._evaluate)
        # the initial state in one program: run eagerly, each of its primitives compiles on its own
        self._initial_at = compiling.jit(self._initial, once=True)
        self._compiled: dict[Any, Any] = {}
        self._compile_lock = threading.Lock()
        self._iteration_programs: dict[str, concurrent.futures.Future] = {}
        self._iteration_lock = threading.Lock()  # apart from the evaluation's: it is held while that compiles
        # compiles that may wait for a core: the updates' program first, then what callers queue
        self._background = concurrent.futures.ThreadPoolExecutor(1, thread_name_prefix="compile")
        # tracing is Python, one thread at a time: while the rollout (the longest compile) is
        # traced, the other traces wait, then run beside its XLA compile
        self._rollout_traced = threading.Event()
        self._rollout_traced.set()

    def abstract_state(self) -> TrainState:
        """The shapes, dtypes and shardings of ``init()``'s state, without computing it (its
        trace is the one ``init`` compiles): the iteration can compile while the state is made."""
        shapes = self._initial_at.eval_shape(jax.random.PRNGKey(self.cfg.seed))
        if self.mesh is None:
            from jax.sharding import SingleDeviceSharding

            on = SingleDeviceSharding(jax.devices()[0])  # where ``commit`` puts the state
            shardings = jax.tree_util.tree_map(lambda _: on, shapes)
        else:
            shardings = self.shardings(shapes)
        return jax.tree_util.tree_map(lambda x, at: jax.ShapeDtypeStruct(x.shape, x.dtype, sharding=at),
                                      shapes, shardings)

    def compile_iteration(self, ts: TrainState) -> None:
        """Start compiling the iteration's two programs for states shaped like ``ts`` (arrays
        or ``abstract_state()``): the rollout's in a thread of its own, the updates' in the
        background thread. XLA compiles outside the GIL, so on two cores the iteration is ready
        when the larger of them is (the rollout's: MJX's kinematics and collision), not after both."""
        with self._iteration_lock:
            if len(self._iteration_programs) == len(self._parts):
                return
            shapes = jax.tree_util.tree_map(lambda x: jax.ShapeDtypeStruct(x.shape, x.dtype, sharding=x.sharding), ts)
            self._rollout_traced.clear()

            def collect() -> Any:
                return self._program("collect", shapes, traced=self._rollout_traced)

            def learn() -> Any:
                self._rollout_traced.wait()
                return self._program("learn", shapes)

            pool = concurrent.futures.ThreadPoolExecutor(1, thread_name_prefix="compile-collect")
            self._iteration_programs = {"collect": pool.submit(collect), "learn": self._background.submit(learn)}
            pool.shutdown(wait=False)  # its thread ends with this compile

    def _program(self, name: str, shapes: TrainState, traced: threading.Event | None = None) -> Callable[..., Any]:
        """The compiled program ``name`` (collect or learn) for states shaped like ``shapes``;
        ``traced`` is set once it needs the GIL no more. With the compile cache on (one
        device), the program is the one kept on disk (``program_cache``): read back, a warm
        start neither traces nor lowers it (3-4 s for the rollout); else exported now and kept
        for the next. Either way the same exported program runs, so a resumed run computes
        what an uninterrupted one does, whichever process traced it."""
        leaves, tree = jax.tree_util.tree_flatten(shapes)
        what = repr(("Trainer", name, dataclasses.replace(self.cfg, seed=0)))  # the seed only draws the initial state
        path = program_cache.path_for(what, leaves, tree) if self.mesh is None else None
        try:
            if path is None:
                lowered = self._parts[name].lower(shapes)
            else:
                fn = getattr(self, f"_{name}")  # _collect or _learn, what self._parts[name] jits

                def flat(*xs: Any) -> tuple[tuple[jax.Array, ...], dict[str, jax.Array]]:
                    ts, out = fn(jax.tree_util.tree_unflatten(tree, xs))
                    return tuple(jax.tree_util.tree_leaves(ts)), out

                program = program_cache.load(path) or program_cache.save(path, flat, leaves)
                if program is None:  # not exportable after all: traced as without a cache
                    path, lowered = None, self._parts[name].lower(shapes)
                else:
                    lowered = compiling.jit(program.call, donate_argnums=tuple(range(len(leaves)))).lower(*leaves)
        finally:
            if traced is not None:
                traced.set()
        compiled = lowered.compile()
        if path is None:
            return compiled

        def run(ts: TrainState) -> tuple[TrainState, dict[str, jax.Array]]:
            new, out = compiled(*jax.tree_util.tree_leaves(ts))
            return jax.tree_util.tree_unflatten(tree, new), out

        return run

    def in_background(self, fn: Callable[..., Any], *args: Any) -> concurrent.futures.Future:
        """``fn(*args)`` in the background thread once the iteration's programs are compiled
        (another compile then takes no core from the rollout's, the first iteration's wait)."""
        def run() -> Any:
            with self._iteration_lock:
                started = list(self._iteration_programs.values())
            concurrent.futures.wait(started)
            return fn(*args)

        return self._background.submit(run)

    def iterate(self, ts: TrainState) -> tuple[TrainState, dict[str, jax.Array]]:
        """One iteration: N envs stepped K times into the replay, then U updates; no transfer
        to or from the host. Compiles on first use unless ``compile_iteration`` started it."""
        collect, learn = self.iteration_programs(ts)
        ts, stats = collect(ts)
        ts, learned = learn(ts)
        return ts, {**stats, **learned}

    def iteration_programs(self, ts: TrainState) -> tuple[Any, Any]:
        """The iteration's two compiled programs (collect, learn), once they are ready."""
        self.compile_iteration(ts)
        return self._iteration_programs["collect"].result(), self._iteration_programs["learn"].result()

    def compiled_evaluate(self, actor: Any, step_size: Any) -> Callable[[Any, Any], dict[str, jax.Array]]:
        """``evaluate`` with its program compiled ahead of time for arguments shaped like these
        (arrays or ``jax.ShapeDtypeStruct``), once per trainer; callable from any thread."""
        noise = jax.ShapeDtypeStruct((), jnp.float32, sharding=getattr(step_size, "sharding", None))
        leaves = jax.tree_util.tree_leaves((actor, step_size))
        key = (jax.tree_util.tree_structure((actor, step_size)),
               tuple((x.shape, str(x.dtype), x.sharding) for x in leaves))
        with self._compile_lock:
            if key not in self._compiled:
                self._compiled[key] = self._evaluate_at.lower(actor, step_size, noise).compile()
            program = self._compiled[key]
        return functools.partial(self._evaluate_with, program)

    def evaluate(self, actor: Any, step_size: Any) -> dict[str, jax.Array]:
        """The training-time evaluation of ``actor`` (``_evaluate_with``), compiled on first use."""
        return self._evaluate_with(self._evaluate_at, actor, step_size)

    def partition_specs(self) -> TrainState:
        """How each part of the state lies on the mesh: parameters and counters replicated,
        environments, replay slices and random streams split over the data axis."""
        from jax.sharding import PartitionSpec as P

        return TrainState(agent=P(), replay=P(DATA_AXIS), env=P(DATA_AXIS), rng=P(DATA_AXIS), env_steps=P(),
                          iteration=P(), frames_sampled=P())

    def sharding_prefix(self) -> TrainState:
        """One NamedSharding per part of the state (a pytree prefix of it, as jit accepts)."""
        from jax.sharding import NamedSharding

        return jax.tree_util.tree_map(lambda spec: NamedSharding(self.mesh, spec), self.partition_specs(),
                                      is_leaf=lambda x: isinstance(x, jax.sharding.PartitionSpec))

    def shardings(self, ts: TrainState) -> Any:
        """The sharding of every leaf of ``ts``."""
        return jax.tree_util.tree_map(lambda sharding, sub: jax.tree_util.tree_map(lambda _: sharding, sub),
                                      self.sharding_prefix(), ts,
                                      is_leaf=lambda x: isinstance(x, jax.sharding.NamedSharding))

    def put(self, ts: TrainState) -> TrainState:
        """The state on this trainer's device(s), own buffers (the iteration donates them)."""
        return commit(ts) if self.mesh is None else place(ts, self.shardings(ts))

    # ------------------------------------------------------------------------ state ----
    def init(self) -> TrainState:
        """The state before the first iteration, on this trainer's device(s)."""
        self._rollout_traced.wait()
        return self.put(jax.device_get(self._initial_at(jax.random.PRNGKey(self.cfg.seed))))

    def _initial(self, key: jax.Array) -> TrainState:
        k_agent, k_env, k_rng = jax.random.split(key, 3)
        on = self.cfg.disturbance_start <= 0.0  # the curriculum: disturbances from the start or later
        cap0 = belt_cap(self.cfg, 0)
        env_state = jax.vmap(lambda k: self.env.reset(k, disturbed=on, belt_cap=cap0))(
            jax.random.split(k_env, self.cfg.num_envs))
        z2, zo, za = jnp.zeros(N_AGENTS), jnp.zeros((N_AGENTS, self.agent.obs_size)), jnp.zeros((N_AGENTS, ACT_SIZE))
        example = Transition(obs=zo, action=za, reward=z2, next_obs=zo, terminal=jnp.zeros(N_AGENTS, bool),
                             truncated=jnp.zeros((), bool), active=jnp.zeros(N_AGENTS, bool))
        replay = self.replay.init(example)
        if self.n_dev > 1:  # one replay slice and one random stream per device
            replay = jax.tree_util.tree_map(lambda x: jnp.stack([x] * self.n_dev), replay)
            k_rng = jax.random.split(k_rng, self.n_dev)
        return TrainState(agent=self.agent.init(k_agent), replay=replay, env=env_state, rng=k_rng,
                          env_steps=jnp.zeros((), jnp.int32), iteration=jnp.zeros((), jnp.int32),
                          frames_sampled=jnp.zeros((), jnp.float32))

    def disturbed(self, env_steps: jax.Array) -> jax.Array:
        """Whether new episodes draw disturbances yet (the curriculum: the task first, then its errors)."""
        return env_steps.astype(jnp.float32) >= self.cfg.disturbance_start * self.cfg.total_env_steps

    # -------------------------------------------------------------------- iteration ----
    def _local(self, ts: TrainState) -> TrainState:
        """Under shard_map, this device's replay slice and random stream (else ``ts`` itself)."""
        if self.n_dev == 1:
            return ts
        return ts.replace(replay=jax.tree_util.tree_map(lambda x: x[0], ts.replay), rng=ts.rng[0])

    def _shared(self, ts: TrainState) -> TrainState:
        """``_local`` undone: the slice and the stream as this device's block of the global arrays."""
        if self.n_dev == 1:
            return ts
        return ts.replace(replay=jax.tree_util.tree_map(lambda x: x[None], ts.replay), rng=ts.rng[None])

    def _keys(self, ts: TrainState) -> tuple[jax.Array, jax.Array, jax.Array]:
        """The iteration's keys, the rollout's, the updates' and the next iteration's: both
        programs split the same ``ts.rng`` (collect leaves it as it was)."""
        return tuple(jax.random.split(ts.rng, 3))

    def _warm(self, ts: TrainState) -> jax.Array:
        """Whether this iteration still acts at random and learns nothing (the warm-up)."""
        return ts.env_steps < self.cfg.warmup_env_steps

    def _collect(self, ts: TrainState) -> tuple[TrainState, dict[str, jax.Array]]:
        """The iteration's first program: every env stepped ``steps_per_iter`` times with the
        actor and its exploration noise (uniform actions in the warm-up), the transitions added
        to the replay, and the episodes that ended summed up. Under shard_map, one device's
        share (its envs, its replay). The counters and the random stream move on in ``_learn``."""
        cfg = self.cfg
        ts = self._local(ts)
        total = self.agent._across  # sums over the devices (identity on one)
        sigma, step_size = schedules(cfg, ts.env_steps)
        cap = belt_cap(cfg, ts.env_steps)
        k_roll = self._keys(ts)[0]
        env_state = ts.env.replace(step_size=jnp.full_like(ts.env.step_size, step_size),
                                   disturbed=jnp.full_like(ts.env.disturbed, self.disturbed(ts.env_steps)),
                                   belt_cap=jnp.full_like(ts.env.belt_cap, cap))
        warm = self._warm(ts)

        def env_step(s: State, key: jax.Array):
            k_n, k_u = jax.random.split(key)
            a = self.agent.act(ts.agent.actor, s.obs)
            a = jnp.clip(a + sigma * jax.random.normal(k_n, a.shape), -1.0, 1.0)
            a = jnp.where(warm, jax.random.uniform(k_u, a.shape, minval=-1.0, maxval=1.0), a)
            nxt = carried_only(jax.vmap(self.env.step)(s, a), s)
            return nxt, (to_transition(s, a, nxt), nxt.metrics)

        env_state, (trs, mets) = jax.lax.scan(env_step, env_state, jax.random.split(k_roll, cfg.steps_per_iter))
        flat = jax.tree_util.tree_map(lambda x: x.reshape(-1, *x.shape[2:]), trs)
        replay = self.replay.add(ts.replay, flat)
        ended = mets["episode_done"]
        count = total(ended.sum())
        n_ended = jnp.maximum(count, 1)
        stats = {"sigma": sigma, "step_size": step_size, "belt_cap": cap, "episodes": count,
                 "train_success": total(jnp.sum(ended & mets["episode_success"])) / n_ended,
                 "train_steps": total(jnp.sum(jnp.where(ended, mets["episode_steps"], 0))) / n_ended}
        per_arm = {"return": mets["episode_return"], **{f"reward_{k}": v for k, v in mets["episode_terms"].items()}}
        for name, value in per_arm.items():  # mean over the episodes that ended, per arm
            for j in range(N_AGENTS):
                stats[f"{name}_arm{j + 1}"] = total(jnp.sum(jnp.where(ended, value[..., j], 0.0))) / n_ended
        return self._shared(ts.replace(replay=replay, env=env_state)), stats

    def _learn(self, ts: TrainState) -> tuple[TrainState, dict[str, jax.Array]]:
        """The iteration's second program: ``updates_per_iter`` updates on prioritized samples
        of the replay (none in the warm-up, or while it holds less than a batch), then the
        counters and the random stream moved on."""
        cfg = self.cfg
        ts = self._local(ts)
        _, k_upd, k_next = self._keys(ts)

        def update(carry, key):
            agent, replay, frames = carry
            k_s, k_u = jax.random.split(key)
            beta = beta_schedule(frames, *cfg.agent.per_beta, cfg.agent.per_beta_frames)
            batch, idx, w = self.replay.sample(replay, k_s, self.local_batch, beta)
            agent, td, losses = self.agent.update(agent, batch, w, k_u)
            replay = self.replay.update_priorities(replay, idx, td)
            return (agent, replay, frames + cfg.agent.batch_size), losses

        can_learn = (~self._warm(ts)) & (ts.replay.size >= self.local_batch)

        def learn(args):
            agent, replay, frames = args
            (agent, replay, frames), losses = jax.lax.scan(update, (agent, replay, frames),
                                                           jax.random.split(k_upd, cfg.updates_per_iter))
            return agent, replay, frames, {"critic_loss": jnp.mean(losses["critic_loss"]),
                                           "actor_loss": jnp.nanmean(losses["actor_loss"])}

        def skip(args):
            agent, replay, frames = args
            return agent, replay, frames, {"critic_loss": jnp.zeros(()), "actor_loss": jnp.zeros(())}

        agent, replay, frames, losses = jax.lax.cond(can_learn, learn, skip, (ts.agent, ts.replay, ts.frames_sampled))
        ts = ts.replace(agent=agent, replay=replay, rng=k_next, env_steps=ts.env_steps + cfg.env_steps_per_iter,
                        iteration=ts.iteration + 1, frames_sampled=frames)
        return self._shared(ts), {**losses, "learned": can_learn}

    # ------------------------------------------------------------------- evaluation ----
    def _evaluate_with(self, program: Any, actor: Any, step_size: Any) -> dict[str, jax.Array]:
        """Success and steps per mode at ``eval_noise``. With a ``select_noise``, an actor that
        succeeds in every episode is tested on them again under it (``select_*``: where success
        no longer ranks policies). One program serves both noises: the noise is its argument."""
        at = getattr(step_size, "sharding", None)  # the compiled program wants its arguments where step_size is
        noise = lambda value: jax.device_put(np.float32(value), at)
        res = {f"eval_{k}": v for k, v in program(actor, step_size, noise(self.cfg.eval_noise)).items()}
        perfect = to_host((res["eval_single_success"], res["eval_dual_success"]))  # the same on every process
        if self.cfg.select_noise > 0 and float(perfect[0]) == float(perfect[1]) == 1.0:
            hard = program(actor, step_size, noise(self.cfg.select_noise))
            res["select_single_success"], res["select_dual_success"] = hard["single_success"], hard["dual_success"]
        return res

    def _evaluate(self, actor: Any, step_size: jax.Array, noise: jax.Array) -> dict[str, jax.Array]:
        """Deterministic actor on the fixed test episodes of both modes, in one batch, under
        action noise ``noise``, on the fastest belt the config trains on (the one the kept policy
        must cope with): success and mean completion steps (of the successes) per mode."""
        e = self.cfg.eval_episodes
        modes = jnp.concatenate([jnp.full(e, Mode.SINGLE), jnp.full(e, Mode.DUAL)])
        out = evaluate_actor(self.reach_env, self.agent, actor, modes, self.cfg.eval_seed, step_size,
                             Spec(action_noise=noise, belt_speed=self.cfg.env.belt_speed[1]))
        res = {}
        for name, sl in (("single", slice(0, e)), ("dual", slice(e, 2 * e))):
            succ, steps = out["success"][sl], out["steps"][sl]
            res[f"{name}_success"] = succ.mean()
            res[f"{name}_steps"] = jnp.sum(jnp.where(succ, steps, 0)) / jnp.maximum(succ.sum(), 1)
        return res
