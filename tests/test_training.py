"""The training loop: one jitted iteration, exact resume, NaN guard, run-directory contents."""

import dataclasses
import pickle

import jax
import numpy as np
import pytest

from mjx_grasp import training
from mjx_grasp.config import preset
from mjx_grasp.rundir import RunDir, RunDirError, load_checkpoint, read_config
from mjx_grasp.trainer import Trainer, TrainingError


@pytest.fixture(scope="module")
def cfg():
    base = preset("smoke")
    return dataclasses.replace(base, total_env_steps=8 * base.env_steps_per_iter, warmup_env_steps=base.env_steps_per_iter,
                               checkpoint_every_iters=4, eval_every_env_steps=4 * base.env_steps_per_iter, eval_episodes=4)


@pytest.fixture(scope="module")
def trainer(cfg):
    return Trainer(cfg)


@pytest.fixture(scope="module")
def full_run(cfg, trainer, tmp_path_factory):
    run_dir = tmp_path_factory.mktemp("full")
    return run_dir, training.train(cfg, run_dir, progress=False, trainer=trainer)


def _leaves(ts):
    return [np.asarray(x) for x in jax.tree_util.tree_leaves(ts)]


def test_one_iteration_is_one_device_call(trainer):
    ts = trainer.init()
    ts, stats = trainer.iterate(ts)  # compiled (or cached) here
    jax.block_until_ready(stats)
    with jax.transfer_guard("disallow"):
        ts, stats = trainer.iterate(ts)
        jax.block_until_ready(stats)
    assert int(ts.iteration) == 2


def test_run_directory_holds_every_artifact(full_run, cfg):
    run_dir, summary = full_run
    for name in ("config.json", "metrics.csv", "checkpoints/checkpoint.pkl", "best_policy.pkl", "best_policy.npz",
                 "learning_curve.png"):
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


def test_checkpoint_of_another_config_is_refused(cfg, trainer, full_run, tmp_path):
    run_dir, _ = full_run
    blob = pickle.loads((run_dir / RunDir.CHECKPOINT).read_bytes())
    blob["leaves"] = blob["leaves"][:-1]
    (tmp_path / "checkpoints").mkdir()
    (tmp_path / RunDir.CHECKPOINT).write_bytes(pickle.dumps(blob))
    with pytest.raises(RunDirError, match="does not match"):
        load_checkpoint(RunDir(tmp_path), trainer.init())
    (tmp_path / RunDir.CHECKPOINT).write_bytes(b"garbage")
    with pytest.raises(RunDirError, match="unreadable"):
        load_checkpoint(RunDir(tmp_path), trainer.init())


@pytest.mark.long
def test_smoke_preset_learns(tmp_path):
    cfg = preset("smoke")
    trainer = Trainer(cfg)
    final_step = cfg.step_size_schedule[-1]
    untrained = jax.device_get(trainer.evaluate(trainer.init().agent.actor, final_step))
    summary = training.train(cfg, tmp_path, progress=False, trainer=trainer)
    trained = jax.device_get(trainer.evaluate(summary["state"].agent.actor, final_step))
    score = lambda ev: float(ev["eval_single_success"]) + float(ev["eval_dual_success"])
    assert score(trained) >= score(untrained) + 0.2, (untrained, trained)
