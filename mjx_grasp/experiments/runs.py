"""Running a suite: train (or resume, or reuse) each (variant, seed) run in the run pool, test
its best policy, and write the suite's files after every run."""

from __future__ import annotations

import json
import pathlib
from typing import Any

from mjx_grasp.config import TrainConfig, preset, to_dict
from mjx_grasp.experiments.report import write_json, write_results
from mjx_grasp.experiments.statistics import curve_measures, env_steps_to_bar
from mjx_grasp.experiments.suites import (
    ROBUST_NOISE,
    SUITES,
    TEST_EPISODES,
    TEST_NOISE,
    TEST_SEED,
    quick_config,
    run_name,
    variant_config,
)
from mjx_grasp.export import actor_params
from mjx_grasp.rundir import RunDir, load_trained, read_config


def run_one(cfg: TrainConfig, run_dir: pathlib.Path, test_episodes: int, progress: bool = False) -> dict[str, Any]:
    """Train (or resume, or reuse) one run and test its best policy."""
    from mjx_grasp.evaluation import ReachEvaluator
    from mjx_grasp.trainer import Trainer
    from mjx_grasp.training import train

    run = RunDir(run_dir)
    result_path = run.result
    if result_path.is_file():
        return json.loads(result_path.read_text())
    resume = run.config.is_file()  # an interrupted run continues from its checkpoint
    if resume and read_config(run) != cfg:
        raise ValueError(f"{run_dir} holds a run of another configuration; remove it or use another --out")
    trainer = Trainer(cfg)
    summary = train(cfg, run_dir, resume=resume, progress=progress, trainer=trainer)
    policy, _ = load_trained(run_dir)
    evaluator, actor = ReachEvaluator(cfg, test_episodes, TEST_SEED, env=trainer.reach_env), actor_params(policy)
    test, robust = evaluator(actor, TEST_NOISE), evaluator(actor, ROBUST_NOISE)
    result = {"run_dir": str(run_dir), "config": to_dict(cfg), "env_steps": summary["env_steps"],
              "train_wall_s": round(summary["wall_s"], 1), "best_at_env_steps": summary["best"].get("env_steps"),
              "test": test, "test_seed": TEST_SEED, "test_noise": TEST_NOISE,
              "robust_test": robust, "robust_noise": ROBUST_NOISE}
    write_json(result_path, result)
    return result


def run_suite(suite: str, seeds: int, out: pathlib.Path, base: TrainConfig | None = None, quick: bool = False,
              total_env_steps: int | None = None, progress: bool = True, runs_dir: pathlib.Path | None = None
              ) -> dict[str, Any]:
    """Every variant of ``suite`` over ``seeds`` seeds; returns (and writes) the results.

    ``runs_dir`` is the run pool (default ``out/runs``); finished runs found there are reused."""
    if suite not in SUITES:
        raise ValueError(f"unknown suite {suite!r}; choose from {sorted(SUITES)}")
    if seeds < 1:
        raise ValueError("--seeds must be >= 1")
    base = quick_config() if quick else (base or preset("cpu"))
    test_episodes = 4 if quick else TEST_EPISODES
    out.mkdir(parents=True, exist_ok=True)
    runs_dir = runs_dir if runs_dir is not None else out / "runs"
    jobs = [(v, s) for s in range(seeds) for v in SUITES[suite]]  # seed-major: a cut suite has every variant
    bar = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(total=len(jobs), desc=f"{suite} suite", unit="run")
    runs = []
    for v, seed in jobs:
        cfg = variant_config(base, v, seed, total_env_steps)
        run_dir = runs_dir / run_name(cfg)
        # the run is read where it is now: a result.json keeps the path it was written under,
        # which a suite started from another folder (or a moved pool) cannot follow
        res = {**run_one(cfg, run_dir, test_episodes), "run_dir": str(run_dir)}
        runs.append({"variant": v.name, "seed": seed, **res, "env_steps_to_bar": env_steps_to_bar(res["run_dir"]),
                     **curve_measures(res["run_dir"], cfg.total_env_steps)})
        write_results(suite, runs, out)  # incremental: a cut suite still leaves its tables
        if bar is not None:
            bar.update(1)
            bar.set_postfix(last=f"{v.name} s{seed}: {res['test']['single']['success_rate']:.0%}/"
                                 f"{res['test']['dual']['success_rate']:.0%}")
    if bar is not None:
        bar.close()
    return write_results(suite, runs, out, final=True)
