"""Wall-clock minutes (setup and compile included) until the default ``cpu`` preset's
evaluation (50 single-arm + 50 dual-arm episodes, action noise 0.01) first reaches the paper's
own success at that noise, 85.12 % single-arm and 95.17 % dual-arm (``evaluation.SUCCESS_BAR``).

    python bench/time_to_success.py [--run-dir runs/tts] [--seeds 3] [--cached] [--from-run RUN_DIR ...]

Each seed trains as a fresh ``python train.py`` process with an empty compile cache of its own,
so every figure is a first run, compile included; ``--cached`` then trains seed 0 once more on
its warm cache (reported apart, as ``cached``). --from-run reads finished runs instead. With
several seeds the last line adds the median and the worst minutes (None when a run never
reached the bar). Last line: JSON.
"""

from __future__ import annotations

import argparse
import json
import os
import pathlib
import subprocess
import sys

import numpy as np

from mjx_grasp.evaluation import evaluation_rows, first_at_bar

ROOT = pathlib.Path(__file__).resolve().parent.parent


def analyse(run_dir: pathlib.Path) -> dict:
    rows = evaluation_rows(run_dir)
    if not rows:
        raise SystemExit(f"error: no evaluation rows in {run_dir / 'metrics.csv'}")
    hit = first_at_bar(run_dir)
    best = max(rows, key=lambda r: float(r["eval_single_success"]) + float(r["eval_dual_success"]))
    last = rows[-1]
    cfg = json.loads((run_dir / "config.json").read_text())
    updates_per_env_step = cfg["updates_per_iter"] / (cfg["num_envs"] * cfg["steps_per_iter"])
    src = hit or best
    return {"minutes_to_success": round(float(hit["wall_s"]) / 60, 2) if hit else None,
            "single": float(src["eval_single_success"]), "dual": float(src["eval_dual_success"]),
            "env_steps": int(src["env_steps"]),
            "updates": int(max(0, int(src["env_steps"]) - cfg["warmup_env_steps"]) * updates_per_env_step),
            "best_at_minutes": round(float(best["wall_s"]) / 60, 2),
            "best_eval": [float(best["eval_single_success"]), float(best["eval_dual_success"])],
            "last_eval": [float(last["eval_single_success"]), float(last["eval_dual_success"])],
            "total_minutes": round(float(last["wall_s"]) / 60, 2),
            "curve": str(run_dir / "learning_curve.png")}


def train_fresh(seed: int, run_dir: pathlib.Path, cache: pathlib.Path) -> dict:
    """One ``python train.py`` of the cpu preset in its own process; its summary JSON."""
    env = {**os.environ, "MJX_GRASP_COMPILE_CACHE": str(cache)}
    env.pop("JAX_COMPILATION_CACHE_DIR", None)
    cmd = [sys.executable, str(ROOT / "train.py"), "--seed", str(seed), "--run-dir", str(run_dir), "--overwrite",
           "--no-progress", "--json"]
    out = subprocess.run(cmd, env=env, check=True, stdout=subprocess.PIPE, text=True).stdout
    return json.loads(out.strip().splitlines()[-1])


def main() -> None:
    from mjx_grasp import cli

    p = argparse.ArgumentParser()
    p.add_argument("--run-dir", type=pathlib.Path, default=pathlib.Path("runs/time_to_success"),
                   help="runs go to RUN_DIR/s<seed> (replaced: this benchmark owns the folder)")
    p.add_argument("--seeds", type=cli.bounded_int(1, 100, "--seeds"), default=1, help="train seeds 0..N-1 one after another")
    p.add_argument("--cached", action="store_true", help="then seed 0 again on its warm compile cache")
    p.add_argument("--from-run", type=pathlib.Path, nargs="+", default=None, help="read finished runs instead")
    args = p.parse_args()
    runs, trained = args.from_run, {}
    cached = None
    if runs is None:
        runs = []
        for seed in range(args.seeds):
            run_dir = args.run_dir / f"s{seed}"
            summary = train_fresh(seed, run_dir, args.run_dir / f"compile_cache_s{seed}")
            trained[run_dir] = {"timing_s": summary["timing_s"], "params_sha256": summary["params_sha256"]}
            runs.append(run_dir)
        if args.cached:
            run_dir = args.run_dir / "s0_cached"
            summary = train_fresh(0, run_dir, args.run_dir / "compile_cache_s0")
            cached = {**analyse(run_dir), "timing_s": summary["timing_s"]}
    results = [{**analyse(r), **trained.get(r, {})} for r in runs]
    for r in results[:-1]:
        print(json.dumps(r))
    last = dict(results[-1])
    minutes = [r["minutes_to_success"] for r in results]
    if len(results) > 1:
        reached = sorted(m for m in minutes if m is not None)
        last["median_minutes"] = float(np.median(reached)) if len(reached) == len(minutes) else None
        last["worst_minutes"] = max(reached) if len(reached) == len(minutes) else None
        last["minutes"] = minutes
        last["runs"] = len(results)
    if cached is not None:
        last["cached"] = cached
    print(json.dumps(last))


if __name__ == "__main__":
    main()
