"""The paper's comparison and ablation, over several seeds (SPEC 4 and 6).

    compare:  P-MATD3 (MATD3 + PER)  vs  MATD3  vs  MADDPG          (all with the guidance reward)
    ablation: P-L-MATD3 (PER + guidance), L-MATD3 (guidance), P-MATD3 (PER), MATD3 (neither)

Each (variant, seed) trains in a run directory of the run pool (``OUT/runs`` unless given),
named by what it trains, ``<algo>[-per][-guidance]-s<seed>-<hash of the whole config>``, and
is then tested on a fixed set of test episodes (50 per mode, action noise 0.01) with its best
policy. The test seed differs from the training-time evaluation seed that picked the best
policy, so the reported numbers are not the ones the selection saw. Every finished run leaves
``result.json``; a suite that is started again skips finished runs and resumes an interrupted
one from its checkpoint, so an interrupted suite loses at most one checkpoint interval. Two
suites given the same pool share the runs they have in common: the ablation's P-L-MATD3 and
L-MATD3 are the comparison's P-MATD3 and MATD3.

Besides the test, each run reports how fast it learned: the env steps at which its
training-time evaluation first reached the paper's own success at noise 0.01 in both modes
(``evaluation.SUCCESS_BAR``), the sample-efficiency that PER and the guidance reward are for.

And the measures fixed before the 5-seed suites (README, "History"), where the variants can
still differ when the test at noise 0.01 saturates: the test under action noise 0.05
(``ROBUST_NOISE``), the training-time evaluation at a quarter of the budget, the area under the
evaluation curve, and env steps to the bar counting a run that never got there at its budget;
each gain with a 95 % bootstrap interval and the verdict the README fixed.

Outputs: ``results.csv`` (one row per run), ``results.json`` (runs, per-variant means with 95 %
intervals over seeds, improvements), ``reward_curves.png``, ``success_steps.png`` and
``report.md`` (our table beside the paper's numbers).
"""

from __future__ import annotations

import csv
import hashlib
import json
import math
import pathlib
from dataclasses import dataclass
from typing import Any

import numpy as np

from mjx_grasp.config import AgentConfig, EnvConfig, RewardConfig, TrainConfig, preset, to_dict, to_json, with_variant
from mjx_grasp.evaluation import SUCCESS_BAR, evaluation_rows, first_at_bar
from mjx_grasp.export import actor_params
from mjx_grasp.files import atomic_path, atomic_write
from mjx_grasp.media import save_figure
from mjx_grasp.rundir import RunDir, load_trained, read_config

TEST_SEED = 2025  # the test episodes; training evaluates (and picks its best policy) on cfg.eval_seed
TEST_EPISODES = 50
TEST_NOISE = 0.01
# The measures fixed before the 5-seed suites (README, "History"): where the variants can differ.
ROBUST_NOISE = 0.05  # robust success: the test episodes under this action noise, the run's own rule
EARLY_FRACTION = 0.25  # early success: the training-time evaluation at this fraction of the budget


@dataclass(frozen=True)
class Variant:
    name: str
    algo: str
    per: bool
    guidance: bool


SUITES: dict[str, tuple[Variant, ...]] = {
    "compare": (Variant("P-MATD3", "matd3", True, True), Variant("MATD3", "matd3", False, True),
                Variant("MADDPG", "maddpg", False, True)),
    "ablation": (Variant("P-L-MATD3", "matd3", True, True), Variant("L-MATD3", "matd3", False, True),
                 Variant("P-MATD3", "matd3", True, False), Variant("MATD3", "matd3", False, False)),
}
# What the paper reports (its PyBullet scene): P-MATD3's success at noise 0.01 (Table 3) and its
# gains over the baselines (Fig. 6-7): success in points, steps in % fewer. The baselines'
# success is derived from the two (P-MATD3 minus the gain).
PAPER_SUCCESS = {"P-MATD3": {"single": 85.12, "dual": 95.17}}
PAPER_GAIN = {"MATD3": {"single_points": 7.1, "dual_points": 5.58, "single_steps_pct": 11.44, "dual_steps_pct": 11.6},
              "MADDPG": {"single_points": 9.94, "dual_points": 9.84, "single_steps_pct": 12.77, "dual_steps_pct": 18.92}}
for _name, _gain in PAPER_GAIN.items():
    PAPER_SUCCESS[_name] = {m: round(PAPER_SUCCESS["P-MATD3"][m] - _gain[f"{m}_points"], 2) for m in ("single", "dual")}


def quick_config() -> TrainConfig:
    """A few thousand env steps with small networks: every file of a suite, in seconds."""
    easy = RewardConfig(done_radius=0.05, done_hold_steps=5)
    return TrainConfig(total_env_steps=2048, num_envs=16, steps_per_iter=8, updates_per_iter=4, replay_capacity=4096,
                       warmup_env_steps=512, eval_every_env_steps=1024, eval_episodes=4, checkpoint_every_iters=8,
                       env=EnvConfig(reward=easy),
                       agent=AgentConfig(batch_size=32, actor_hidden=(32, 32), critic_hidden=(32, 32)))


def variant_config(base: TrainConfig, v: Variant, seed: int, total_env_steps: int | None = None) -> TrainConfig:
    return with_variant(base, algo=v.algo, per=v.per, guidance=v.guidance, seed=seed, total_env_steps=total_env_steps)


def run_name(cfg: TrainConfig) -> str:
    """Readable and unique: what a run trains, and a hash of its whole configuration."""
    digest = hashlib.sha256(to_json(cfg).encode()).hexdigest()[:8]
    a = cfg.agent
    return f"{a.algo}{'-per' if a.per else ''}{'-guidance' if cfg.env.reward.use_guidance else ''}-s{cfg.seed}-{digest}"


def _write_json(path: pathlib.Path, obj: Any) -> None:
    atomic_write(path, json.dumps(obj, indent=1))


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
    _write_json(result_path, result)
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


# ------------------------------------------------------------------------- tables -----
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
    """The pre-registered measures of each run (README, "History"), success in %."""
    pct = lambda x: None if x is None else 100 * x
    robust = lambda r, m: pct(r["robust_test"][m]["success_rate"]) if "robust_test" in r else None
    return {"robust_single_pct": [robust(r, "single") for r in runs], "robust_dual_pct": [robust(r, "dual") for r in runs],
            "early_single_pct": [pct(r.get("early_single")) for r in runs],
            "early_dual_pct": [pct(r.get("early_dual")) for r in runs],
            "auc_pct": [pct(r.get("eval_auc")) for r in runs],
            "env_steps_to_bar_or_budget": [r.get("env_steps_to_bar_or_budget") for r in runs]}


RUN_FIELDS = ("variant", "seed", "env_steps", "train_wall_s", "best_at_env_steps", "env_steps_to_bar", "single_success",
              "single_ci_lo", "single_ci_hi", "single_steps", "dual_success", "dual_ci_lo", "dual_ci_hi", "dual_steps",
              "robust_single", "robust_dual", "early_single", "early_dual", "eval_auc", "env_steps_to_bar_or_budget",
              "run_dir")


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
    _write_json(out / "results.json", result)
    if final:
        plot_reward_curves(runs, out / "reward_curves.png")
        plot_success_steps(agg, out / "success_steps.png")
        atomic_write(out / "report.md", report_markdown(result))
    return result


# -------------------------------------------------------------------------- plots -----
def _read_returns(run_dir: str) -> dict[str, np.ndarray]:
    """Env steps and per-arm mean episode return of the iterations in which episodes ended
    (the others log no return)."""
    with open(pathlib.Path(run_dir) / "metrics.csv") as f:
        rows = [r for r in csv.DictReader(f) if r["episodes"] not in ("", None) and float(r["episodes"]) > 0]
    return {k: np.array([float(r[k]) for r in rows]) for k in ("env_steps", "return_arm1", "return_arm2")}


def _smooth(y: np.ndarray, k: int = 5) -> np.ndarray:
    """Trailing mean over the last ``k`` points."""
    c = np.cumsum(np.r_[0.0, y])
    n = np.minimum(np.arange(1, len(y) + 1), k)
    return (c[1:] - c[np.arange(1, len(y) + 1) - n]) / n


def plot_reward_curves(runs: list[dict], path: pathlib.Path) -> pathlib.Path:
    """Mean episode return per arm against env steps, mean over seeds with a min-max band
    (the paper's Fig. 5 / 11). Each seed's curve is smoothed and put on a common grid of env
    steps, since episodes end at different iterations in different runs."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2, figsize=(12, 4.2), sharey=True)
    names = list(dict.fromkeys(r["variant"] for r in runs))
    for c, name in enumerate(names):
        curves = [m for m in (_read_returns(r["run_dir"]) for r in runs if r["variant"] == name) if len(m["env_steps"])]
        if not curves:
            continue
        grid = np.linspace(max(m["env_steps"][0] for m in curves), min(m["env_steps"][-1] for m in curves), 200)
        for ax, arm in zip(axes, ("return_arm1", "return_arm2")):
            ys = np.stack([np.interp(grid, m["env_steps"], _smooth(m[arm])) for m in curves])
            ax.plot(grid, ys.mean(0), color=f"C{c}", label=f"{name} ({len(curves)} seeds)")
            if len(curves) > 1:
                ax.fill_between(grid, ys.min(0), ys.max(0), color=f"C{c}", alpha=0.2, lw=0)
    for ax, title in zip(axes, ("arm 1", "arm 2")):
        ax.set_title(f"{title}: mean episode return")
        ax.set_xlabel("env steps")
        ax.grid(alpha=0.3)
    axes[0].set_ylabel("return")
    axes[0].legend()
    fig.tight_layout()
    save_figure(fig, path)
    plt.close(fig)
    return path


def plot_success_steps(agg: dict, path: pathlib.Path) -> pathlib.Path:
    """Test success and completion steps per variant and mode, with 95 % intervals over seeds
    (the paper's Fig. 6 / 7)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    names = list(agg["variants"])
    fig, axes = plt.subplots(1, 2, figsize=(11, 4))
    width = 0.38
    for ax, metric, label in ((axes[0], "success_pct", "test success (%)"), (axes[1], "steps", "completion steps")):
        for j, mode in enumerate(("single", "dual")):
            means, errs = [], [[], []]
            for name in names:
                s = agg["variants"][name][f"{mode}_{metric}"]
                m = s["mean"] if s["mean"] is not None else np.nan
                means.append(m)
                lo, hi = (s["ci95"] if s["ci95"] else (m, m))
                errs[0].append(max(0.0, m - lo) if np.isfinite(m) else 0)
                errs[1].append(max(0.0, hi - m) if np.isfinite(m) else 0)
            pos = np.arange(len(names)) + (j - 0.5) * width
            ax.bar(pos, means, width, yerr=errs, capsize=3, label=f"{mode}-arm", color=f"C{j}")
        ax.set_xticks(np.arange(len(names)), names)
        ax.set_ylabel(label)
        ax.grid(axis="y", alpha=0.3)
    axes[0].legend()
    fig.tight_layout()
    save_figure(fig, path)
    plt.close(fig)
    return path


# ------------------------------------------------------------------------- report -----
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
    """The pre-registered measures (README, "History"): per variant, then the reference's gain
    over each baseline with its verdict."""
    agg = result["summary"]
    lines = ["", "## The pre-registered measures", "",
             f"Fixed before the 5-seed runs (README, \"History\"): test success under the run's completion rule at "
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
