"""Wall-clock minutes (setup and compile included) until the default ``cpu`` preset's
evaluation (50 single-arm + 50 dual-arm episodes, action noise 0.01) first reaches the paper's
own success at that noise, 85.12 % single-arm and 95.17 % dual-arm (``evaluation.SUCCESS_BAR``).
Runs the preset, or reads a finished run's metrics with --from-run. Last line: JSON.

    python bench/time_to_success.py [--run-dir runs/tts] [--from-run RUN_DIR]
"""

from __future__ import annotations

import argparse
import json
import pathlib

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
    p.add_argument("--run-dir", type=pathlib.Path, default=pathlib.Path("runs/time_to_success"))
    p.add_argument("--from-run", type=pathlib.Path, default=None)
    args = p.parse_args()
    run_dir = args.from_run
    if run_dir is None:
        from mjx_grasp.config import preset
        from mjx_grasp.training import train

        run_dir = args.run_dir
        train(preset("cpu"), run_dir, progress=True)
    print(json.dumps(analyse(run_dir)))


if __name__ == "__main__":
    main()
