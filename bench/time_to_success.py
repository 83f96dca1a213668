"""Wall-clock minutes (setup and compile included) until the default ``cpu`` preset's
evaluation (50 single-arm + 50 dual-arm episodes, action noise 0.01) first reaches the paper's
own success at that noise, 85.12 % single-arm and 95.17 % dual-arm (``evaluation.SUCCESS_BAR``).
Runs the preset, or reads a finished run's metrics with --from-run. Last line: JSON.

    python bench/time_to_success.py [--run-dir runs/tts] [--seeds 3] [--from-run RUN_DIR ...]

With several seeds (or runs) the last line adds the median and the worst minutes (None when a
run never reached the bar).
"""

from __future__ import annotations

import argparse
import json
import pathlib

import numpy as np

from mjx_grasp.evaluation import evaluation_rows, first_at_bar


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
            "total_minutes": round(float(last["wall_s"]) / 60, 2),
            "curve": str(run_dir / "learning_curve.png")}


def main() -> None:
    p = argparse.ArgumentParser()
    p.add_argument("--run-dir", type=pathlib.Path, default=pathlib.Path("runs/time_to_success"),
                   help="runs go to RUN_DIR/s<seed> (replaced: this benchmark owns the folder)")
    p.add_argument("--seeds", type=int, default=1, help="train seeds 0..N-1 one after another")
    p.add_argument("--from-run", type=pathlib.Path, nargs="+", default=None, help="read finished runs instead")
    args = p.parse_args()
    runs = args.from_run
    if runs is None:
        from mjx_grasp.config import preset, with_variant
        from mjx_grasp.training import train

        runs = []
        for seed in range(args.seeds):
            run_dir = args.run_dir / f"s{seed}"
            train(with_variant(preset("cpu"), seed=seed), run_dir, progress=True, overwrite=True)
            runs.append(run_dir)
    results = [analyse(r) for r in runs]
    for r in results[:-1]:
        print(json.dumps(r))
    last = dict(results[-1])
    minutes = [r["minutes_to_success"] for r in results]
    if len(results) > 1:
        reached = sorted(m for m in minutes if m is not None)
        last["median_minutes"] = float(np.median(reached)) if len(reached) == len(minutes) else None
        last["worst_minutes"] = max(reached) if len(reached) == len(minutes) else None
        last["runs"] = len(results)
    print(json.dumps(last))


if __name__ == "__main__":
    main()
