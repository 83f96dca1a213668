"""The host loop of a training run: compiled iterations (``trainer.Trainer``), then logging,
evaluation, checkpoints and the best policy (``rundir``) between them.

Every process of a multi-host run executes this loop; process 0 alone writes files.
"""

from __future__ import annotations

import contextlib
import os
import pathlib
import signal
import sys
import threading
import time
from typing import Any

import jax
import numpy as np

from mjx_grasp import phases, reach, signals
from mjx_grasp import reward as reward_lib
from mjx_grasp.config import TrainConfig, to_dict
from mjx_grasp.distributed import any_process, host_barrier, is_writer, to_host
from mjx_grasp.export import write_policy
from mjx_grasp.observation import N_AGENTS
from mjx_grasp.rundir import (
    RunDir,
    RunDirError,
    append_metrics,
    check_new_run,
    check_writable,
    has_checkpoint,
    lost_checkpoint,
    prepare_new_run,
    read_checkpoint,
    repair_metrics,
    restore,
    run_lock,
    save_checkpoint,
    start_metrics,
    write_config,
)
from mjx_grasp.trainer import Trainer, TrainingError, schedules

EVAL_FIELDS = ["eval_single_success", "eval_single_steps", "eval_dual_success", "eval_dual_steps"]
SELECT_FIELDS = ["select_single_success", "select_dual_success"]  # with TrainConfig.select_noise


def eval_fields(cfg: TrainConfig) -> list[str]:
    """The training-time evaluation's columns."""
    return EVAL_FIELDS + (SELECT_FIELDS if cfg.select_noise > 0 else [])


def selection_key(ev: dict[str, float]) -> tuple[float, float]:
    """What makes one evaluation better than another for the best policy (``TrainConfig.select_noise``):
    mean success at the evaluation noise, then under the selection noise."""
    mean = lambda mode: 0.5 * (ev[f"{mode}_single_success"] + ev[f"{mode}_dual_success"])
    return mean("eval"), mean("select") if "select_single_success" in ev else 0.0


def metric_fields(cfg: TrainConfig) -> list[str]:
    """The columns of metrics.csv: the iteration's figures, the per-arm return and every
    reward term per arm (means over the episodes that ended), then the evaluation."""
    arms = [f"arm{j + 1}" for j in range(N_AGENTS)]
    per_arm = ["return", *(f"reward_{t}" for t in reward_lib.term_names(cfg.env.reward))]
    belt = ["belt_cap"] if reach.belt_moves(cfg.env) else []  # the curriculum's column, on a moving belt only
    return (["iteration", "env_steps", "wall_s", "updates_per_s", "critic_loss", "actor_loss", "sigma", "step_size",
             *belt, "episodes", "train_success", "train_steps"] + [f"{k}_{a}" for k in per_arm for a in arms]
            + eval_fields(cfg))


class Interrupted(Exception):
    """Training stopped on SIGINT or SIGTERM at an iteration boundary, its checkpoint written."""

    def __init__(self, run_dir: pathlib.Path, iteration: int, env_steps: int, signum: int = signal.SIGINT) -> None:
        how = "terminated" if signum == signal.SIGTERM else "interrupted"
        super().__init__(f"{how} at iteration {iteration} (env step {env_steps}); the checkpoint in {run_dir} "
                         f"is current: continue with  python train.py --resume {run_dir}")
        self.run_dir, self.iteration, self.env_steps = run_dir, iteration, env_steps
        self.exit_code = 128 + int(signum)  # 130 or 143, as for a stop outside the loop


class StopRequest:
    """While entered, SIGINT and SIGTERM ask the loop to stop at the next iteration boundary;
    a second signal stops at once (KeyboardInterrupt). Outside the main thread it does nothing."""

    def __init__(self) -> None:
        self.signum = signals.pending()  # a stop asked for while starting up
        self.requested = self.signum is not None
        self.at_once = False  # a second signal: the loop stops even if its exception was lost
        self._old: dict[int, Any] = {}

    def _handle(self, signum: int, frame: Any) -> None:
        if self.requested:
            self.at_once, self.signum = True, signum
            self.stop_now()
        self.requested, self.signum = True, signum
        print(f"\n{signal.Signals(signum).name}: stopping after this iteration (again to stop at once)",
              file=sys.stderr, flush=True)

    def stop_now(self) -> None:
        """Stop at once, as the last signal says (SIGTERM: ``signals.Terminated``)."""
        raise signals.Terminated if self.signum == signal.SIGTERM else KeyboardInterrupt

    def __enter__(self) -> StopRequest:
        if threading.current_thread() is threading.main_thread():
            for sig in (signal.SIGINT, signal.SIGTERM):
                self._old[sig] = signal.signal(sig, self._handle)
        return self

    def __exit__(self, *exc: Any) -> None:
        for sig, handler in self._old.items():
            signal.signal(sig, handler)

    def agreed(self) -> bool:
        """Whether any process was asked to stop (every process must call this together)."""
        if jax.process_count() == 1:
            return self.requested
        return any_process(self.requested)


class PhaseClock:
    """Wall seconds per phase of a run (where the minutes go): ``with clock("evaluate"): ...``
    adds to that phase; the first call of the compiled iteration and evaluation is kept apart,
    so that its excess over a typical call estimates the compile time."""

    def __init__(self) -> None:
        self.total: dict[str, float] = {}
        self.calls: dict[str, list[float]] = {}

    @contextlib.contextmanager
    def __call__(self, phase: str, keep_calls: bool = False):
        t = time.perf_counter()
        try:
            yield
        finally:
            self.add(phase, time.perf_counter() - t, keep_calls)

    def add(self, phase: str, seconds: float, keep_calls: bool = False) -> None:
        self.total[phase] = self.total.get(phase, 0.0) + seconds
        if keep_calls:
            self.calls.setdefault(phase, []).append(seconds)

    def report(self, wall_s: float) -> dict[str, float]:
        """Seconds per phase, the compile estimates, and what no phase accounts for."""
        out = {k: round(v, 3) for k, v in self.total.items()}
        for phase, calls in self.calls.items():
            if len(calls) > 1:  # first call minus a typical one: the compile (and cache load) time
                out[f"{phase}_compile_estimate"] = round(max(0.0, calls[0] - float(np.median(calls[1:]))), 3)
            out[f"{phase}_calls"] = len(calls)
        out["other"] = round(wall_s - sum(self.total.values()), 3)
        out["wall"] = round(wall_s, 3)
        return out


def tested_actor(cfg: TrainConfig, ts: Any) -> Any:
    """The actor parameters that the training-time evaluation tests and the best policy keeps."""
    return ts.agent.target_actor if cfg.eval_actor == "target" else ts.agent.actor


def _warn(message: str | None) -> None:
    if message:
        print(f"warning: {message}", file=sys.stderr, flush=True)


def train(cfg: TrainConfig, run_dir: pathlib.Path, resume: bool = False, progress: bool = True,
          stop_after_iters: int | None = None, trainer: Trainer | None = None, overwrite: bool = False) -> dict:
    """Run (or resume) training in ``run_dir``; returns the final summary.

    A folder that holds a run is refused unless ``resume`` (continue from its checkpoint, or
    from the start if it stopped before its first one; a checkpoint that is gone is refused) or
    ``overwrite`` (delete it, if it is a run of ours, and start over). No path the trainer
    writes may be a symbolic link (``rundir.check_inside``, in ``check_new_run`` and ``run_lock``). One trainer
    at a time (``rundir.run_lock``). SIGINT / SIGTERM stop at an iteration boundary with a
    checkpoint (``Interrupted``). ``trainer`` lets callers (tests, suites) reuse compiled
    functions for the same config; ``stop_after_iters`` ends early as a kill would (the last
    checkpoint stays as written)."""
    t0 = time.perf_counter()  # wall_s counts setup and compile too
    run = RunDir(run_dir)
    writes = is_writer()  # every process computes; process 0 alone writes
    check_writable(run.path, "the run directory")
    if resume and (why := lost_checkpoint(run, cfg)):
        raise RunDirError(why)
    if not resume:  # every process looks before any writes (the lock too), so all of them agree
        check_new_run(run, overwrite)
    with run_lock(run) if writes else contextlib.nullcontext():
        if not resume and overwrite and writes:
            removed = prepare_new_run(run, overwrite=True)
            if removed:
                print(f"--overwrite: deleted {', '.join(p.name for p in removed)} in {run.path}", file=sys.stderr)
        host_barrier("run-directory-ready")
        return _train_locked(cfg, run, resume, progress, stop_after_iters, trainer, t0)


def _train_locked(cfg: TrainConfig, run: RunDir, resume: bool, progress: bool, stop_after_iters: int | None,
                  trainer: Trainer | None, t0: float) -> dict:
    writes = is_writer()
    saved = read_checkpoint(run) if resume and has_checkpoint(run) else None  # checked before any compile
    trainer = trainer if trainer is not None else Trainer(cfg)
    if trainer.cfg != cfg:
        raise TrainingError("the trainer given was built for another configuration")
    trainer.compile_iteration(trainer.abstract_state())  # while the initial state is made
    fields = metric_fields(cfg)
    best = {"score": -1.0, "eval": None}
    if saved is not None:
        arrays, extra = saved
        ts = trainer.put(restore(arrays, trainer.init(), run.checkpoint))
        best = extra.get("best", best)
        if writes:
            _warn(repair_metrics(run, fields, int(to_host(ts.iteration))))
    else:
        if resume:
            _warn(f"{run.path} has no checkpoint yet: starting its run from the beginning")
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
    # the evaluation compiles in the background thread once the iteration's programs have, while
    # the first iterations run (XLA compiles outside the GIL): the first evaluation finds it ready
    # (shapes only: an eager op here would compile behind the rollout's compile, seconds late)
    step_size = jax.eval_shape(lambda steps: schedules(cfg, steps)[1], ts.env_steps)
    shapes = jax.tree_util.tree_map(
        lambda x: jax.ShapeDtypeStruct(x.shape, x.dtype, sharding=x.sharding, weak_type=x.weak_type),
        (tested_actor(cfg, ts), step_size.update(sharding=ts.env_steps.sharding)))
    evaluate_compiled = trainer.in_background(trainer.compiled_evaluate, *shapes)
    if jax.process_count() > 1:  # every host compiles first, then all start the collectives together
        trainer.iteration_programs(ts)
        host_barrier("iteration-compiled")
    iterate = trainer.iterate
    logged = [k for k in fields if k not in ("iteration", "env_steps", "wall_s", "updates_per_s", *eval_fields(cfg))]
    per_episode = fields[fields.index("train_success"):len(fields) - len(eval_fields(cfg))]

    # metrics.csv's length at the last checkpoint: a checkpoint that cannot be written (a full
    # disk) cuts the file back to it, so the run on disk is one stopped just before that
    # checkpoint (rows past a checkpoint are redone on resume; with none yet, the run starts
    # over) and never one whose checkpoint looks lost
    logged_at_checkpoint = run.metrics.stat().st_size if writes else 0

    def checkpoint() -> None:
        nonlocal logged_at_checkpoint
        host = to_host(ts)  # a gather: every process takes part
        if writes:
            try:
                save_checkpoint(run, host, {"best": best})
            except OSError:
                os.truncate(run.metrics, logged_at_checkpoint)
                raise
            logged_at_checkpoint = run.metrics.stat().st_size

    clock = PhaseClock()
    clock.add("setup", time.perf_counter() - t0)  # config, trainer, initial state, files
    phases.mark("work")
    try:
        with StopRequest() as stop:
            for it in range(start_iter, n_iters):
                t_it = time.perf_counter()
                with clock("iterate", keep_calls=True):
                    ts, stats = iterate(ts)
                    stats = to_host(stats)
                if it == start_iter:
                    phases.mark("first_env_step")
                dt = time.perf_counter() - t_it
                for name in ("critic_loss", "actor_loss"):
                    if not np.isfinite(stats[name]):
                        raise TrainingError(f"{name} is {stats[name]} at iteration {it + 1} (env step "
                                            f"{int(to_host(ts.env_steps))}); the last good checkpoint in {run.path} "
                                            "is left as it was")
                env_steps = int(to_host(ts.env_steps))
                row = {"iteration": it + 1, "env_steps": env_steps, "wall_s": round(time.perf_counter() - t0, 3),
                       "updates_per_s": round(cfg.updates_per_iter / dt, 2) if stats["learned"] else 0.0,
                       **{k: float(stats[k]) for k in logged}}
                if row["episodes"] == 0:  # no episode ended: this iteration has no return, no success, no steps
                    row.update(dict.fromkeys(per_episode, ""))
                if (it + 1) % evals_every == 0 or it + 1 == n_iters:
                    with clock("evaluate", keep_calls=True):
                        _, step_size = schedules(cfg, ts.env_steps)
                        ev = to_host(evaluate_compiled.result()(tested_actor(cfg, ts), step_size))
                    last_eval = {k: float(v) for k, v in ev.items()}
                    row.update(last_eval)
                    key = selection_key(last_eval)
                    held = selection_key(best["eval"]) if best["eval"] is not None else None
                    # the latest of equals with a selection noise; without one, the first (as before it)
                    if held is None or key > held or (cfg.select_noise > 0 and key == held):
                        best = {"score": key[0], "eval": dict(last_eval), "env_steps": env_steps}
                        with clock("best_policy"):
                            actor = to_host(tested_actor(cfg, ts))
                            if writes:
                                write_policy(run.best_policy, actor, to_dict(cfg), best)
                with clock("logging"):
                    if writes:
                        append_metrics(run, fields, row)
                        for k, v in row.items():
                            if k not in ("iteration", "env_steps") and v != "":
                                writer.add_scalar(k, v, row["env_steps"])
                    if bar is not None:
                        bar.update(cfg.env_steps_per_iter)
                        bar.set_postfix(upd_s=row["updates_per_s"],
                                        succ_single=last_eval.get("eval_single_success", float("nan")),
                                        succ_dual=last_eval.get("eval_dual_success", float("nan")), refresh=False)
                if stop.at_once:
                    stop.stop_now()
                # a stop asked for during the last iteration finds the run finished: it ends as one
                stopping = stop.agreed() and it + 1 < n_iters
                if (it + 1) % cfg.checkpoint_every_iters == 0 or it + 1 == n_iters or stopping:
                    with clock("checkpoint"):
                        checkpoint()
                if stopping:
                    raise Interrupted(run.path, it + 1, env_steps, stop.signum or signal.SIGINT)
                if stop_after_iters is not None and it + 1 - start_iter >= stop_after_iters:
                    break
    finally:
        evaluate_compiled.cancel()  # if it has not started yet
        if bar is not None:
            bar.close()
        if writes:
            with clock("plot"):
                writer.close()
                from mjx_grasp.media import plot_learning_curve

                plot_learning_curve(run.metrics, run.learning_curve)
    wall_s = time.perf_counter() - t0
    return {"env_steps": int(to_host(ts.env_steps)), "updates": int(to_host(ts.agent.updates)), "best": best,
            "last_eval": last_eval, "wall_s": wall_s, "timing_s": clock.report(wall_s), "state": ts}
