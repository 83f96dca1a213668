"""Removal rate against arrival rate (``eval.py conveyor-sweep``): one conveyor run per rate on
the same seed, each in its own worker process (the policy is data, read with numpy alone)."""

from __future__ import annotations

import concurrent.futures
import json
import pathlib
from typing import Any

from mjx_grasp.config import BELT_REACHES, CellConfig
from mjx_grasp.files import atomic_write, worker_pool

SWEEP_FILES = ("conveyor_sweep.json", "conveyor_sweep.md", "conveyor_sweep.png")
GOOD_REMOVAL = 0.9  # the sweep reports the largest rate that removes at least this share


def _run(policy_path: str, rate: float, minutes: float, belt_speed: float, seed: int, belt_reach: str,
         placement: str, reach_hold: int | None) -> dict[str, Any]:
    import os

    os.environ.setdefault("MUJOCO_GL", "egl")
    from mjx_grasp.cell.run import run_conveyor
    from mjx_grasp.config import CellConfig, SequenceConfig
    from mjx_grasp.rundir import load_trained

    policy, trained = load_trained(pathlib.Path(policy_path))
    cfg = CellConfig(belt_speed=belt_speed, rate=rate, minutes=minutes, placement=placement, reach_hold_steps=reach_hold)
    summary, _ = run_conveyor(policy, cfg, seed, trained.env, SequenceConfig(belt_reach=belt_reach))
    return summary


def conveyor_sweep(policy_path: pathlib.Path, rates: list[float], minutes: float, belt_speed: float, seed: int,
                   workers: int = 1, progress: bool = False, belt_reach: str = BELT_REACHES[0],
                   placement: str = CellConfig.placement, reach_hold: int | None = CellConfig.reach_hold_steps
                   ) -> dict[str, Any]:
    jobs = [(str(policy_path), float(r), minutes, belt_speed, seed, belt_reach, placement, reach_hold)
            for r in sorted(set(rates))]
    bar = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(total=len(jobs), desc="conveyor sweep", unit="rate")
    runs: list[dict[str, Any]] = []
    with worker_pool(max(1, workers)) as pool:
        for f in concurrent.futures.as_completed([pool.submit(_run, *job) for job in jobs]):
            runs.append(f.result())
            if bar is not None:
                bar.update()
    if bar is not None:
        bar.close()
    runs.sort(key=lambda r: r["rate_per_minute"])
    good = [r["rate_per_minute"] for r in runs if r["removal_rate"] >= GOOD_REMOVAL]
    return {"policy": str(policy_path), "belt_speed": belt_speed, "belt_reach": belt_reach, "minutes": minutes,
            "seed": seed, "placement": placement, "reach_hold_steps": reach_hold, "runs": runs,
            "largest_rate_removing_90pct": max(good) if good else None}


def sweep_markdown(result: dict[str, Any]) -> str:
    lines = ["| arrivals / min | objects | removed | removal [95 % CI] | most any dispatcher could remove "
             "| picks / min (arm 1, arm 2) | utilisation (arm 1, arm 2) | arm-arm contacts |",
             "| --- | --- | --- | --- | --- | --- | --- | --- |"]
    for r in result["runs"]:
        lo, hi = r["ci95"]
        per = r["picks_per_minute_per_arm"]
        use = r["arm_utilisation"]
        cap = r.get("capacity", {})
        most = "-" if cap.get("most_removable") is None else \
            f"{cap['most_removable']} ({100 * cap['most_removable_rate']:.0f} %)"
        lines.append(f"| {r['rate_per_minute']:g} | {r['objects']} | {r['removed']} | {100 * r['removal_rate']:.0f} % "
                     f"[{100 * lo:.0f}, {100 * hi:.0f}] | {most} | {r['picks_per_minute']} ({per['arm1']}, {per['arm2']}) | "
                     f"{use['arm1']:.2f}, {use['arm2']:.2f} | {r['arm_arm_contacts']} |")
    return "\n".join(lines) + "\n"


def plot_sweep(result: dict[str, Any], path: pathlib.Path) -> pathlib.Path:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from mjx_grasp.media import save_figure

    runs = result["runs"]
    x = [r["rate_per_minute"] for r in runs]
    fig, ax = plt.subplots(figsize=(7, 4.2))
    y = [100 * r["removal_rate"] for r in runs]
    lo = [100 * (r["removal_rate"] - r["ci95"][0]) for r in runs]
    hi = [100 * (r["ci95"][1] - r["removal_rate"]) for r in runs]
    ax.errorbar(x, y, yerr=[lo, hi], marker="o", capsize=3, label="removed (95 % CI)")
    bound = [(r["rate_per_minute"], 100 * r["capacity"]["most_removable_rate"]) for r in runs
             if r.get("capacity", {}).get("most_removable_rate") is not None]
    if bound:
        ax.plot(*zip(*bound), color="tab:green", ls=":", marker="^", label="the most any dispatcher could remove")
    ax.legend(loc="lower left", fontsize=8)
    ax.axhline(100 * GOOD_REMOVAL, color="grey", ls="--", lw=1)
    ax.set_xlabel("foreign objects arriving per minute")
    ax.set_ylabel("removed (%)")
    ax.set_ylim(0, 105)
    ax.grid(alpha=0.3)
    ax2 = ax.twinx()
    ax2.plot(x, [r["picks_per_minute"] for r in runs], color="tab:orange", marker="s", label="picks / min")
    ax2.set_ylabel("picks per minute (both arms)", color="tab:orange")
    placement = result.get("placement", "table")
    hold = result.get("reach_hold_steps")
    extra = ("" if placement == "table" else ", into chutes and the trough") + ("" if hold is None else f", hold {hold}")
    ax.set_title(f"belt {result['belt_speed']} m/s, {result['minutes']:g} simulated minutes per rate, seed {result['seed']}"
                 + extra, fontsize=10)
    fig.tight_layout()
    out = save_figure(fig, path)
    plt.close(fig)
    return out


def write_sweep(result: dict[str, Any], out: pathlib.Path) -> list[str]:
    atomic_write(out / SWEEP_FILES[0], json.dumps(result, indent=1) + "\n")
    atomic_write(out / SWEEP_FILES[1], sweep_markdown(result))
    plot_sweep(result, out / SWEEP_FILES[2])
    return [str(out / n) for n in SWEEP_FILES]
