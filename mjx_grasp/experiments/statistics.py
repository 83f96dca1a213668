"""The suites' statistics: means over seeds with 95 % intervals, the reference variant's gains
over each baseline with bootstrap intervals and their verdicts, and the measures read off a
run's training-time evaluations."""

from __future__ import annotations

import math
import pathlib
from typing import Any

import numpy as np

from mjx_grasp.evaluation import evaluation_rows, first_at_bar
from mjx_grasp.experiments.suites import EARLY_FRACTION, SUITES


def mean_ci(values: list[float | None], bounds: tuple[float, float] | None = None) -> dict[str, Any]:
    """Mean over seeds with a 95 % Student-t interval (None with one seed), cut to ``bounds``
    (a success rate cannot pass 100 %, however few the seeds)."""
    x = np.asarray([v for v in values if v is not None], float)
    if len(x) == 0:
        return {"mean": None, "ci95": None, "n": 0}
    if len(x) == 1:
        return {"mean": float(x[0]), "ci95": None, "n": 1}
    from scipy import stats

    half = float(stats.t.ppf(0.975, len(x) - 1) * x.std(ddof=1) / math.sqrt(len(x)))
    lo, hi = float(x.mean() - half), float(x.mean() + half)
    if bounds is not None:
        lo, hi = max(lo, bounds[0]), min(hi, bounds[1])
    return {"mean": float(x.mean()), "ci95": [lo, hi], "n": len(x)}


def _bootstrap_diff(a: list[float], b: list[float], fn, n: int = 4000) -> list[float] | None:
    """95 % percentile bootstrap interval of fn(mean a, mean b), resampling seeds."""
    a, b = np.asarray(a, float), np.asarray(b, float)
    if len(a) < 2 or len(b) < 2:
        return None
    rng = np.random.default_rng(0)
    ma = a[rng.integers(0, len(a), (n, len(a)))].mean(1)
    mb = b[rng.integers(0, len(b), (n, len(b)))].mean(1)
    d = fn(ma, mb)
    return [float(np.percentile(d, 2.5)), float(np.percentile(d, 97.5))]


def aggregate(suite: str, runs: list[dict]) -> dict[str, Any]:
    names = [v.name for v in SUITES[suite] if any(r["variant"] == v.name for r in runs)]
    per = {}
    for name in names:
        rs = [r for r in runs if r["variant"] == name]
        per[name] = {"seeds": len(rs)}
        for mode in ("single", "dual"):
            per[name][f"{mode}_success_pct"] = mean_ci([100 * r["test"][mode]["success_rate"] for r in rs], (0.0, 100.0))
            per[name][f"{mode}_steps"] = mean_ci([r["test"][mode]["mean_steps"] for r in rs], (0.0, math.inf))
        reached = [r.get("env_steps_to_bar") for r in rs if r.get("env_steps_to_bar") is not None]
        per[name]["reached_bar"] = len(reached)
        per[name]["env_steps_to_bar"] = mean_ci(reached, (0.0, math.inf))
        for key, values in _measures(rs).items():
            bounds = (0.0, math.inf) if key == "env_steps_to_bar_or_budget" else (0.0, 100.0)
            per[name][key] = mean_ci(values, bounds)
    ours = names[0] if names else None  # the proposed method comes first in each suite
    gains = {}
    for name in names[1:]:
        g = {}
        for mode in ("single", "dual"):
            a = [100 * r["test"][mode]["success_rate"] for r in runs if r["variant"] == ours]
            b = [100 * r["test"][mode]["success_rate"] for r in runs if r["variant"] == name]
            g[f"{mode}_points"] = {"value": float(np.mean(a) - np.mean(b)),
                                   "ci95": _bootstrap_diff(a, b, lambda x, y: x - y)}
            sa = [r["test"][mode]["mean_steps"] for r in runs if r["variant"] == ours and r["test"][mode]["mean_steps"]]
            sb = [r["test"][mode]["mean_steps"] for r in runs if r["variant"] == name and r["test"][mode]["mean_steps"]]
            # the paper's way: fewer steps relative to the baseline, in %
            g[f"{mode}_steps_pct"] = ({"value": float(100 * (np.mean(sb) - np.mean(sa)) / np.mean(sb)),
                                       "ci95": _bootstrap_diff(sa, sb, lambda x, y: 100 * (y - x) / y)}
                                      if sa and sb else {"value": None, "ci95": None})
        mine, theirs = _measures([r for r in runs if r["variant"] == ours]), _measures([r for r in runs if r["variant"] == name])
        for key in mine:
            a, b = [x for x in mine[key] if x is not None], [x for x in theirs[key] if x is not None]
            if key == "env_steps_to_bar_or_budget":  # the paper's way: fewer, in % of the baseline
                value = float(100 * (np.mean(b) - np.mean(a)) / np.mean(b)) if a and b else None
                ci = _bootstrap_diff(a, b, lambda x, y: 100 * (y - x) / y)
                g["env_steps_to_bar_pct_fewer"] = {"value": value, "ci95": ci, "verdict": verdict(ci)}
            else:
                ci = _bootstrap_diff(a, b, lambda x, y: x - y)
                g[f"{key}_points"] = {"value": float(np.mean(a) - np.mean(b)) if a and b else None, "ci95": ci,
                                      "verdict": verdict(ci)}
        gains[name] = g
    return {"suite": suite, "variants": per, "reference": ours, "gains_over": gains}


MEASURES = ("robust_single_pct", "robust_dual_pct", "early_single_pct", "early_dual_pct", "auc_pct",
            "env_steps_to_bar_or_budget")


def _measures(runs: list[dict]) -> dict[str, list[float | None]]:
    """The pre-registered measures of each run (the README records them), success in %."""
    pct = lambda x: None if x is None else 100 * x
    robust = lambda r, m: pct(r["robust_test"][m]["success_rate"]) if "robust_test" in r else None
    return {"robust_single_pct": [robust(r, "single") for r in runs], "robust_dual_pct": [robust(r, "dual") for r in runs],
            "early_single_pct": [pct(r.get("early_single")) for r in runs],
            "early_dual_pct": [pct(r.get("early_dual")) for r in runs],
            "auc_pct": [pct(r.get("eval_auc")) for r in runs],
            "env_steps_to_bar_or_budget": [r.get("env_steps_to_bar_or_budget") for r in runs]}


def env_steps_to_bar(run_dir: str) -> int | None:
    """Env steps at the run's first training-time evaluation at ``evaluation.SUCCESS_BAR``."""
    row = first_at_bar(pathlib.Path(run_dir))
    return int(row["env_steps"]) if row is not None else None


def curve_measures(run_dir: str, budget: int) -> dict[str, Any]:
    """The pre-registered measures read off a run's training-time evaluations: success at
    ``EARLY_FRACTION`` of the budget (the last evaluation at or before it), the area under the
    evaluation curve (mean over evaluations of the mean of both modes' success), and the env
    steps to the bar counting a run that never reached it at its budget."""
    rows = evaluation_rows(pathlib.Path(run_dir))
    early = [r for r in rows if int(r["env_steps"]) <= EARLY_FRACTION * budget]
    at_bar = env_steps_to_bar(run_dir)
    both = [0.5 * (float(r["eval_single_success"]) + float(r["eval_dual_success"])) for r in rows]
    return {"early_single": float(early[-1]["eval_single_success"]) if early else None,
            "early_dual": float(early[-1]["eval_dual_success"]) if early else None,
            "eval_auc": float(np.mean(both)) if both else None,
            "env_steps_to_bar_or_budget": at_bar if at_bar is not None else budget}


def verdict(ci: list[float] | None) -> str:
    """The pre-registered reading of a gain's 95 % interval."""
    if not ci:
        return "not shown"
    return "holds" if ci[0] > 0 else "contradicted" if ci[1] < 0 else "not shown"
