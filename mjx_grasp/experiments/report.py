"""A suite's files: ``results.csv`` (one row per run), ``results.json`` (runs, per-variant
means, gains), the two plots (``mjx_grasp.media``) and ``report.md``, our tables beside the
paper's numbers."""

from __future__ import annotations

import csv
import json
import pathlib
from typing import Any

from mjx_grasp.evaluation import SUCCESS_BAR
from mjx_grasp.experiments.statistics import MEASURES, aggregate
from mjx_grasp.experiments.suites import EARLY_FRACTION, PAPER_GAIN, PAPER_SUCCESS, ROBUST_NOISE, TEST_NOISE, TEST_SEED
from mjx_grasp.files import atomic_path, atomic_write
from mjx_grasp.media import plot_reward_curves, plot_success_steps

RUN_FIELDS = ("variant", "seed", "env_steps", "train_wall_s", "best_at_env_steps", "env_steps_to_bar", "single_success",
              "single_ci_lo", "single_ci_hi", "single_steps", "dual_success", "dual_ci_lo", "dual_ci_hi", "dual_steps",
              "robust_single", "robust_dual", "early_single", "early_dual", "eval_auc", "env_steps_to_bar_or_budget",
              "run_dir")


def write_json(path: pathlib.Path, obj: Any) -> None:
    atomic_write(path, json.dumps(obj, indent=1))


def write_results(suite: str, runs: list[dict], out: pathlib.Path, final: bool = False) -> dict[str, Any]:
    rows = []
    for r in runs:
        t = r["test"]
        rows.append({"variant": r["variant"], "seed": r["seed"], "env_steps": r["env_steps"],
                     "train_wall_s": r["train_wall_s"], "best_at_env_steps": r["best_at_env_steps"],
                     "env_steps_to_bar": r.get("env_steps_to_bar"),
                     **{f"{m}_{k}": v for m in ("single", "dual") for k, v in
                        (("success", t[m]["success_rate"]), ("ci_lo", t[m]["ci95"][0]), ("ci_hi", t[m]["ci95"][1]),
                         ("steps", t[m]["mean_steps"]))},
                     **{f"robust_{m}": r["robust_test"][m]["success_rate"] if "robust_test" in r else None
                        for m in ("single", "dual")},
                     **{k: r.get(k) for k in ("early_single", "early_dual", "eval_auc", "env_steps_to_bar_or_budget")},
                     "run_dir": r["run_dir"]})
    with atomic_path(out / "results.csv") as tmp, open(tmp, "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=RUN_FIELDS)
        w.writeheader()
        w.writerows(rows)
    agg = aggregate(suite, runs)
    result = {"suite": suite, "runs": rows, "summary": agg, "paper": {"success_pct": PAPER_SUCCESS, "gains": PAPER_GAIN},
              "success_bar": SUCCESS_BAR,
              "train_eval_episodes": runs[0]["config"]["eval_episodes"] if runs else None,
              "test": {"episodes_per_mode": runs[0]["test"]["single"]["episodes"] if runs else None,
                       "seed": TEST_SEED, "noise": TEST_NOISE}}
    write_json(out / "results.json", result)
    if final:
        plot_reward_curves(runs, out / "reward_curves.png")
        plot_success_steps(agg, out / "success_steps.png")
        atomic_write(out / "report.md", report_markdown(result))
    return result


# ------------------------------------------------------------------------- tables -----
REPORT_COLUMNS = ("Algorithm", "Seeds", "Single-arm success (%)", "Paper single (%)", "Dual-arm success (%)",
                  "Paper dual (%)", "Single-arm steps", "Dual-arm steps")


GAIN_COLUMNS = ("Baseline", "Single success (pts)", "Paper", "Dual success (pts)", "Paper", "Single steps (% fewer)",
                "Paper", "Dual steps (% fewer)", "Paper")
SPEED_COLUMNS = ("Algorithm", "Seeds at the bar", "Env steps to the bar (thousands)")


def _table_head(columns: tuple[str, ...]) -> list[str]:
    """A markdown table's header and rule."""
    return ["| " + " | ".join(columns) + " |", "|" + "---|" * len(columns)]


def _fmt(value: float | None, ci: list[float] | None, spec: str) -> str:
    """``value [lo, hi]`` in the format ``spec``; "-" when there is no value."""
    if value is None:
        return "-"
    text = format(value, spec)
    if ci:
        text += f" [{format(ci[0], spec)}, {format(ci[1], spec)}]"
    return text


def _fmt_mean(s: dict | None) -> str:
    return _fmt(None if s is None else s.get("mean"), None if s is None else s.get("ci95"), ".1f")


def _fmt_gain(g: dict | None) -> str:
    return _fmt(None if g is None else g.get("value"), None if g is None else g.get("ci95"), "+.2f")


MEASURE_COLUMNS = ("Algorithm", "Seeds", f"Single, noise {ROBUST_NOISE} (%)", f"Dual, noise {ROBUST_NOISE} (%)",
                   f"Single at {EARLY_FRACTION:.0%} (%)", f"Dual at {EARLY_FRACTION:.0%} (%)", "Curve area (%)",
                   "Env steps to the bar (thousands)")
MEASURE_GAINS = (("robust_single_pct_points", "single, noise 0.05 (pts)"), ("robust_dual_pct_points", "dual, noise 0.05 (pts)"),
                 ("early_single_pct_points", "single early (pts)"), ("early_dual_pct_points", "dual early (pts)"),
                 ("auc_pct_points", "curve area (pts)"), ("env_steps_to_bar_pct_fewer", "env steps to the bar (% fewer)"))


def _measures_markdown(result: dict) -> list[str]:
    """The pre-registered measures (the README records them): per variant, then the
    reference's gain over each baseline with its verdict."""
    agg = result["summary"]
    lines = ["", "## The pre-registered measures", "",
             f"Fixed before any run (docs/experiments.md): test success under the run's completion rule at "
             f"action noise {ROBUST_NOISE} (same test episodes), the training-time evaluation at "
             f"{EARLY_FRACTION:.0%} of the budget, the area under the evaluation curve (mean success of both modes "
             "over all evaluations), and env steps to the paper's bar (a run that never reached it counts at its "
             "budget). Means over seeds, 95 % intervals.", "", *_table_head(MEASURE_COLUMNS)]
    for name, v in agg["variants"].items():
        steps = v.get("env_steps_to_bar_or_budget") or {}
        cell = "-" if steps.get("mean") is None else _fmt(steps["mean"] / 1e3, [c / 1e3 for c in steps["ci95"]]
                                                           if steps.get("ci95") else None, ".0f")
        lines.append("| " + " | ".join([name, str(v["seeds"]), *(_fmt_mean(v.get(k)) for k in MEASURES[:5]), cell]) + " |")
    if agg["gains_over"]:
        lines += ["", f"{agg['reference']} against each baseline on these measures (95 % bootstrap intervals; "
                      "a claim holds when the interval lies above 0, is contradicted below 0, is not shown otherwise):",
                  "", *_table_head(("Baseline", "Measure", "Gain", "Verdict"))]
        for name, g in agg["gains_over"].items():
            for key, label in MEASURE_GAINS:
                if key in g:
                    lines.append(f"| {name} | {label} | {_fmt_gain(g[key])} | {g[key]['verdict']} |")
    return lines


def report_markdown(result: dict) -> str:
    agg, suite = result["summary"], result["suite"]
    test = result["test"]
    lines = [f"# {suite} suite", "",
             f"Test: {test['episodes_per_mode']} single-arm and {test['episodes_per_mode']} dual-arm episodes per run "
             f"(test seed {test['seed']}, action noise {test['noise']}), each run's best policy. "
             "Means over seeds with 95 % Student-t intervals in brackets (cut at 0 and 100 %). The paper's "
             "numbers come from its "
             "PyBullet scene and one run; baselines' paper success is P-MATD3's minus the reported gain.", "",
             *_table_head(REPORT_COLUMNS)]
    for name, v in agg["variants"].items():
        paper = PAPER_SUCCESS.get(name) if suite == "compare" else None
        lines.append("| " + " | ".join([
            name, str(v["seeds"]), _fmt_mean(v["single_success_pct"]), f"{paper['single']:.2f}" if paper else "-",
            _fmt_mean(v["dual_success_pct"]), f"{paper['dual']:.2f}" if paper else "-",
            _fmt_mean(v["single_steps"]), _fmt_mean(v["dual_steps"])]) + " |")
    ref = agg["reference"]
    if agg["gains_over"]:
        lines += ["", f"## {ref} against each baseline", "",
                  "Success gain in percentage points; steps as % fewer than the baseline (the paper's way); "
                  "95 % bootstrap intervals over seeds.", "",
                  *_table_head(GAIN_COLUMNS)]
        for name, g in agg["gains_over"].items():
            p = PAPER_GAIN.get(name) if suite == "compare" else None
            cell = (lambda k, p=p: f"{p[k]:+.2f}" if p else "-")
            lines.append("| " + " | ".join([
                name, _fmt_gain(g["single_points"]), cell("single_points"), _fmt_gain(g["dual_points"]),
                cell("dual_points"), _fmt_gain(g["single_steps_pct"]), cell("single_steps_pct"),
                _fmt_gain(g["dual_steps_pct"]), cell("dual_steps_pct")]) + " |")
    bar = result["success_bar"]
    lines += ["", "## Learning speed", "",
              f"Env steps until a run's training-time evaluation ({result['train_eval_episodes']} episodes "
              f"per mode, its own evaluation seed) first reached the paper's success at noise 0.01, "
              f"{100 * bar['single']:.2f} % single-arm and {100 * bar['dual']:.2f} % dual-arm; mean over the seeds "
              "that reached it.", "", *_table_head(SPEED_COLUMNS)]
    for name, v in agg["variants"].items():
        s = v["env_steps_to_bar"]
        cell = "-" if s["mean"] is None else _fmt(s["mean"] / 1e3, [c / 1e3 for c in s["ci95"]] if s["ci95"] else None, ".0f")
        lines.append(f"| {name} | {v['reached_bar']} / {v['seeds']} | {cell} |")
    lines += _measures_markdown(result)
    if suite == "ablation":
        lines += ["", "The paper reports the ablation as reward curves only (its Fig. 11); see reward_curves.png."]
    lines += ["", "![reward curves](reward_curves.png)", "", "![success and steps](success_steps.png)", ""]
    return "\n".join(lines)
