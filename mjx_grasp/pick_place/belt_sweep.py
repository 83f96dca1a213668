"""Pick-and-place success and cycle time against belt speed (``eval.py belt``).

Every (speed, object kind) cell is one ``replay_suite`` of its own episodes on the same seed,
so a speed's figures do not depend on which other speeds were run. Cells run in worker
processes (each loads the policy file itself: the policy is data, read with numpy alone).
"""

from __future__ import annotations

import concurrent.futures
import csv
import io
import json
import pathlib
from typing import Any

from mjx_grasp.config import BELT_REACHES, FOREIGN_KINDS
from mjx_grasp.files import atomic_write, worker_pool

SWEEP_FILES = ("belt_sweep.json", "belt_sweep.csv", "belt_sweep.md", "belt_sweep.png")
CSV_FIELDS = ("belt_speed", "kind", "episodes", "successes", "success_rate", "ci95_low", "ci95_high",
              "mean_cycle_time_s", "mean_reach_time_s", "failures")


def _cell(policy_path: str, kind: str, speed: float, episodes: int, seed: int, belt_reach: str) -> dict[str, Any]:
    """One kind at one speed: the pick-and-place suite's summary of it (run in a worker process)."""
    from mjx_grasp.config import SequenceConfig
    from mjx_grasp.pick_place.suite import replay_suite
    from mjx_grasp.rundir import load_trained

    policy, trained = load_trained(pathlib.Path(policy_path))
    out = replay_suite(policy, kind, episodes, seed, belt_speed=speed, env=trained.env,
                       seq=SequenceConfig(belt_reach=belt_reach))
    entry = out["by_class"][kind]
    phases = entry["mean_phase_time_s"] or {}
    return {"belt_speed": speed, "kind": kind, "episodes": entry["episodes"], "successes": entry["successes"],
            "success_rate": entry["success_rate"], "ci95_low": entry["ci95"][0], "ci95_high": entry["ci95"][1],
            "mean_cycle_time_s": entry["mean_cycle_time_s"], "mean_reach_time_s": phases.get("reach"),
            "mean_phase_time_s": entry["mean_phase_time_s"], "failures": out["failures"]}


def belt_sweep(policy_path: pathlib.Path, speeds: list[float], episodes: int, seed: int,
               kinds: tuple[str, ...] = FOREIGN_KINDS, workers: int = 1, progress: bool = False,
               belt_reach: str = BELT_REACHES[0]) -> dict[str, Any]:
    """Pick-and-place success per kind at each belt speed, ``episodes`` per cell, and the cycle times;
    ``belt_reach``: how the reach meets the object (``SequenceConfig.belt_reach``)."""
    jobs = [(str(policy_path), kind, float(v), episodes, seed, belt_reach) for v in speeds for kind in kinds]
    bar = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(total=len(jobs), desc="belt sweep", unit="cell")
    cells: list[dict[str, Any]] = []
    if workers <= 1:
        for job in jobs:
            cells.append(_cell(*job))
            if bar is not None:
                bar.update()
    else:
        with worker_pool(workers) as pool:
            futures = [pool.submit(_cell, *job) for job in jobs]
            for f in concurrent.futures.as_completed(futures):
                cells.append(f.result())
                if bar is not None:
                    bar.update()
    if bar is not None:
        bar.close()
    cells.sort(key=lambda c: (c["belt_speed"], kinds.index(c["kind"])))
    below = [v for v in sorted(set(speeds)) if any(c["success_rate"] < 0.5 for c in cells if c["belt_speed"] == v)]
    return {"policy": str(policy_path), "belt_reach": belt_reach, "episodes_per_cell": episodes, "seed": seed,
            "speeds": sorted(set(speeds)),
            "kinds": list(kinds), "cells": cells, "first_speed_below_50pct": below[0] if below else None}


def sweep_csv(result: dict[str, Any]) -> str:
    buf = io.StringIO()
    w = csv.DictWriter(buf, fieldnames=CSV_FIELDS, extrasaction="ignore", lineterminator="\n")
    w.writeheader()
    for c in result["cells"]:
        w.writerow({**c, "failures": ";".join(f"{k}:{n}" for k, n in c["failures"].items())})
    return buf.getvalue()


def sweep_markdown(result: dict[str, Any]) -> str:
    """Success (95 % Wilson interval) and mean cycle time of the successful picks, kind by speed."""
    kinds = result["kinds"]
    lines = ["| belt speed (m/s) | " + " | ".join(kinds) + " |", "| --- |" + " --- |" * len(kinds)]
    for v in result["speeds"]:
        row = []
        for kind in kinds:
            c = next(c for c in result["cells"] if c["belt_speed"] == v and c["kind"] == kind)
            cycle = f", {c['mean_cycle_time_s']:.1f} s" if c["mean_cycle_time_s"] is not None else ""
            row.append(f"{100 * c['success_rate']:.0f} % [{100 * c['ci95_low']:.0f}, {100 * c['ci95_high']:.0f}]{cycle}")
        lines.append(f"| {v:g} | " + " | ".join(row) + " |")
    lines.append("")
    lines.append(f"{result['episodes_per_cell']} episodes per cell, seed {result['seed']}; success [95 % Wilson "
                 "interval], then the mean cycle time (reach to release) of the successful picks.")
    return "\n".join(lines) + "\n"


def plot_sweep(result: dict[str, Any], path: pathlib.Path) -> pathlib.Path:
    """Success against belt speed, one line per kind, with the Wilson intervals."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from mjx_grasp.media import save_figure

    fig, ax = plt.subplots(figsize=(6.4, 4.0))
    for kind in result["kinds"]:
        cs = [c for c in result["cells"] if c["kind"] == kind]
        v = [c["belt_speed"] for c in cs]
        p = [100 * c["success_rate"] for c in cs]
        err = [[100 * (c["success_rate"] - c["ci95_low"]) for c in cs], [100 * (c["ci95_high"] - c["success_rate"]) for c in cs]]
        ax.errorbar(v, p, yerr=err, marker="o", capsize=3, label=kind.replace("_", " "))
    ax.axhline(50, color="grey", lw=0.8, ls=":")
    ax.set_xlabel("belt speed (m/s)")
    ax.set_ylabel("pick-and-place success (%)")
    ax.set_ylim(-3, 103)
    ax.set_title(f"Pick success on a moving belt ({result['episodes_per_cell']} episodes per point)")
    ax.legend()
    ax.grid(alpha=0.3)
    return save_figure(fig, path)


def write_sweep(result: dict[str, Any], out: pathlib.Path) -> list[str]:
    """The sweep's JSON, CSV, markdown table and PNG in ``out`` (each written atomically)."""
    out.mkdir(parents=True, exist_ok=True)
    atomic_write(out / "belt_sweep.json", json.dumps(result, indent=1) + "\n")
    atomic_write(out / "belt_sweep.csv", sweep_csv(result))
    atomic_write(out / "belt_sweep.md", sweep_markdown(result))
    plot_sweep(result, out / "belt_sweep.png")
    return [str(out / name) for name in SWEEP_FILES]
