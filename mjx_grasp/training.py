"""The host loop of a training run: compiled iterations (``trainer.Trainer``), then logging,
evaluation, checkpoints and the best policy (``rundir``) between them.

Every process of a multi-host run executes this loop; process 0 alone writes files.
"""

from __future__ import annotations

import pathlib
import time
from typing import Any

import jax
import numpy as np

from mjx_grasp import reward as reward_lib
from mjx_grasp.config import TrainConfig
from mjx_grasp.distributed import host_barrier, is_writer, to_host
from mjx_grasp.export import export_npz
from mjx_grasp.observation import N_AGENTS
from mjx_grasp.rundir import (
    RunDir,
    append_metrics,
    load_checkpoint,
    save_checkpoint,
    save_policy,
    start_metrics,
    truncate_metrics,
    write_config,
)
from mjx_grasp.trainer import Trainer, TrainingError

EVAL_FIELDS = ["eval_single_success", "eval_single_steps", "eval_dual_success", "eval_dual_steps"]


def metric_fields(cfg: TrainConfig) -> list[str]:
    """The columns of metrics.csv: the iteration's figures, the per-arm return and every
    reward term per arm (means over the episodes that ended), then the evaluation."""
    arms = [f"arm{j + 1}" for j in range(N_AGENTS)]
    per_arm = ["return", *(f"reward_{t}" for t in reward_lib.term_names(cfg.env.reward))]
    return (["iteration", "env_steps", "wall_s", "updates_per_s", "critic_loss", "actor_loss", "sigma", "step_size",
             "episodes", "train_success", "train_steps"] + [f"{k}_{a}" for k in per_arm for a in arms] + EVAL_FIELDS)


def _resume_state(trainer: Trainer, run: RunDir) -> tuple[Any, dict]:
    template = trainer.init()
    host, extra = load_checkpoint(run, template)
    return trainer.put(host), extra


def train(cfg: TrainConfig, run_dir: pathlib.Path, resume: bool = False, progress: bool = True,
          stop_after_iters: int | None = None, trainer: Trainer | None = None) -> dict:
    """Run (or resume) training in ``run_dir``; returns the final summary.

    ``trainer`` lets callers (tests, suites) reuse compiled functions for the same config;
    ``stop_after_iters`` ends early as a kill would (the last checkpoint stays as written)."""
    t0 = time.perf_counter()  # wall_s counts setup and compile too
    run = RunDir(run_dir)
    run.path.mkdir(parents=True, exist_ok=True)
    trainer = trainer if trainer is not None else Trainer(cfg)
    if trainer.cfg != cfg:
        raise TrainingError("the trainer given was built for another configuration")
    fields = metric_fields(cfg)
    best = {"score": -1.0, "eval": None}
    writes = is_writer()  # every process computes; process 0 alone writes
    if resume:
        ts, extra = _resume_state(trainer, run)
        best = extra.get("best", best)
        if writes:
            truncate_metrics(run, int(to_host(ts.iteration)))
    else:
        ts = trainer.init()
        if writes:
            write_config(run, cfg)
            start_metrics(run, fields)
    writer = None
    if writes:
        from tensorboardX import SummaryWriter

        writer = SummaryWriter(str(run.tensorboard))
    start_iter = int(to_host(ts.iteration))
    n_iters = cfg.iterations
    evals_every = max(1, cfg.eval_every_env_steps // cfg.env_steps_per_iter)
    bar = None
    if progress and writes:
        from tqdm import tqdm

        bar = tqdm(total=n_iters * cfg.env_steps_per_iter, initial=start_iter * cfg.env_steps_per_iter,
                   unit="env-step", unit_scale=True, dynamic_ncols=True)
    last_eval: dict[str, float] = {}
    iterate = trainer.iterate
    if jax.process_count() > 1:  # every host compiles first, then all start the collectives together
        iterate = trainer.iterate.lower(ts).compile()
        host_barrier("iteration-compiled")
    logged = [k for k in fields if k not in ("iteration", "env_steps", "wall_s", "updates_per_s", *EVAL_FIELDS)]
    for it in range(start_iter, n_iters):
        t_it = time.perf_counter()
        ts, stats = iterate(ts)
        stats = to_host(stats)
        dt = time.perf_counter() - t_it
        for name in ("critic_loss", "actor_loss"):
            if not np.isfinite(stats[name]):
                raise TrainingError(f"{name} is {stats[name]} at iteration {it + 1} (env step {int(to_host(ts.env_steps))}); "
                                    f"the last good checkpoint in {run.path} is left as it was")
        env_steps = int(to_host(ts.env_steps))
        row = {"iteration": it + 1, "env_steps": env_steps, "wall_s": round(time.perf_counter() - t0, 3),
               "updates_per_s": round(cfg.updates_per_iter / dt, 2) if stats["learned"] else 0.0,
               **{k: float(stats[k]) for k in logged}}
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
                    save_policy(run.best_policy, actor, cfg, best)
                    export_npz(run.best_policy, run.best_policy_export)
        if writes:
            append_metrics(run, fields, row)
            for k, v in row.items():
                if k not in ("iteration", "env_steps") and v != "":
                    writer.add_scalar(k, v, row["env_steps"])
        if (it + 1) % cfg.checkpoint_every_iters == 0 or it + 1 == n_iters:
            leaves = jax.tree_util.tree_leaves(to_host(ts))  # a gather: every process takes part
            if writes:
                save_checkpoint(run, leaves, {"best": best})
        if bar is not None:
            bar.update(cfg.env_steps_per_iter)
            bar.set_postfix(upd_s=row["updates_per_s"], succ_single=last_eval.get("eval_single_success", float("nan")),
                            succ_dual=last_eval.get("eval_dual_success", float("nan")), refresh=False)
        if stop_after_iters is not None and it + 1 - start_iter >= stop_after_iters:
            break
    if bar is not None:
        bar.close()
    if writes:
        writer.close()
        from mjx_grasp.media import plot_learning_curve

        plot_learning_curve(run.metrics, run.learning_curve)
    return {"env_steps": int(to_host(ts.env_steps)), "updates": int(to_host(ts.agent.updates)), "best": best,
            "last_eval": last_eval, "wall_s": time.perf_counter() - t0, "state": ts}
