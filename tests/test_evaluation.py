"""Evaluation and experiments: intervals, reproducible test sets, the suite's files and tables."""

import csv
import dataclasses
import json
import pathlib
import shutil

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import eval as eval_cli
from mjx_grasp import evaluation, experiments, media, program_cache
from mjx_grasp.config import EnvConfig, RewardConfig, TrainConfig
from mjx_grasp.evaluation import eval_episode_keys
from mjx_grasp.modes import Mode
from mjx_grasp.reach import Spec


def test_wilson_interval_against_published_values():
    # Newcombe (1998), Table I: 81/263 -> 0.2553-0.3662; 15/148 -> 0.0624-0.1605; 0/20 -> 0-0.1611
    for (k, n), (lo, hi) in {(81, 263): (0.2553, 0.3662), (15, 148): (0.0624, 0.1605), (0, 20): (0.0, 0.1611)}.items():
        got = evaluation.wilson_interval(k, n)
        assert got == pytest.approx((lo, hi), abs=5e-5)
    lo, hi = evaluation.wilson_interval(50, 50)
    assert hi == pytest.approx(1.0) and 0.92 < lo < 0.93
    assert evaluation.wilson_interval(8, 10) == pytest.approx((0.4902, 0.9433), abs=1e-4)
    assert evaluation.wilson_interval(0, 50) == pytest.approx((0.0, 0.0714), abs=1e-4)


def test_mean_ci_and_the_papers_way_of_counting_gains():
    ci = experiments.mean_ci([80.0, 90.0, 85.0])
    assert ci["mean"] == pytest.approx(85.0)
    # t(0.975, 2) = 4.3027, sd = 5, n = 3
    assert ci["ci95"] == pytest.approx([85 - 4.3027 * 5 / 3 ** 0.5, 85 + 4.3027 * 5 / 3 ** 0.5], abs=1e-3)
    # two seeds at 100 % and 96 %: sd / sqrt(n) = 2, t(0.975, 1) = 12.71 would reach 123 %; a rate stops at 100
    assert experiments.mean_ci([100.0, 96.0])["ci95"][1] > 100
    assert experiments.mean_ci([100.0, 96.0], (0.0, 100.0))["ci95"] == pytest.approx([98 - 12.706 * 2, 100.0], abs=1e-2)
    runs = []
    for variant, succ, steps in (("P-MATD3", (0.9, 0.8), (50.0, 60.0)), ("MATD3", (0.7, 0.6), (80.0, 40.0))):
        for seed, (s, st) in enumerate(zip(succ, steps)):
            mode = {"success_rate": s, "mean_steps": st, "ci95": [0, 1], "episodes": 50}
            runs.append({"variant": variant, "seed": seed, "test": {"single": mode, "dual": mode}})
    gains = experiments.aggregate("compare", runs)["gains_over"]["MATD3"]
    assert gains["single_points"]["value"] == pytest.approx(20.0)  # 85 % - 65 %
    assert gains["single_steps_pct"]["value"] == pytest.approx(100 * (60 - 55) / 60)  # fewer steps, % of baseline


def test_learning_speed_is_the_first_evaluation_at_the_papers_bar(tmp_path):
    assert pytest.approx({"single": 0.8512, "dual": 0.9517}) == evaluation.SUCCESS_BAR
    rows = [("", ""), ("0.9", "0.94"), ("0.84", "0.98"), ("", ""), ("0.86", "0.96"), ("1.0", "1.0")]
    with open(tmp_path / "metrics.csv", "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["env_steps", "eval_single_success", "eval_dual_success"])
        w.writerows([(1000 * (i + 1), s, d) for i, (s, d) in enumerate(rows)])
    assert experiments.env_steps_to_bar(str(tmp_path)) == 5000  # 43/50 and 48/50 pass; 0.84 or 0.94 do not
    assert len(evaluation.evaluation_rows(tmp_path)) == 4


def test_the_preregistered_curve_measures_against_a_hand_count(tmp_path):
    rows = [(1000, "0.0", "0.1"), (2000, "0.5", "0.7"), (3000, "0.8", "0.9"), (4000, "0.84", "1.0")]
    with open(tmp_path / "metrics.csv", "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["env_steps", "eval_single_success", "eval_dual_success"])
        w.writerow([500, "", ""])
        w.writerows(rows)
    got = experiments.curve_measures(str(tmp_path), budget=10_000)
    assert (got["early_single"], got["early_dual"]) == (0.5, 0.7)  # the last evaluation at <= 2,500 env steps
    assert got["eval_auc"] == pytest.approx(np.mean([0.05, 0.6, 0.85, 0.92]))
    assert got["env_steps_to_bar_or_budget"] == 10_000  # 0.84 single-arm never passes 85.12 %


def test_verdicts_and_gains_on_the_preregistered_measures():
    assert experiments.verdict([0.5, 3.0]) == "holds"
    assert experiments.verdict([-3.0, -0.5]) == "contradicted"
    assert experiments.verdict([-1.0, 2.0]) == experiments.verdict(None) == "not shown"
    runs = []
    for variant, robust, bar in (("P-MATD3", (0.9, 0.92, 0.88), (100, 110, 90)), ("MATD3", (0.5, 0.52, 0.48), (200, 220, 180))):
        for seed in range(3):
            mode = {"success_rate": 1.0, "mean_steps": 55.0, "ci95": [0, 1], "episodes": 50}
            rmode = {"success_rate": robust[seed], "mean_steps": 60.0, "ci95": [0, 1], "episodes": 50}
            runs.append({"variant": variant, "seed": seed, "test": {"single": mode, "dual": mode},
                         "robust_test": {"single": rmode, "dual": rmode}, "early_single": 0.5, "early_dual": 0.5,
                         "eval_auc": 0.6, "env_steps_to_bar_or_budget": 1000 * bar[seed]})
    agg = experiments.aggregate("compare", runs)
    g = agg["gains_over"]["MATD3"]
    assert g["robust_single_pct_points"]["value"] == pytest.approx(40.0)
    assert g["robust_single_pct_points"]["verdict"] == "holds"
    assert g["env_steps_to_bar_pct_fewer"]["value"] == pytest.approx(50.0)
    assert g["early_single_pct_points"]["verdict"] == "not shown"  # equal everywhere: the interval is [0, 0]
    assert agg["variants"]["MATD3"]["robust_dual_pct"]["mean"] == pytest.approx(50.0)


def test_reward_curves_skip_iterations_in_which_no_episode_ended(tmp_path):
    with open(tmp_path / "metrics.csv", "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["env_steps", "episodes", "return_arm1", "return_arm2"])
        w.writerows([(256, 0, 0.0, 0.0), (512, 32, -200.0, -180.0), (768, 0, 0.0, 0.0), (1024, 32, -100.0, -90.0)])
    got = media._read_returns(str(tmp_path))
    assert got["env_steps"].tolist() == [512, 1024] and got["return_arm1"].tolist() == [-200.0, -100.0]
    assert media._smooth(np.array([1.0, 2.0, 3.0, 4.0]), 2).tolist() == [1.0, 1.5, 2.5, 3.5]


def test_the_ablation_shares_the_comparisons_runs():
    base = experiments.quick_config()
    name = {s: {v.name: experiments.run_name(experiments.variant_config(base, v, 0)) for v in experiments.SUITES[s]}
            for s in experiments.SUITES}
    assert name["ablation"]["P-L-MATD3"] == name["compare"]["P-MATD3"]
    assert name["ablation"]["L-MATD3"] == name["compare"]["MATD3"]
    every = list(name["compare"].values()) + list(name["ablation"].values())
    assert len(set(every)) == 5  # 3 + 4 variants, 2 in common
    assert name["compare"]["P-MATD3"].startswith("matd3-per-guidance-s0-")
    longer = experiments.variant_config(base, experiments.SUITES["compare"][0], 0, total_env_steps=4096)
    assert experiments.run_name(longer) != name["compare"]["P-MATD3"]  # another budget, another run


def test_the_same_seed_gives_the_same_test_episodes():
    modes = jnp.array([Mode.SINGLE] * 8 + [Mode.DUAL] * 8)
    a, b, c = eval_episode_keys(modes, 7), eval_episode_keys(modes, 7), eval_episode_keys(modes, 8)
    assert np.array_equal(a, b) and not np.array_equal(a, c)
    # episode i of a mode does not depend on how many episodes of the other mode run
    dual_only = eval_episode_keys(jnp.array([Mode.DUAL] * 8), 7)
    assert np.array_equal(dual_only, a[8:])


@pytest.fixture(scope="module")
def easy_evaluator():
    """Random actors on a task they sometimes finish (a 0.3 m hold radius, one step)."""
    from mjx_grasp.agents import MultiAgentTD3

    cfg = TrainConfig(env=EnvConfig(reward=RewardConfig(done_radius=0.3, done_hold_steps=1)))
    actor = MultiAgentTD3(cfg.agent).init(jax.random.PRNGKey(3)).actor
    return cfg, actor, evaluation.ReachEvaluator(cfg, 16, seed=5)


def test_the_same_seed_gives_the_same_numbers(easy_evaluator):
    cfg, actor, ev = easy_evaluator
    first, again = ev(actor, 0.05), ev(actor, 0.05)
    assert first == again
    assert first["single"]["successes"] + first["dual"]["successes"] > 0  # not a trivial all-fail
    other = evaluation.ReachEvaluator(cfg, 16, seed=6)(actor, 0.05)
    assert other != first


def test_the_program_read_from_disk_gives_what_the_traced_one_gives(easy_evaluator):
    cfg, actor, ev = easy_evaluator
    spec = jax.tree_util.tree_map(np.float32, Spec(action_noise=0.05))
    args = (actor, ev.keys[: ev.batch], ev.codes[: ev.batch], spec)
    ev(actor, 0.05)
    assert ev._closure is not None and program_cache.folder() is not None  # the suite runs with the cache on
    kept, traced = ev._program(*args), jax.jit(ev._run)(*args)
    for name in ("success", "steps"):
        np.testing.assert_array_equal(np.asarray(kept[name]), np.asarray(traced[name]))


def test_a_kept_program_is_read_back_without_a_trace_and_redone_when_damaged(tmp_path, monkeypatch):
    monkeypatch.setattr(program_cache, "folder", lambda: tmp_path)
    scale = jnp.arange(3.0)

    def fn(x, pair):
        return {"sum": x * scale + pair[0], "max": jnp.maximum(x, pair[1])}

    args = (jnp.ones(3), (jnp.float32(2.0), jnp.zeros(3)))
    want = jax.jit(fn)(*args)
    traced: list[str] = []

    def listen(event: str, seconds: float, **kw) -> None:
        if event == "/jax/core/compile/jaxpr_trace_duration" and kw.get("fun_name") == "flat":
            traced.append(event)

    jax.monitoring.register_event_duration_secs_listener(listen)
    try:
        first = program_cache.cached(fn, "fn-v1", *args)(*args)
        assert len(traced) == 1 and len(list(tmp_path.iterdir())) == 1
        again = program_cache.cached(fn, "fn-v1", *args)(*args)
        assert len(traced) == 1  # read back, not traced
        program_cache.cached(fn, "fn-v2", *args)  # another closure: another file
        assert len(traced) == 2 and len(list(tmp_path.iterdir())) == 2
        for f in tmp_path.iterdir():
            f.write_bytes(b"damaged")
        redone = program_cache.cached(fn, "fn-v1", *args)(*args)
        assert len(traced) == 3
    finally:
        jax.monitoring.unregister_event_duration_listener(listen)
    for got in (first, again, redone):
        for k in want:
            np.testing.assert_array_equal(np.asarray(got[k]), np.asarray(want[k]))
    # arguments shaped otherwise than the kept program's: the function traced for them
    run = program_cache.cached(lambda x: {"twice": 2 * x}, "twice", jnp.ones(3))
    np.testing.assert_array_equal(np.asarray(run(jnp.arange(5.0))["twice"]), 2 * np.arange(5.0))


# ------------------------------------------------------------------------- the suite -----
@pytest.fixture(scope="module")
def quick_suite(tmp_path_factory):
    out = tmp_path_factory.mktemp("compare")
    return out, experiments.run_suite("compare", 1, out, quick=True, progress=False)


@pytest.mark.long
def test_quick_suite_writes_every_file(quick_suite):
    out, result = quick_suite
    for name in ("results.csv", "results.json", "reward_curves.png", "success_steps.png", "report.md"):
        assert (out / name).is_file() and (out / name).stat().st_size > 0, name
    with open(out / "results.csv") as f:
        rows = list(csv.DictReader(f))
    assert [r["variant"] for r in rows] == ["P-MATD3", "MATD3", "MADDPG"]
    assert sorted(p.name for p in (out / "runs").iterdir()) == sorted(pathlib.Path(r["run_dir"]).name for r in rows)
    for r in rows:
        run = pathlib.Path(r["run_dir"])
        assert (run / "result.json").is_file() and (run / "best_policy.npz").is_file()
    assert json.loads((out / "results.json").read_text())["summary"]["reference"] == "P-MATD3"
    assert all(r["robust_single"] != "" and r["eval_auc"] != "" for r in rows)  # the pre-registered measures
    assert "## The pre-registered measures" in (out / "report.md").read_text()


@pytest.mark.long
def test_report_table_has_the_papers_columns(quick_suite):
    out, _ = quick_suite
    text = (out / "report.md").read_text()
    header = next(line for line in text.splitlines() if line.startswith("| Algorithm"))
    assert [c.strip() for c in header.strip("|").split("|")] == list(experiments.REPORT_COLUMNS)
    assert "85.12" in text and "95.17" in text  # the paper's P-MATD3 beside ours
    assert "+7.10" in text and "+18.92" in text  # the paper's gains beside ours
    speed = text[text.index("## Learning speed"):].splitlines()
    header = next(line for line in speed if line.startswith("| Algorithm"))
    assert [c.strip() for c in header.strip("|").split("|")] == list(experiments.SPEED_COLUMNS)


@pytest.mark.long
def test_a_finished_suite_is_reused_not_retrained(quick_suite):
    out, result = quick_suite
    stamps = {p: p.stat().st_mtime_ns for p in (out / "runs").glob("*/result.json")}
    again = experiments.run_suite("compare", 1, out, quick=True, progress=False)
    assert again["summary"] == result["summary"]
    assert {p: p.stat().st_mtime_ns for p in stamps} == stamps


@pytest.mark.long
def test_a_moved_run_pool_is_read_where_it_is(quick_suite, tmp_path):
    out, result = quick_suite
    moved = tmp_path / "pool"
    shutil.copytree(out / "runs", moved)  # its result.json files still name the old folder
    shutil.move(out / "runs", tmp_path / "gone")
    try:
        stamps = {p: p.stat().st_mtime_ns for p in moved.glob("*/result.json")}
        again = experiments.run_suite("compare", 1, tmp_path / "out", quick=True, progress=False, runs_dir=moved)
        assert again["summary"] == result["summary"]
        assert {p: p.stat().st_mtime_ns for p in stamps} == stamps  # reused, not retrained
        assert all(pathlib.Path(r["run_dir"]).parent == moved for r in again["runs"])
    finally:
        shutil.move(tmp_path / "gone", out / "runs")


@pytest.mark.long
def test_robustness_command_prints_the_table(quick_suite, capsys):
    out, _ = quick_suite
    run = json.loads((out / "results.json").read_text())["runs"][0]["run_dir"]
    assert eval_cli.main(["robustness", str(run), "--episodes", "4", "--json"]) == 0
    table = json.loads(capsys.readouterr().out.strip().splitlines()[-1])["table"]
    assert [r["noise"] for r in table] == [0.01, 0.05, 0.1]
    assert table[-1]["paper_success_pct"] == {"single": 80.18, "dual": 90.14}
    assert all(r["single"]["episodes"] == 4 and r["dual"]["episodes"] == 4 for r in table)
    assert eval_cli.main(["robustness", str(run), "--episodes", "4", "--noises", "0.05", "--obs-noise", "0.005",
                          "--delay", "--no-estimator", "--json"]) == 0
    raw = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert raw["estimator"] == {"filter_camera": False, "predict_latency": False}
    assert raw["table"][0]["target_noise_m"] == 0.005 and raw["table"][0]["delay"]


def test_experiments_refuses_bad_arguments(tmp_path, capsys):
    with pytest.raises(SystemExit) as e:  # refused by the argument parser, before any work
        eval_cli.main(["experiments", "--suite", "compare", "--seeds", "0", "--out", str(tmp_path), "--quick"])
    assert e.value.code == 2 and "--seeds" in capsys.readouterr().err


def test_quick_config_is_a_valid_small_run_whose_replaced_values_reach_the_evaluation():
    cfg = experiments.quick_config()
    cfg.validate()
    assert cfg.total_env_steps <= 4096
    # a hold radius of 10 m holds every TCP from the first step, so every episode completes at
    # exactly the quick config's 5 hold steps: the evaluator judged by the replaced radius and
    # the base's hold count (the quick config's 5 cm radius leaves random actors far from that)
    reward = dataclasses.replace(cfg.env.reward, done_radius=10.0)
    wide = dataclasses.replace(cfg, env=dataclasses.replace(cfg.env, reward=reward))
    from mjx_grasp.agents import MultiAgentTD3

    actor = MultiAgentTD3(wide.agent).init(jax.random.PRNGKey(0)).actor
    got = evaluation.ReachEvaluator(wide, 4, seed=1)(actor, 0.01)
    assert cfg.env.reward.done_hold_steps == 5
    for mode in ("single", "dual"):
        assert (got[mode]["successes"], got[mode]["mean_steps"]) == (4, 5.0), (mode, got[mode])
