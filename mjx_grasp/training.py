"""The jitted training loop: one call steps N envs K times (scan), adds the transitions to the
replay, and runs U updates (scan). The host loop only logs, evaluates and checkpoints."""

from __future__ import annotations

import csv
import dataclasses
import json
import os
import pathlib
import pickle
import time
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

from mjx_grasp import tasks
from mjx_grasp.agents import AgentState, MultiAgentTD3, Transition
from mjx_grasp.config import AgentConfig, EnvConfig, RewardConfig, TrainConfig
from mjx_grasp.env import ReachEnv, State
from mjx_grasp.export import export_npz
from mjx_grasp.replay import PrioritizedReplay, ReplayState, UniformReplay, beta_schedule

CHECKPOINT_NAME = "checkpoints/checkpoint.pkl"  # the whole training state, replaced atomically
BEST_POLICY = "best_policy.pkl"  # the actors at the best evaluation, as training keeps them
BEST_POLICY_EXPORT = "best_policy.npz"  # the same, in the self-describing format (mjx_grasp.policy)


class TrainingError(RuntimeError):
    """Training cannot go on (NaN loss, bad run directory); the message is one line."""


@struct.dataclass
class TrainState:
    agent: AgentState
    replay: ReplayState
    env: State
    rng: jax.Array
    env_steps: jax.Array  # () int32
    iteration: jax.Array  # () int32
    frames_sampled: jax.Array  # () float32, for the PER beta schedule


DATA_AXIS = "data"  # the data-parallel mesh axis: envs, replay slices and minibatch slices


def to_host(tree: Any) -> Any:
    """numpy copies of every leaf, on every process: a leaf that lives on other hosts is
    gathered (a collective: every process must call this at the same point)."""
    def get(x: Any) -> np.ndarray:
        if not isinstance(x, jax.Array) or x.is_fully_addressable:
            return np.asarray(x)
        if x.is_fully_replicated:
            return np.asarray(x.addressable_data(0))
        from jax.experimental import multihost_utils

        return np.asarray(multihost_utils.process_allgather(x, tiled=True))
    return jax.tree_util.tree_map(get, tree)


def host_barrier(name: str, timeout_s: float = 1800.0) -> None:
    """Wait until every process reaches ``name``; nothing to wait for in a one-process run.

    Goes through the jax.distributed coordination service (as JAX's own checkpointing does),
    not a device collective: gloo gives a process only 30 s to join its first collective, and
    on a loaded machine one host can still be compiling the iteration long after that."""
    from jax._src import distributed

    client = distributed.global_state.client
    if client is not None and jax.process_count() > 1:
        client.wait_at_barrier(f"mjx-grasp/{name}", timeout_in_ms=int(timeout_s * 1000))


def params_checksum(tree: Any) -> str:
    """SHA-256 of every leaf's bytes: equal on every process iff the parameters are equal."""
    import hashlib

    h = hashlib.sha256()
    for leaf in jax.tree_util.tree_leaves(to_host(tree)):
        h.update(np.ascontiguousarray(leaf).tobytes())
    return h.hexdigest()


def place(tree: Any, shardings: Any) -> Any:
    """Global arrays with the given shardings from the same full host values on every process."""
    def put(x: Any, sharding: Any) -> jax.Array:
        x = np.asarray(x)
        return jax.make_array_from_callback(x.shape, sharding, lambda idx: np.array(x[idx], copy=True))
    return jax.tree_util.tree_map(put, tree, shardings)


def commit(tree: Any) -> Any:
    """Give every leaf its own buffer, committed to the default device.

    Own buffers, because the iteration donates the state (targets start equal to the nets).
    Committed, because jit keys its cache on it: an uncommitted first input and committed
    outputs would compile the whole iteration twice (measured: 57 s each on 2 cores)."""
    device = jax.devices()[0]
    return jax.tree_util.tree_map(lambda x: jax.device_put(jnp.array(x, copy=True), device), tree)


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
        self.env = ReachEnv(cfg.env)
        buf_cls = PrioritizedReplay if cfg.agent.per else UniformReplay
        self.replay = buf_cls(cfg.replay_capacity // self.n_dev, alpha=cfg.agent.per_alpha, eps=cfg.agent.per_eps)
        self.local_batch = cfg.agent.batch_size // self.n_dev
        if self.n_dev == 1:
            self.mesh = None
            self.agent = MultiAgentTD3(cfg.agent)
            self.iterate = jax.jit(self._iterate, donate_argnums=0)
        else:
            from jax.sharding import Mesh, NamedSharding, PartitionSpec as P

            devices = jax.devices()
            if len(devices) < self.n_dev:
                raise TrainingError(f"--devices {self.n_dev} asked, but JAX sees {len(devices)} device(s)")
            self.mesh = Mesh(np.array(devices[: self.n_dev]), (DATA_AXIS,))
            self.agent = MultiAgentTD3(cfg.agent, axis_name=DATA_AXIS)
            specs = self.partition_specs()
            # check_vma off: the replay size and the learn/skip branch are the same on every
            # device (equal adds), which the type system cannot know
            sharded = jax.shard_map(self._iterate, mesh=self.mesh, in_specs=(specs,),
                                    out_specs=(specs, jax.sharding.PartitionSpec()), check_vma=False)
            # shardings pinned on both sides: left to XLA, the empty MJX fields (shape [n, 0])
            # come out replicated, the second call misses the cache and compiles it all again
            state_sharding = self.sharding_prefix()
            self.iterate = jax.jit(sharded, donate_argnums=0, in_shardings=(state_sharding,),
                                   out_shardings=(state_sharding, NamedSharding(self.mesh, P())))
        self.evaluate = jax.jit(self._evaluate)

    def partition_specs(self) -> "TrainState":
        """How each part of the state lies on the mesh: parameters and counters replicated,
        environments, replay slices and random streams split over the data axis."""
        from jax.sharding import PartitionSpec as P

        return TrainState(agent=P(), replay=P(DATA_AXIS), env=P(DATA_AXIS), rng=P(DATA_AXIS), env_steps=P(),
                          iteration=P(), frames_sampled=P())

    def sharding_prefix(self) -> "TrainState":
        """One NamedSharding per part of the state (a pytree prefix of it, as jit accepts)."""
        from jax.sharding import NamedSharding

        return jax.tree_util.tree_map(lambda spec: NamedSharding(self.mesh, spec), self.partition_specs(),
                                      is_leaf=lambda x: isinstance(x, jax.sharding.PartitionSpec))

    def shardings(self, ts: "TrainState") -> Any:
        """The sharding of every leaf of ``ts``."""
        return jax.tree_util.tree_map(lambda sharding, sub: jax.tree_util.tree_map(lambda _: sharding, sub),
                                      self.sharding_prefix(), ts,
                                      is_leaf=lambda x: isinstance(x, jax.sharding.NamedSharding))

    def put(self, ts: "TrainState") -> "TrainState":
        """The state on this trainer's device(s), own buffers (the iteration donates them)."""
        return commit(ts) if self.mesh is None else place(ts, self.shardings(ts))

    # ------------------------------------------------------------------------ state ----
    def init(self) -> TrainState:
        k_agent, k_env, k_rng = jax.random.split(jax.random.PRNGKey(self.cfg.seed), 3)
        env_state = jax.vmap(self.env.reset)(jax.random.split(k_env, self.cfg.num_envs))
        z2, zo, za = jnp.zeros(2), jnp.zeros((2, 22)), jnp.zeros((2, 6))
        example = Transition(obs=zo, action=za, reward=z2, next_obs=zo, terminal=jnp.zeros(2, bool),
                             truncated=jnp.zeros((), bool), active=jnp.zeros(2, bool))
        replay = self.replay.init(example)
        if self.n_dev > 1:  # one replay slice and one random stream per device
            replay = jax.tree_util.tree_map(lambda x: jnp.stack([x] * self.n_dev), replay)
            k_rng = jax.random.split(k_rng, self.n_dev)
        ts = TrainState(agent=self.agent.init(k_agent), replay=replay, env=env_state,
                        rng=k_rng, env_steps=jnp.zeros((), jnp.int32), iteration=jnp.zeros((), jnp.int32),
                        frames_sampled=jnp.zeros((), jnp.float32))
        return self.put(jax.device_get(ts))

    def schedules(self, env_steps: jax.Array) -> tuple[jax.Array, jax.Array]:
        """Exploration sigma and joint step size at this point of training."""
        frac = jnp.clip(env_steps.astype(jnp.float32) / self.cfg.total_env_steps, 0.0, 1.0)
        n0, n1 = self.cfg.explore_noise
        s0, s1 = self.cfg.step_size_schedule
        return n0 + frac * (n1 - n0), jnp.where(frac < self.cfg.step_size_switch, s0, s1)

    # -------------------------------------------------------------------- iteration ----
    def _iterate(self, ts: TrainState) -> tuple[TrainState, dict[str, jax.Array]]:
        """One iteration; under shard_map, one device's share of it (its envs, its replay)."""
        cfg = self.cfg
        if self.n_dev > 1:  # this device's replay slice and random stream
            ts = ts.replace(replay=jax.tree_util.tree_map(lambda x: x[0], ts.replay), rng=ts.rng[0])
        total = self.agent._across  # sums over the devices (identity on one)
        sigma, step_size = self.schedules(ts.env_steps)
        k_roll, k_upd, k_next = jax.random.split(ts.rng, 3)
        env_state = ts.env.replace(step_size=jnp.full_like(ts.env.step_size, step_size))
        warm = ts.env_steps < cfg.warmup_env_steps

        def env_step(s: State, key: jax.Array):
            k_n, k_u = jax.random.split(key)
            a = self.agent.act(ts.agent.actor, s.obs)
            a = jnp.clip(a + sigma * jax.random.normal(k_n, a.shape), -1.0, 1.0)
            a = jnp.where(warm, jax.random.uniform(k_u, a.shape, minval=-1.0, maxval=1.0), a)
            nxt = jax.vmap(self.env.step)(s, a)
            newly = nxt.was_active & ~s.done & (nxt.final_obs[..., -1] > 0.5)
            tr = Transition(obs=s.obs, action=a, reward=nxt.reward, next_obs=nxt.final_obs, terminal=newly,
                            truncated=nxt.truncated, active=nxt.was_active)
            return nxt, (tr, nxt.metrics)

        env_state, (trs, mets) = jax.lax.scan(env_step, env_state, jax.random.split(k_roll, cfg.steps_per_iter))
        flat = jax.tree_util.tree_map(lambda x: x.reshape(-1, *x.shape[2:]), trs)
        replay = self.replay.add(ts.replay, flat)

        def update(carry, key):
            agent, replay, frames = carry
            k_s, k_u = jax.random.split(key)
            beta = beta_schedule(frames, *cfg.agent.per_beta, cfg.agent.per_beta_frames)
            batch, idx, w = self.replay.sample(replay, k_s, self.local_batch, beta)
            agent, td, losses = self.agent.update(agent, batch, w, k_u)
            replay = self.replay.update_priorities(replay, idx, td)
            return (agent, replay, frames + cfg.agent.batch_size), losses

        can_learn = (~warm) & (replay.size >= self.local_batch)

        def learn(args):
            agent, replay, frames = args
            (agent, replay, frames), losses = jax.lax.scan(update, (agent, replay, frames),
                                                           jax.random.split(k_upd, cfg.updates_per_iter))
            return agent, replay, frames, {"critic_loss": jnp.mean(losses["critic_loss"]),
                                           "actor_loss": jnp.nanmean(losses["actor_loss"])}

        def skip(args):
            agent, replay, frames = args
            return agent, replay, frames, {"critic_loss": jnp.zeros(()), "actor_loss": jnp.zeros(())}

        agent, replay, frames, losses = jax.lax.cond(can_learn, learn, skip, (ts.agent, replay, ts.frames_sampled))
        ended = mets["episode_done"]
        count = total(ended.sum())
        n_ended = jnp.maximum(count, 1)
        stats = {**losses, "sigma": sigma, "step_size": step_size, "episodes": count,
                 "train_success": total(jnp.sum(ended & mets["episode_success"])) / n_ended,
                 "return_arm1": total(jnp.sum(jnp.where(ended, mets["episode_return"][..., 0], 0.0))) / n_ended,
                 "return_arm2": total(jnp.sum(jnp.where(ended, mets["episode_return"][..., 1], 0.0))) / n_ended,
                 "train_steps": total(jnp.sum(jnp.where(ended, mets["episode_steps"], 0))) / n_ended,
                 "learned": can_learn}
        if self.n_dev > 1:
            replay, k_next = jax.tree_util.tree_map(lambda x: x[None], replay), k_next[None]
        ts = ts.replace(agent=agent, replay=replay, env=env_state, rng=k_next,
                        env_steps=ts.env_steps + cfg.env_steps_per_iter, iteration=ts.iteration + 1,
                        frames_sampled=frames)
        return ts, stats

    # ------------------------------------------------------------------- evaluation ----
    def _evaluate(self, actor: Any, step_size: jax.Array) -> dict[str, jax.Array]:
        """Deterministic actor on the fixed test episodes of both modes, in one batch."""
        e = self.cfg.eval_episodes
        modes = jnp.concatenate([jnp.full(e, tasks.SINGLE), jnp.full(e, tasks.DUAL)])
        out = evaluate_actor(self.env, self.agent, actor, modes, self.cfg.eval_seed, step_size, self.cfg.eval_noise)
        res = {}
        for name, sl in (("single", slice(0, e)), ("dual", slice(e, 2 * e))):
            succ, steps = out["success"][sl], out["steps"][sl]
            res[f"eval_{name}_success"] = succ.mean()
            res[f"eval_{name}_steps"] = jnp.sum(jnp.where(succ, steps, 0)) / jnp.maximum(succ.sum(), 1)
        return res


def eval_episode_keys(modes: jax.Array, seed: int) -> jax.Array:
    """The fixed test set: episode i of a mode always gets the same key, whatever else runs."""
    base = jax.random.PRNGKey(seed)
    index = jnp.cumsum(jnp.ones_like(modes)) - 1  # position of each episode
    first_of_mode = jnp.where(modes == tasks.DUAL, jnp.sum(modes != tasks.DUAL), 0)
    return jax.vmap(lambda m, i: jax.random.fold_in(jax.random.fold_in(base, m), i))(modes, index - first_of_mode)


def evaluate_actor(env: ReachEnv, agent: MultiAgentTD3, actor: Any, modes: jax.Array, seed: int,
                   step_size: jax.Array | float | None = None, action_noise: jax.Array | float = 0.0
                   ) -> dict[str, jax.Array]:
    """Run one episode per entry of ``modes`` with the deterministic actor (SPEC 6).

    Returns per-episode ``success`` (every targeted arm done) and ``steps`` (completion step).
    Modes must come grouped (all SINGLE first, then DUAL) for the fixed keys to line up.
    """
    n = modes.shape[0]
    state = jax.vmap(env.reset)(eval_episode_keys(modes, seed), modes)
    size = env.cfg.step_size if step_size is None else step_size
    state = state.replace(step_size=jnp.full_like(state.step_size, size),
                          action_noise=jnp.full_like(state.action_noise, action_noise))

    def body(carry, _):
        s, finished, success, steps = carry
        s = jax.vmap(env.step)(s, agent.act(actor, s.obs))
        first = s.metrics["episode_done"] & ~finished
        success = jnp.where(first, s.metrics["episode_success"], success)
        steps = jnp.where(first, s.metrics["episode_steps"], steps)
        return (s, finished | first, success, steps), None

    init = (state, jnp.zeros(n, bool), jnp.zeros(n, bool), jnp.zeros(n, jnp.int32))
    (_, _, success, steps), _ = jax.lax.scan(body, init, None, length=env.cfg.episode_length)
    return {"success": success, "steps": steps}


# ---------------------------------------------------------------------- persistence ----
def _atomic_write(path: pathlib.Path, payload: bytes) -> None:
    tmp = path.with_name(path.name + ".tmp")
    with open(tmp, "wb") as f:
        f.write(payload)
        f.flush()
        os.fsync(f.fileno())
    os.replace(tmp, path)


def is_writer() -> bool:
    """Only process 0 writes files (logs, checkpoints, policies) in a multi-process run."""
    return jax.process_index() == 0


def save_checkpoint(run_dir: pathlib.Path, ts: TrainState, extra: dict) -> None:
    """The whole state as host arrays (gathered from every device and process), written by
    process 0. Every process must call it (the gather is a collective)."""
    leaves = jax.tree_util.tree_leaves(to_host(ts))
    if not is_writer():
        return
    (run_dir / CHECKPOINT_NAME).parent.mkdir(parents=True, exist_ok=True)
    _atomic_write(run_dir / CHECKPOINT_NAME, pickle.dumps({"leaves": leaves, "extra": extra}))


def load_checkpoint(run_dir: pathlib.Path, template: TrainState, trainer: "Trainer | None" = None
                    ) -> tuple[TrainState, dict]:
    path = run_dir / CHECKPOINT_NAME
    if not path.is_file():
        raise TrainingError(f"no checkpoint to resume in {run_dir}")
    try:
        blob = pickle.loads(path.read_bytes())
    except Exception as e:  # noqa: BLE001 - any unreadable file is the same problem to the user
        raise TrainingError(f"checkpoint {path} is unreadable: {e}") from e
    treedef = jax.tree_util.tree_structure(template)
    tmpl = jax.tree_util.tree_leaves(template)
    if len(blob["leaves"]) != len(tmpl) or any(a.shape != np.shape(b) for a, b in zip(blob["leaves"], tmpl)):
        raise TrainingError(f"checkpoint {path} does not match this configuration")
    ts = jax.tree_util.tree_unflatten(treedef, [np.asarray(x) for x in blob["leaves"]])
    return (trainer.put(ts) if trainer is not None else commit(ts)), blob["extra"]


def config_to_json(cfg: TrainConfig) -> str:
    return json.dumps(dataclasses.asdict(cfg), indent=2)


def config_from_json(text: str) -> TrainConfig:
    d = json.loads(text)
    env = d.pop("env")
    reward = env.pop("reward")
    agent = d.pop("agent")
    tup = lambda dd: {k: tuple(v) if isinstance(v, list) else v for k, v in dd.items()}  # noqa: E731
    return TrainConfig(**tup(d), env=EnvConfig(**tup(env), reward=RewardConfig(**tup(reward))), agent=AgentConfig(**tup(agent)))


def save_policy(path: pathlib.Path, actor: Any, cfg: TrainConfig, info: dict) -> None:
    """The actors' parameters with the config that made them (the export module reads this)."""
    params = jax.tree_util.tree_map(np.asarray, actor)
    _atomic_write(path, pickle.dumps({"actor": params, "config": json.loads(config_to_json(cfg)), "info": info}))


# ----------------------------------------------------------------------- host loop ----
METRIC_FIELDS = ["iteration", "env_steps", "wall_s", "updates_per_s", "critic_loss", "actor_loss", "sigma", "step_size",
                 "episodes", "train_success", "return_arm1", "return_arm2", "train_steps",
                 "eval_single_success", "eval_single_steps", "eval_dual_success", "eval_dual_steps"]


def _truncate_metrics(path: pathlib.Path, last_iteration: int) -> None:
    """Drop rows written after the checkpoint we resume from (they will be redone)."""
    with open(path, newline="") as f:
        rows = list(csv.reader(f))
    keep = [rows[0]] + [r for r in rows[1:] if r and int(r[0]) <= last_iteration]
    tmp = path.with_name(path.name + ".tmp")
    with open(tmp, "w", newline="") as f:
        csv.writer(f).writerows(keep)
    os.replace(tmp, path)


def plot_learning_curve(run_dir: pathlib.Path) -> pathlib.Path | None:
    """learning_curve.png: evaluation success per mode and per-arm training return."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from mjx_grasp.media import save_figure

    with open(run_dir / "metrics.csv", newline="") as f:
        rows = list(csv.DictReader(f))
    ev = [r for r in rows if r["eval_single_success"] != ""]
    if not ev:
        return None
    fig, (a1, a2) = plt.subplots(1, 2, figsize=(11, 4))
    x = [int(r["env_steps"]) for r in ev]
    a1.plot(x, [100 * float(r["eval_single_success"]) for r in ev], marker="o", label="single arm")
    a1.plot(x, [100 * float(r["eval_dual_success"]) for r in ev], marker="s", label="dual arm")
    a1.set(xlabel="env steps", ylabel="evaluation success (%)", ylim=(-2, 102), title="Reaching success")
    a1.legend()
    xs = [int(r["env_steps"]) for r in rows if float(r["episodes"]) > 0]
    for arm in ("return_arm1", "return_arm2"):
        a2.plot(xs, [float(r[arm]) for r in rows if float(r["episodes"]) > 0], lw=0.8, label=arm.replace("_", " "))
    a2.set(xlabel="env steps", ylabel="episode return (training)", title="Reward per arm")
    a2.legend()
    fig.tight_layout()
    out = save_figure(fig, run_dir / "learning_curve.png")
    plt.close(fig)
    return out


def train(cfg: TrainConfig, run_dir: pathlib.Path, resume: bool = False, progress: bool = True,
          stop_after_iters: int | None = None, trainer: Trainer | None = None) -> dict:
    """Run (or resume) training in ``run_dir``; returns the final summary.

    ``trainer`` lets callers (tests, suites) reuse compiled functions for the same config;
    ``stop_after_iters`` ends early as a kill would (the last checkpoint stays as written)."""
    t0 = time.perf_counter()  # wall_s counts setup and compile too
    run_dir.mkdir(parents=True, exist_ok=True)
    trainer = trainer if trainer is not None else Trainer(cfg)
    if trainer.cfg != cfg:
        raise TrainingError("the trainer given was built for another configuration")
    ts = trainer.init()
    best = {"score": -1.0, "eval": None}
    writes = is_writer()  # every process computes; process 0 alone writes
    if resume:
        ts, extra = load_checkpoint(run_dir, ts, trainer)
        best = extra.get("best", best)
        if writes:
            _truncate_metrics(run_dir / "metrics.csv", int(to_host(ts.iteration)))
    elif writes:
        (run_dir / "config.json").write_text(config_to_json(cfg))
        with open(run_dir / "metrics.csv", "w", newline="") as f:
            csv.writer(f).writerow(METRIC_FIELDS)
    writer = None
    if writes:
        from tensorboardX import SummaryWriter

        writer = SummaryWriter(str(run_dir / "tb"))
    start_iter = int(to_host(ts.iteration))
    n_iters = cfg.iterations
    evals_every = max(1, cfg.eval_every_env_steps // cfg.env_steps_per_iter)
    bar = None
    if progress and writes:
        from tqdm import tqdm

        bar = tqdm(total=n_iters * cfg.env_steps_per_iter, initial=start_iter * cfg.env_steps_per_iter,
                   unit="env-step", unit_scale=True, dynamic_ncols=True)
    last_eval: dict[str, float] = {}
    done_iters = 0
    iterate = trainer.iterate
    if jax.process_count() > 1:  # every host compiles first, then all start the collectives together
        iterate = trainer.iterate.lower(ts).compile()
        host_barrier("iteration-compiled")
    for it in range(start_iter, n_iters):
        t_it = time.perf_counter()
        ts, stats = iterate(ts)
        stats = to_host(stats)
        dt = time.perf_counter() - t_it
        for name in ("critic_loss", "actor_loss"):
            if not np.isfinite(stats[name]):
                raise TrainingError(f"{name} is {stats[name]} at iteration {it + 1} (env step {int(to_host(ts.env_steps))}); "
                                    f"the last good checkpoint in {run_dir} is left as it was")
        env_steps = int(to_host(ts.env_steps))
        row = {"iteration": it + 1, "env_steps": env_steps, "wall_s": round(time.perf_counter() - t0, 3),
               "updates_per_s": round(cfg.updates_per_iter / dt, 2) if stats["learned"] else 0.0,
               **{k: float(stats[k]) for k in ("critic_loss", "actor_loss", "sigma", "step_size", "episodes",
                                               "train_success", "return_arm1", "return_arm2", "train_steps")}}
        if (it + 1) % evals_every == 0 or it + 1 == n_iters:
            _, step_size = trainer.schedules(ts.env_steps)
            ev = to_host(trainer.evaluate(ts.agent.actor, step_size))
            last_eval = {k: float(v) for k, v in ev.items()}
            row.update(last_eval)
            score = 0.5 * (last_eval["eval_single_success"] + last_eval["eval_dual_success"])
            if score > best["score"]:
                best = {"score": score, "eval": dict(last_eval), "env_steps": env_steps}
                actor = to_host(ts.agent.actor)
                if writes:
                    save_policy(run_dir / BEST_POLICY, actor, cfg, best)
                    export_npz(run_dir / BEST_POLICY, run_dir / BEST_POLICY_EXPORT)
        if writes:
            with open(run_dir / "metrics.csv", "a", newline="") as f:
                csv.writer(f).writerow([row.get(k, "") for k in METRIC_FIELDS])
            for k, v in row.items():
                if k not in ("iteration", "env_steps") and v != "":
                    writer.add_scalar(k, v, row["env_steps"])
        done_iters += 1
        if (it + 1) % cfg.checkpoint_every_iters == 0 or it + 1 == n_iters:
            save_checkpoint(run_dir, ts, {"best": best})
        if bar is not None:
            bar.update(cfg.env_steps_per_iter)
            bar.set_postfix(upd_s=row["updates_per_s"], succ_single=last_eval.get("eval_single_success", float("nan")),
                            succ_dual=last_eval.get("eval_dual_success", float("nan")), refresh=False)
        if stop_after_iters is not None and done_iters >= stop_after_iters:
            break
    if bar is not None:
        bar.close()
    if writes:
        writer.close()
        plot_learning_curve(run_dir)
    return {"env_steps": int(to_host(ts.env_steps)), "updates": int(to_host(ts.agent.updates)), "best": best, "last_eval": last_eval,
            "wall_s": time.perf_counter() - t0, "state": ts}
