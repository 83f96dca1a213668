"""The training loop: a compiled iteration with no host transfer, exact resume, NaN guard, run-directory contents."""

import csv
import dataclasses
import json
import os
import pathlib
import shutil
import signal

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from _old_configs import written_before

import train as train_cli
from mjx_grasp import evaluation, program_cache, reach, rundir, training
from mjx_grasp.config import ConfigError, migrate, preset, to_json
from mjx_grasp.env import ReachEnv
from mjx_grasp.modes import Mode
from mjx_grasp.rundir import RunDir, RunDirError, load_checkpoint, read_config
from mjx_grasp.trainer import Trainer, TrainingError, schedules


@pytest.fixture(scope="module")
def cfg():
    base = preset("smoke")
    return dataclasses.replace(base, total_env_steps=8 * base.env_steps_per_iter, warmup_env_steps=base.env_steps_per_iter,
                               checkpoint_every_iters=4, eval_every_env_steps=4 * base.env_steps_per_iter, eval_episodes=4,
                               train_episode_length=2 * base.steps_per_iter)  # episodes end within the run


@pytest.fixture(scope="module")
def trainer(cfg):
    return Trainer(cfg)


@pytest.fixture(scope="module")
def full_run(cfg, trainer, tmp_path_factory):
    run_dir = tmp_path_factory.mktemp("full")
    return run_dir, training.train(cfg, run_dir, progress=False, trainer=trainer)


def _leaves(ts):
    return [np.asarray(x) for x in jax.tree_util.tree_leaves(ts)]


def test_an_iteration_makes_no_transfer_to_or_from_the_host(trainer):
    ts = trainer.init()
    ts, stats = trainer.iterate(ts)  # compiled (or cached) here
    jax.block_until_ready(stats)
    with jax.transfer_guard("disallow"):
        ts, stats = trainer.iterate(ts)
        jax.block_until_ready(stats)
    assert int(ts.iteration) == 2


def test_the_abstract_state_is_the_initial_state_shape_for_shape(trainer):
    """The iteration compiles from ``abstract_state`` before the state exists: a leaf whose
    shape, dtype, weak type or sharding differed would be refused by the compiled programs."""
    real, abstract = trainer.init(), trainer.abstract_state()
    assert jax.tree_util.tree_structure(real) == jax.tree_util.tree_structure(abstract)
    for a, b in zip(jax.tree_util.tree_leaves(real), jax.tree_util.tree_leaves(abstract), strict=True):
        assert (a.shape, a.dtype, a.weak_type, a.sharding) == (b.shape, b.dtype, b.weak_type, b.sharding)


def test_a_second_trainer_reads_the_iteration_back_instead_of_tracing_it(cfg, trainer, monkeypatch):
    """With the compile cache on, the iteration's programs are kept on disk: another process
    (here, another trainer) neither traces nor lowers them, and computes the same bits."""
    assert program_cache.folder() is not None  # the suite runs with the cache on
    first, _ = trainer.iterate(trainer.init())
    again = Trainer(cfg)

    def traced(*_):
        raise AssertionError("the iteration was traced again")

    monkeypatch.setattr(again, "_collect", traced)
    monkeypatch.setattr(again, "_learn", traced)
    second, _ = again.iterate(again.init())
    for a, b in zip(_leaves(first), _leaves(second), strict=True):
        np.testing.assert_array_equal(a, b)


def test_run_directory_holds_every_artifact(full_run, cfg):
    run_dir, summary = full_run
    for name in ("config.json", "metrics.csv", "checkpoints/checkpoint.msgpack", "best_policy.npz", "learning_curve.png"):
        assert (run_dir / name).is_file(), name
    assert any((run_dir / "tb").iterdir())
    rows = (run_dir / "metrics.csv").read_text().strip().splitlines()
    assert len(rows) == 1 + cfg.iterations
    assert summary["env_steps"] == cfg.total_env_steps
    assert summary["updates"] == (cfg.iterations - 1) * cfg.updates_per_iter  # no updates during warm-up
    assert read_config(RunDir(run_dir)) == cfg
    header = rows[0].split(",")
    for term in ("distance", "add_0.01", "collision", "guidance", "done"):  # every reward term, per arm
        assert f"reward_{term}_arm1" in header and f"reward_{term}_arm2" in header
    # the kept policy is the latest of the evaluations with the best (success, success under select_noise)
    evals = [{k: float(v) for k, v in r.items() if v != ""} for r in rundir.read_metrics(run_dir)
             if r["eval_single_success"] != ""]
    for e in evals:  # the second evaluation runs exactly where the first one is perfect
        perfect = e["eval_single_success"] == e["eval_dual_success"] == 1.0
        assert ("select_single_success" in e) == perfect
    keys = [training.selection_key(e) for e in evals]
    latest_best = max(range(len(keys)), key=lambda i: (keys[i], i))
    assert summary["best"]["env_steps"] == int(evals[latest_best]["env_steps"])


def test_an_iteration_in_which_no_episode_ended_logs_no_return(full_run, cfg):
    run_dir, _ = full_run
    rows = list(csv.DictReader((run_dir / RunDir.METRICS).open()))
    per_episode = [k for k in rows[0] if k.startswith(("return_", "reward_")) or k in ("train_success", "train_steps")]
    for r in rows:
        ended = float(r["episodes"]) > 0
        assert all((r[k] != "") == ended for k in per_episode), r


def test_training_episodes_end_at_their_own_length_and_the_evaluation_keeps_the_full_one(full_run, cfg, trainer):
    run_dir, _ = full_run
    rows = list(csv.DictReader((run_dir / RunDir.METRICS).open()))
    length = cfg.train_episode_length
    # every episode lasts at most `length` steps, so each env ended one at least every `length` steps
    assert sum(float(r["episodes"]) for r in rows) >= cfg.num_envs * (cfg.iterations * cfg.steps_per_iter // length)
    assert all(float(r["train_steps"]) <= length for r in rows if float(r["episodes"]) > 0)
    assert length < cfg.env.episode_length == trainer.reach_env.cfg.episode_length  # what the evaluation runs
    assert trainer.env.cfg.episode_length == length
    older = written_before(json.loads(to_json(cfg)), "train_episode_length")
    assert migrate(older).data["train_episode_length"] == 0  # those runs trained on the evaluation's length


def test_the_run_ends_with_a_summary_for_a_person(full_run, cfg):
    run_dir, summary = full_run
    result = {"env_steps": summary["env_steps"], "updates": summary["updates"], "best": summary["best"],
              "wall_s": summary["wall_s"]}
    text = train_cli.summary_text(run_dir, cfg, result)
    assert f"{summary['env_steps']:,} env steps" in text and "paper's bar" in text
    assert str(run_dir / RunDir.BEST_POLICY) in text and f"python eval.py reach {run_dir}" in text
    assert len(text.splitlines()) <= 6


def test_the_best_policy_is_chosen_by_success_then_the_harder_noise():
    ev = lambda e1, e2, s1, s2: {"eval_single_success": e1, "eval_dual_success": e2,
                                 "select_single_success": s1, "select_dual_success": s2}
    assert training.selection_key(ev(1.0, 1.0, 0.8, 0.9)) > training.selection_key(ev(1.0, 1.0, 0.9, 0.7))
    assert training.selection_key(ev(1.0, 0.98, 1.0, 1.0)) < training.selection_key(ev(1.0, 1.0, 0.0, 0.0))
    assert training.selection_key({"eval_single_success": 1.0, "eval_dual_success": 0.5}) == (0.75, 0.0)


def test_the_run_accounts_for_its_wall_time(full_run, cfg):
    _, summary = full_run
    t = summary["timing_s"]
    assert t["iterate_calls"] == cfg.iterations
    assert t["evaluate_calls"] == cfg.iterations * cfg.env_steps_per_iter // cfg.eval_every_env_steps
    phases = sum(v for k, v in t.items() if k not in ("wall", "other") and not k.endswith(("_calls", "_estimate")))
    assert phases + t["other"] == pytest.approx(t["wall"], abs=1e-2)
    assert 0.0 <= t["other"] < 0.5 * t["wall"]  # the phases hold nearly all of the run


def test_phase_clock_estimates_compile_as_first_call_over_a_typical_one():
    clock = training.PhaseClock()
    for dt in (0.3, 0.01, 0.012, 0.011):
        clock.add("iterate", dt, keep_calls=True)
    report = clock.report(wall_s=1.0)
    assert report["iterate_calls"] == 4
    assert report["iterate_compile_estimate"] == pytest.approx(0.3 - 0.011)


def test_the_tested_actor_is_the_configured_one(cfg, trainer):
    ts = trainer.init()
    ts = ts.replace(agent=ts.agent.replace(target_actor=jax.tree_util.tree_map(lambda x: x + 1.0, ts.agent.target_actor)))
    online = training.tested_actor(cfg, ts)
    target = training.tested_actor(dataclasses.replace(cfg, eval_actor="target"), ts)
    assert all(np.array_equal(a, b) for a, b in zip(_leaves(online), _leaves(ts.agent.actor)))
    assert all(np.array_equal(a, b) for a, b in zip(_leaves(target), _leaves(ts.agent.target_actor)))
    with pytest.raises(ConfigError, match="eval_actor"):
        dataclasses.replace(cfg, eval_actor="average").validate()
    older = written_before(json.loads(to_json(cfg)), "eval_actor")
    assert migrate(older).data["eval_actor"] == "online"  # what those runs tested and kept


def test_the_schedules_end_at_their_horizon_and_hold_after_it(cfg):
    n0, n1 = cfg.explore_noise
    s0, s1 = cfg.step_size_schedule
    horizon = cfg.total_env_steps // 2
    short = schedules(dataclasses.replace(cfg, schedule_env_steps=horizon), [0, horizon // 2, horizon, cfg.total_env_steps])
    whole = schedules(cfg, [0, horizon, cfg.total_env_steps])
    np.testing.assert_allclose(short[0], [n0, (n0 + n1) / 2, n1, n1], rtol=1e-6)  # decays twice as fast, then holds
    np.testing.assert_allclose(whole[0], [n0, (n0 + n1) / 2, n1], rtol=1e-6)
    assert 0.0 < cfg.step_size_switch <= 0.5  # the switch lies in the first half of the horizon
    np.testing.assert_array_equal(short[1], np.float32([s0, s1, s1, s1]))
    # a horizon past the run's end (a shortened run of a preset) ends with the run
    assert dataclasses.replace(cfg, schedule_env_steps=10 * cfg.total_env_steps).schedule_steps == cfg.total_env_steps
    with pytest.raises(ConfigError, match="schedule_env_steps"):
        dataclasses.replace(cfg, schedule_env_steps=-1).validate()
    older = written_before(json.loads(to_json(cfg)), "schedule_env_steps")
    assert migrate(older).data["schedule_env_steps"] == 0  # those runs' schedules spanned the whole run


def test_a_run_of_an_earlier_version_reads_at_its_old_behaviour(cfg, tmp_path, capsys):
    run = RunDir(tmp_path)
    run.config.write_text(json.dumps(written_before(json.loads(to_json(cfg)), "eval_actor")))
    old = read_config(run)
    assert (old.eval_actor, old.select_noise, old.schedule_env_steps) == ("online", 0.0, 0)
    assert not old.env.estimator.filter_camera and old.env.belt_lead_time == 1.0  # how those runs were trained
    assert (old.agent, old.seed, old.total_env_steps) == (cfg.agent, cfg.seed, cfg.total_env_steps)  # kept as written
    note = capsys.readouterr().err.strip().splitlines()
    assert len(note) == 1 and note[0].startswith(f"note: {run.config}: filled in")
    assert 'eval_actor="online"' in note[0] and "schedule_env_steps=0" in note[0]


def test_resume_after_a_kill_reaches_the_same_parameters(full_run, cfg, trainer, tmp_path):
    _, uninterrupted = full_run
    training.train(cfg, tmp_path, progress=False, trainer=trainer, stop_after_iters=6)  # killed after iter 6
    ckpt, _ = load_checkpoint(RunDir(tmp_path), trainer.init())
    assert int(ckpt.iteration) == 4  # the last checkpoint; iterations 5-6 are redone
    resumed = training.train(cfg, tmp_path, resume=True, progress=False, trainer=trainer)
    for a, b in zip(_leaves(uninterrupted["state"]), _leaves(resumed["state"])):
        np.testing.assert_array_equal(a, b)
    rows = (tmp_path / "metrics.csv").read_text().strip().splitlines()
    assert [int(r.split(",")[0]) for r in rows[1:]] == list(range(1, cfg.iterations + 1))


def test_nan_loss_stops_with_a_clear_error_and_keeps_the_checkpoint(cfg, trainer, tmp_path, monkeypatch):
    training.train(cfg, tmp_path, progress=False, trainer=trainer, stop_after_iters=4)
    before = (tmp_path / RunDir.CHECKPOINT).read_bytes()
    real = trainer.iterate

    def poisoned(ts):
        ts, stats = real(ts)
        if int(ts.iteration) == 6:
            stats = {**stats, "critic_loss": np.float32(np.nan)}
        return ts, stats

    monkeypatch.setattr(trainer, "iterate", poisoned)
    with pytest.raises(TrainingError, match="critic_loss is nan at iteration 6"):
        training.train(cfg, tmp_path, resume=True, progress=False, trainer=trainer)
    assert (tmp_path / RunDir.CHECKPOINT).read_bytes() == before
    assert not list(tmp_path.rglob("*.tmp*"))


@pytest.mark.parametrize("failing", [1, 2])
def test_a_checkpoint_that_does_not_fit_leaves_a_run_that_resumes(cfg, trainer, tmp_path, monkeypatch, failing):
    """A full disk at checkpoint ``failing``: metrics.csv is cut back to the checkpoint before,
    so --resume goes on from there (from the start when it was the first)."""
    real, calls = training.save_checkpoint, []

    def disk_full(*args, **kwargs):
        calls.append(1)
        if len(calls) == failing:
            raise OSError(28, "No space left on device")
        return real(*args, **kwargs)

    monkeypatch.setattr(training, "save_checkpoint", disk_full)
    with pytest.raises(OSError, match="No space left"):
        training.train(cfg, tmp_path, progress=False, trainer=trainer)
    kept = [int(r["iteration"]) for r in rundir.read_metrics(tmp_path)]
    assert kept == list(range(1, (failing - 1) * cfg.checkpoint_every_iters + 1))
    assert rundir.lost_checkpoint(RunDir(tmp_path), cfg) is None
    monkeypatch.setattr(training, "save_checkpoint", real)
    training.train(cfg, tmp_path, resume=True, progress=False, trainer=trainer)
    assert [int(r["iteration"]) for r in rundir.read_metrics(tmp_path)] == list(range(1, cfg.iterations + 1))


def _resave(src: pathlib.Path, dst: pathlib.Path, edit) -> None:
    """A checkpoint rewritten after ``edit(blob)``, its checksum made valid again (so only the
    edit itself can be what is refused)."""
    from flax import serialization

    blob = serialization.msgpack_restore(src.read_bytes())
    edit(blob)
    blob["sha256"] = rundir._digest(blob["extra"], blob["state"])
    dst.parent.mkdir(parents=True, exist_ok=True)
    dst.write_bytes(serialization.msgpack_serialize(blob))


ACTOR_KERNEL = ".agent.actor['params']['Dense_0']['kernel']"


def test_a_checkpoint_from_before_the_moving_belt_still_resumes(trainer, full_run):
    run_dir, _ = full_run
    arrays, _ = rundir.read_checkpoint(RunDir(run_dir))
    older = {k: v for k, v in arrays.items() if k not in rundir.ADDED_STATE_FIELDS}
    assert len(older) == len(arrays) - len(rundir.ADDED_STATE_FIELDS)  # the fields exist today
    template = trainer.init()
    restored = rundir.restore(older, template, run_dir)
    for name in ("failed", "entered", "belt"):
        assert not np.asarray(getattr(restored.env, name)).any()
    np.testing.assert_array_equal(np.asarray(restored.env.q), arrays[".env.q"])  # the rest as saved


@pytest.mark.parametrize("case,message", [
    ("truncated", "unreadable"),
    ("flipped", "checksum mismatch|unreadable"),
    ("garbage", "unreadable"),
    ("newer", "checkpoint version 2"),
    ("shape", "field .agent.actor.*float32\\[2, 21, 64\\], expected float32\\[2, 22, 64\\]"),
    ("missing", "field .agent.actor.* is missing"),
    ("unknown", "unknown field .extra_field"),
])
def test_a_damaged_or_mismatched_checkpoint_is_refused_and_left_as_it_was(cfg, trainer, full_run, tmp_path, case,
                                                                          message, capsys):
    run_dir, _ = full_run
    good = (run_dir / RunDir.CHECKPOINT).read_bytes()
    bad = tmp_path / RunDir.CHECKPOINT
    bad.parent.mkdir(parents=True)
    if case == "truncated":
        bad.write_bytes(good[: len(good) // 2])
    elif case == "flipped":
        flipped = bytearray(good)
        flipped[len(good) // 2] ^= 0x01
        bad.write_bytes(bytes(flipped))
    elif case == "garbage":
        bad.write_bytes(b"garbage")
    elif case == "newer":
        _resave(run_dir / RunDir.CHECKPOINT, bad, lambda b: b.__setitem__("version", 2))
    elif case == "shape":
        _resave(run_dir / RunDir.CHECKPOINT, bad, lambda b: b["state"].__setitem__(
            ACTOR_KERNEL, b["state"][ACTOR_KERNEL][:, :21]))
    elif case == "missing":
        _resave(run_dir / RunDir.CHECKPOINT, bad, lambda b: b["state"].pop(ACTOR_KERNEL))
    elif case == "unknown":
        _resave(run_dir / RunDir.CHECKPOINT, bad, lambda b: b["state"].__setitem__(".extra_field", np.zeros(3)))
    before = bad.read_bytes()
    with pytest.raises(RunDirError, match=message):
        load_checkpoint(RunDir(tmp_path), trainer.init())
    # and at the command line: one line, exit 2, the file untouched
    (tmp_path / "config.json").write_text(to_json(cfg))
    assert train_cli.main(["--resume", str(tmp_path), "--no-progress"]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and err.startswith("error:"), err
    assert bad.read_bytes() == before


def test_a_finished_run_is_not_replaced_without_overwrite(cfg, trainer, full_run, tmp_path, capsys):
    run_dir, finished = full_run
    copy = tmp_path / "run"
    shutil.copytree(run_dir, copy)
    before = {p: p.read_bytes() for p in copy.rglob("*") if p.is_file()}
    with pytest.raises(RunDirError, match="already holds a run"):
        training.train(cfg, copy, progress=False, trainer=trainer)
    assert {p: p.read_bytes() for p in copy.rglob("*") if p.is_file()} == before
    (copy / "tb" / "old-events").write_text("events of the old run")
    again = training.train(cfg, copy, progress=False, trainer=trainer, overwrite=True)
    assert "deleted" in capsys.readouterr().err
    assert not (copy / "tb" / "old-events").exists()  # the old run's TensorBoard events are gone, not mixed in
    for x, y in zip(_leaves(finished["state"]), _leaves(again["state"])):
        np.testing.assert_array_equal(x, y)


def test_a_second_trainer_is_refused_and_a_stale_lock_is_taken_over(cfg, trainer, tmp_path):
    run = RunDir(tmp_path / "run")
    with rundir.run_lock(run), pytest.raises(RunDirError, match="in use by another trainer .pid"):
        training.train(cfg, run.path, progress=False, trainer=trainer, stop_after_iters=1)
    assert not run.config.exists()  # refused before writing anything
    run.lock.write_text("pid 999999 on a-host-that-died")  # left by a killed trainer: nobody holds it
    training.train(cfg, run.path, progress=False, trainer=trainer, stop_after_iters=1)
    assert run.metrics.is_file()


def test_sigint_stops_at_an_iteration_boundary_with_a_checkpoint(cfg, trainer, full_run, tmp_path, monkeypatch):
    _, uninterrupted = full_run
    real = trainer.iterate
    handler_before = signal.getsignal(signal.SIGINT)  # default, or SIG_IGN under nohup

    def interrupted_at_3(ts):
        out = real(ts)
        if int(out[0].iteration) == 3:
            os.kill(os.getpid(), signal.SIGINT)  # as Ctrl-C would, in the middle of the run
        return out

    monkeypatch.setattr(trainer, "iterate", interrupted_at_3)
    with pytest.raises(training.Interrupted, match="--resume") as e:
        training.train(cfg, tmp_path, progress=False, trainer=trainer)
    assert (e.value.iteration, e.value.exit_code) == (3, 130)
    ckpt, _ = load_checkpoint(RunDir(tmp_path), trainer.init())
    assert int(ckpt.iteration) == 3  # not a multiple of checkpoint_every_iters: written for the stop
    monkeypatch.setattr(trainer, "iterate", real)
    assert signal.getsignal(signal.SIGINT) == handler_before  # the handler is put back
    resumed = training.train(cfg, tmp_path, resume=True, progress=False, trainer=trainer)
    for a, b in zip(_leaves(uninterrupted["state"]), _leaves(resumed["state"])):
        np.testing.assert_array_equal(a, b)


def test_sigterm_in_the_middle_of_training_stops_at_the_boundary_with_143(cfg, trainer, tmp_path, monkeypatch):
    real = trainer.iterate

    def terminated_at_2(ts):
        out = real(ts)
        if int(out[0].iteration) == 2:
            os.kill(os.getpid(), signal.SIGTERM)  # as a job scheduler would
        return out

    monkeypatch.setattr(trainer, "iterate", terminated_at_2)
    with pytest.raises(training.Interrupted, match="^terminated at iteration 2") as e:
        training.train(cfg, tmp_path, progress=False, trainer=trainer)
    assert e.value.exit_code == 143
    ckpt, _ = load_checkpoint(RunDir(tmp_path), trainer.init())
    assert int(ckpt.iteration) == 2


def test_a_stop_during_the_last_iteration_ends_the_run_as_finished(cfg, trainer, full_run, tmp_path, monkeypatch):
    _, uninterrupted = full_run
    real = trainer.iterate

    def interrupted_at_the_end(ts):
        out = real(ts)
        if int(out[0].iteration) == cfg.iterations:
            os.kill(os.getpid(), signal.SIGINT)  # Ctrl-C while the last iteration runs
        return out

    monkeypatch.setattr(trainer, "iterate", interrupted_at_the_end)
    summary = training.train(cfg, tmp_path, progress=False, trainer=trainer)  # no Interrupted: nothing is left to do
    assert summary["env_steps"] == uninterrupted["env_steps"]
    for a, b in zip(_leaves(uninterrupted["state"]), _leaves(summary["state"])):
        np.testing.assert_array_equal(a, b)
    ckpt, _ = load_checkpoint(RunDir(tmp_path), trainer.init())
    assert int(ckpt.iteration) == cfg.iterations


@pytest.mark.parametrize("damage", ["cut", "deleted"])
def test_a_damaged_metrics_file_is_repaired_on_resume(cfg, trainer, tmp_path, damage, capsys):
    training.train(cfg, tmp_path, progress=False, trainer=trainer, stop_after_iters=6)  # checkpoint at 4
    metrics = tmp_path / RunDir.METRICS
    if damage == "cut":
        text = metrics.read_text()
        metrics.write_text(text[: len(text) - 25])  # killed in the middle of writing row 6
    else:
        metrics.unlink()
    summary = training.train(cfg, tmp_path, resume=True, progress=False, trainer=trainer)
    assert summary["env_steps"] == cfg.total_env_steps
    assert "warning:" in capsys.readouterr().err
    rows = list(csv.reader(metrics.open()))
    iterations = [int(r[0]) for r in rows[1:]]
    assert iterations == (list(range(1, cfg.iterations + 1)) if damage == "cut" else list(range(5, cfg.iterations + 1)))
    assert all(len(r) == len(rows[0]) for r in rows)
    assert (tmp_path / RunDir.LEARNING_CURVE).is_file()


LEARN_EPISODES = 128  # per mode: enough that a trained and an untrained actor's rates cannot overlap by chance


def _reach_outcomes(cfg, env, agent, keys, codes):
    """Per test episode, whether it succeeded and, per targeted arm, the closest the TCP came to
    its target, for the deterministic actor at the final step size and the evaluation's noise."""
    spec = jax.tree_util.tree_map(np.float32, reach.Spec(action_noise=cfg.eval_noise, belt_speed=0.0))

    @jax.jit
    def run(actor):
        act = evaluation.policy_act(agent, actor)
        s = jax.vmap(lambda k, m: env.reset(k, m, spec))(keys, codes)
        s = s.replace(step_size=jnp.full_like(s.step_size, cfg.step_size_schedule[-1]))

        def body(carry, _):
            s, ended, success, closest = carry
            s = jax.vmap(env.step)(s, act(s))
            first = (s.terminated | s.truncated) & ~ended
            success = jnp.where(first, reach.succeeded(s, jnp), success)
            closest = jnp.where(ended[:, None], closest, jnp.minimum(closest, s.dist))
            return (s, ended | first, success, closest), None

        n = codes.shape[0]
        init = (s, jnp.zeros(n, bool), jnp.zeros(n, bool), jnp.full(s.dist.shape, jnp.inf))
        (s, _, success, closest), _ = jax.lax.scan(body, init, None, length=cfg.env.episode_length)
        return success, closest, s.task.has_target

    def outcomes(actor):
        success, closest, has_target = map(np.asarray, run(actor))
        return success, closest[has_target]

    return outcomes


@pytest.mark.long
def test_smoke_preset_learns(tmp_path):
    """Trained against untrained on the same 2 x 128 unseen episodes: the success rates' 95 %
    Wilson intervals are apart, and the median closest approach to the targets is at most half
    the untrained actor's (about 0.06 m against 0.26 m where measured). Both are comparisons
    within the run, so they hold on any CPU's floating point; a trainer whose update does not
    learn fails both."""
    cfg = preset("smoke")
    trainer = Trainer(cfg)
    env, agent = ReachEnv(cfg.env), trainer.agent
    codes = jnp.concatenate([jnp.full(LEARN_EPISODES, Mode.SINGLE), jnp.full(LEARN_EPISODES, Mode.DUAL)])
    outcomes = _reach_outcomes(cfg, env, agent, evaluation.eval_episode_keys(codes, 777), codes)
    untrained = outcomes(training.tested_actor(cfg, trainer.init()))
    summary = training.train(cfg, tmp_path, progress=False, trainer=trainer)
    trained = outcomes(training.tested_actor(cfg, summary["state"]))
    n = len(codes)
    before, after = (evaluation.wilson_interval(int(o[0].sum()), n) for o in (untrained, trained))
    assert after[0] > before[1], f"success {untrained[0].sum()}/{n} untrained, {trained[0].sum()}/{n} trained"
    near_before, near_after = float(np.median(untrained[1])), float(np.median(trained[1]))
    assert near_after <= 0.5 * near_before, f"median closest approach {near_before:.3f} m untrained, {near_after:.3f} m trained"
