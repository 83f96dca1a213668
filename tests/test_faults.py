"""Faults a run directory from someone else, or a damaged one, must not turn into lost work or
writes outside the folder the user named. Every case is refused before anything compiles."""

import contextlib
import csv
import os
import pathlib

import pytest

import train as train_cli
from mjx_grasp import rundir, training
from mjx_grasp.config import preset
from mjx_grasp.rundir import RunDir, RunDirError
from mjx_grasp.training import metric_fields


@pytest.fixture
def cfg():
    return preset("smoke")


def _finished_run(path: pathlib.Path, cfg, iterations: int | None = None) -> RunDir:
    """A run directory as a run leaves it: config, metrics up to ``iterations`` (default: the
    end), a checkpoint, a policy file and TensorBoard events."""
    run = RunDir(path)
    run.path.mkdir(parents=True, exist_ok=True)
    rundir.write_config(run, cfg)
    fields = metric_fields(cfg)
    with open(run.metrics, "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(fields)
        for it in range(1, (cfg.iterations if iterations is None else iterations) + 1):
            w.writerow([it, it * cfg.env_steps_per_iter] + [0.0] * (len(fields) - 2))
    run.checkpoint.parent.mkdir()
    run.checkpoint.write_bytes(b"a checkpoint")
    run.best_policy.write_bytes(b"a policy")
    run.tensorboard.mkdir()
    (run.tensorboard / "events.out").write_bytes(b"events")
    return run


def _snapshot(folder: pathlib.Path) -> dict[str, bytes | None]:
    """Every path under ``folder`` with its bytes (None for a folder), links not followed."""
    out = {}
    for p in sorted(folder.rglob("*")):
        out[str(p.relative_to(folder))] = None if p.is_dir() and not p.is_symlink() else (
            os.readlink(p).encode() if p.is_symlink() else p.read_bytes())
    return out


@pytest.mark.parametrize("link", [RunDir.LOCK, RunDir.TENSORBOARD, RunDir.METRICS, "checkpoints"])
def test_a_linked_file_of_the_run_is_refused_and_nothing_outside_is_written(cfg, tmp_path, link, capsys):
    run = _finished_run(tmp_path / "run", cfg, iterations=3)
    outside = tmp_path / "outside"
    outside.mkdir()
    (outside / "precious.txt").write_text("keep me")
    target = outside if link in (RunDir.TENSORBOARD, "checkpoints") else outside / "precious.txt"
    place = run.path / link
    if os.path.lexists(place):
        os.rename(place, tmp_path / "moved-away")
    place.symlink_to(target)
    before = _snapshot(outside), _snapshot(run.path)
    assert train_cli.main(["--resume", str(run.path), "--no-progress"]) == 2
    assert "symbolic link" in capsys.readouterr().err
    assert (_snapshot(outside), _snapshot(run.path)) == before
    with pytest.raises(RunDirError, match="symbolic link"):
        training.train(cfg, run.path, overwrite=True, progress=False)
    assert (_snapshot(outside), _snapshot(run.path)) == before


def test_the_lock_is_never_opened_through_a_link(tmp_path):
    run = RunDir(tmp_path / "run")
    run.path.mkdir()
    victim = tmp_path / "victim.txt"
    victim.write_text("keep me")
    run.lock.symlink_to(victim)
    with pytest.raises(RunDirError, match="lock"), rundir.run_lock(run):
        pytest.fail("the lock was taken through a link")
    assert victim.read_text() == "keep me"


def test_overwrite_deletes_only_a_run_of_ours(cfg, tmp_path, capsys):
    folder = tmp_path / "not-a-run"
    folder.mkdir()
    (folder / "config.json").write_text('{"my": "own settings"}')
    (folder / "tb").mkdir()
    (folder / "tb" / "notes.txt").write_text("mine")
    (folder / "result.json").write_text("[]")
    before = _snapshot(folder)
    assert train_cli.main(["--preset", "smoke", "--run-dir", str(folder), "--overwrite", "--no-progress"]) == 2
    assert "no mjx-grasp run" in capsys.readouterr().err
    assert _snapshot(folder) == before


def test_overwrite_that_cannot_move_the_old_run_aside_leaves_it_whole(cfg, tmp_path, monkeypatch):
    run = _finished_run(tmp_path / "run", cfg)
    before = _snapshot(run.path)
    real_rename, calls = os.rename, []

    def rename(src, dst):
        calls.append(src)
        if len(calls) == 3:  # the third file of the run: the disk refuses
            raise OSError(28, "No space left on device")
        real_rename(src, dst)

    monkeypatch.setattr(os, "rename", rename)
    with pytest.raises(RunDirError, match="left as it was"):
        rundir.prepare_new_run(run, overwrite=True)
    monkeypatch.undo()
    assert _snapshot(run.path) == before
    assert sorted(p.name for p in rundir.prepare_new_run(run, overwrite=True)) == sorted(
        ["config.json", "metrics.csv", "tb", "checkpoints", "best_policy.npz"])
    assert list(run.path.iterdir()) == []  # the old run, and the folder it was moved aside into, are gone


def test_a_run_whose_checkpoint_is_gone_is_not_started_again_from_zero(cfg, tmp_path, capsys):
    run = _finished_run(tmp_path / "run", cfg)
    os.remove(run.checkpoint)
    os.rmdir(run.checkpoint.parent)
    before = _snapshot(run.path)
    assert train_cli.main(["--resume", str(run.path), "--no-progress"]) == 2
    err = capsys.readouterr().err
    assert "no checkpoint" in err and f"logged {cfg.iterations} iterations" in err and "--overwrite" in err
    assert _snapshot(run.path) == before


def test_a_run_stopped_before_its_first_checkpoint_may_start_again(cfg, tmp_path):
    run = _finished_run(tmp_path / "run", cfg, iterations=cfg.checkpoint_every_iters - 1)
    os.remove(run.checkpoint)
    assert rundir.lost_checkpoint(run, cfg) is None
    _finished_run(tmp_path / "later", cfg, iterations=cfg.checkpoint_every_iters)
    later = RunDir(tmp_path / "later")
    os.remove(later.checkpoint)
    assert "no checkpoint" in rundir.lost_checkpoint(later, cfg)


@pytest.mark.parametrize("flag", ["--run-dir", "--resume"])
def test_an_empty_folder_name_is_refused(flag, capsys):
    with pytest.raises(SystemExit) as e:
        train_cli.parse([flag, ""])
    assert e.value.code == 2 and "empty path" in capsys.readouterr().err


@pytest.mark.parametrize("argv", [
    ["reach", ""], ["export", "p.npz", "--out", ""], ["export", "p.npz", "--out", "q.npz", "--onnx", ""],
    ["belt", "p.npz", "--out", ""], ["conveyor-sweep", "p.npz", "--out", ""], ["conveyor", "p.npz", "--plots", ""],
    ["conveyor", "p.npz", "--video", ""], ["pick-place", "p.npz", "--plots", ""], ["pick-place", "p.npz", "--video", ""],
    ["experiments", "--suite", "compare", "--out", ""],
])
def test_an_empty_path_to_eval_is_refused_not_taken_for_the_current_folder(argv, capsys):
    import eval as eval_cli

    with pytest.raises(SystemExit) as e:
        eval_cli.parser().parse_args(argv)
    assert e.value.code == 2 and "an empty path" in capsys.readouterr().err


# ------------------------------------------------------------------ files from someone else ----
def _config_text(cfg) -> str:
    from mjx_grasp.config import to_json

    return to_json(cfg)


@pytest.mark.parametrize("edit, message", [
    (lambda t: t.replace('"eval_noise": 0.01', '"eval_noise": NaN'), "NaN is not a number JSON allows"),
    (lambda t: t.replace('"gamma": 0.99', '"gamma": Infinity'), "Infinity is not a number JSON allows"),
    (lambda t: t.replace('"eval_noise": 0.01', '"eval_noise": 1e400'), "out of range"),
    (lambda t: t.replace('"episode_length": 256', '"episode_length": 1000000000000'), "episode_length must be below 2"),
    (lambda t: t.replace('"seed": 0', '"seed": ' + "9" * 5000), "a number of 5000 characters"),
    (lambda t: t.replace('"seed": 0', '"seed": ' + "[" * 100_000 + "]" * 100_000), "nested too deeply"),
])
def test_a_config_json_out_of_bounds_is_refused_in_one_line(cfg, tmp_path, edit, message, capsys):
    run = _finished_run(tmp_path / "run", cfg, iterations=2)
    text = edit(_config_text(cfg))
    assert text != _config_text(cfg)
    run.config.write_text(text)
    assert train_cli.main(["--resume", str(run.path), "--no-progress"]) == 2
    err = capsys.readouterr().err
    assert message in err and len(err.strip().splitlines()) == 1, err[:500]


def test_a_policy_file_with_an_outsized_description_is_refused(tmp_path):
    import numpy as np

    from mjx_grasp.policy import PolicyFileError, load_policy

    for meta in ("[" * 100_000 + "]" * 100_000, '{"format": ' + "7" * 5000 + "}", '{"x": NaN}'):
        path = tmp_path / "policy.npz"
        np.savez(path, meta=np.array(meta))
        with pytest.raises(PolicyFileError, match="not valid JSON"):
            load_policy(path)


def test_a_checkpoint_whose_record_is_not_ours_is_refused_before_training(tmp_path):
    """A valid checksum over a record this version never writes: refused when read, not in a
    traceback after the first iterations."""
    import numpy as np

    from mjx_grasp.rundir import read_checkpoint, save_checkpoint

    run = RunDir(tmp_path / "run")
    run.path.mkdir()
    state = {"x": np.zeros(3)}
    for extra in ({"best": "the best"}, {"best": {"score": -1.0, "eval": {"eval_single_success": "high"}}}, {}):
        save_checkpoint(run, state, extra)
        with pytest.raises(RunDirError, match="record of the run"):
            read_checkpoint(run)
    save_checkpoint(run, state, {"best": {"score": -1.0, "eval": None}})
    assert read_checkpoint(run)[1] == {"best": {"score": -1.0, "eval": None}}


# ----------------------------------------------------------------- configs of earlier versions ----
FIXTURE_POLICY = pathlib.Path(__file__).parent / "fixtures" / "conveyor_policy.npz"


@pytest.fixture
def conveyor_cfg():
    """The config of the fixture's policy, in today's fields (its layer sizes fit this config)."""
    from mjx_grasp.rundir import load_trained

    return load_trained(FIXTURE_POLICY)[1]


def _policy_recording(path: pathlib.Path, cfg) -> None:
    """A policy file as train.py writes it, recording ``cfg`` as its training config."""
    from mjx_grasp.config import to_dict
    from mjx_grasp.export import actor_params, write_policy
    from mjx_grasp.policy import load_policy

    write_policy(path, actor_params(load_policy(FIXTURE_POLICY)), to_dict(cfg), {"env_steps": 0})


def _without(text: str, *path: str) -> str:
    import json

    data = json.loads(text)
    d = data
    for part in path[:-1]:
        d = d[part]
    del d[path[-1]]
    return json.dumps(data)


@pytest.mark.parametrize("path", [("env", "estimator"), ("env", "belt_lead_time"),
                                  ("env", "reward", "completion_rule")])
def test_a_behaviour_field_removed_from_config_json_is_never_guessed(conveyor_cfg, tmp_path, path, capsys):
    """config.json holds later fields, so a missing one was removed: refused when the run has no
    policy file to take it from, taken from it when it does."""
    cfg = conveyor_cfg
    capsys.readouterr()
    run = _finished_run(tmp_path / "run", cfg, iterations=2)  # its policy file is not one
    run.config.write_text(_without(_config_text(cfg), *path))
    assert train_cli.main(["--resume", str(run.path), "--no-progress"]) == 2
    err = capsys.readouterr().err
    assert ".".join(path) in err and "not guessed" in err and len(err.strip().splitlines()) == 1, err

    import dataclasses

    trained = dataclasses.replace(cfg, env=dataclasses.replace(cfg.env, belt_lead_time=0.5))
    _policy_recording(run.best_policy, trained)
    run.config.write_text(_without(_config_text(trained), *path))
    assert rundir.read_config(run) == trained  # what the policy was trained with, not today's default
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and f"taken from the run's policy file: {'.'.join(path)}=" in err[0], err


def test_a_policy_file_with_a_removed_behaviour_field_is_refused(conveyor_cfg, tmp_path, capsys):
    import eval as eval_cli

    cfg = conveyor_cfg
    capsys.readouterr()
    path = tmp_path / "policy.npz"
    from mjx_grasp.config import to_dict
    from mjx_grasp.export import actor_params, write_policy
    from mjx_grasp.policy import load_policy

    record = to_dict(cfg)
    del record["env"]["estimator"]  # while it keeps select_noise and schedule_env_steps, added after it
    write_policy(path, actor_params(load_policy(FIXTURE_POLICY)), record, {"env_steps": 0})
    assert eval_cli.main(["reach", str(path), "--episodes", "2"]) == 2
    err = capsys.readouterr().err
    assert "env.estimator" in err and "not guessed" in err and len(err.strip().splitlines()) == 1, err


def test_an_older_policy_file_says_in_one_line_what_it_filled_in(capsys, monkeypatch):
    from mjx_grasp.rundir import load_trained

    monkeypatch.setattr(rundir, "_said", set())  # a fresh process
    _, trained = load_trained(FIXTURE_POLICY)  # written before the estimator existed
    load_trained(FIXTURE_POLICY)  # said once, however often a command reads the file
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith(f"note: {FIXTURE_POLICY}: filled in"), err
    assert 'env.estimator={"filter_camera": false, "predict_latency": false}' in err[0]
    assert not trained.env.estimator.filter_camera and not trained.env.estimator.predict_latency


# ---------------------------------------------------------------------- what a kill leaves ----
def test_the_lock_holder_removes_the_temporary_files_a_killed_trainer_left(cfg, tmp_path):
    run = _finished_run(tmp_path / "run", cfg, iterations=2)
    left = [run.checkpoint.parent / ".checkpoint.tmp-99999.msgpack", run.path / ".metrics.tmp-99999.csv"]
    for p in left:
        p.write_bytes(b"x" * 1000)
    (run.path / ".notes").write_text("a user's file")
    with rundir.run_lock(run):
        assert not any(p.exists() for p in left)
    assert (run.path / ".notes").read_text() == "a user's file" and run.checkpoint.is_file()


def test_a_metrics_file_cut_in_half_says_how_many_iterations_are_gone(cfg, tmp_path):
    run = _finished_run(tmp_path / "run", cfg, iterations=120)
    text = run.metrics.read_text()
    run.metrics.write_text(text[: len(text) // 2])
    note = rundir.repair_metrics(run, metric_fields(cfg), 120)
    kept = len(run.metrics.read_text().splitlines()) - 1
    assert f"{120 - kept} of the checkpoint's 120 iterations are not in it" in note, note
    assert f"first missing: {kept + 1}, last: 120" in note


def test_a_metrics_field_past_the_csv_limit_is_a_clear_error(cfg, tmp_path):
    run = _finished_run(tmp_path / "run", cfg, iterations=3)
    with open(run.metrics, "a") as f:
        f.write("4," + "9" * 200_000 + "\n")
    with pytest.raises(RunDirError, match="is damaged .*move it aside"):
        rundir.repair_metrics(run, metric_fields(cfg), 3)


# ----------------------------------------------------------------------------- write errors ----
def test_a_write_that_fails_is_one_line_and_exit_2(tmp_path, monkeypatch, capsys):
    def full_disk(*args, **kwargs):
        raise OSError(28, "No space left on device", str(tmp_path / "run" / "metrics.csv"))

    monkeypatch.setattr(training, "train", full_disk)
    assert train_cli.main(["--preset", "smoke", "--run-dir", str(tmp_path / "run"), "--no-progress"]) == 2
    err = capsys.readouterr().err.strip()
    assert err == (f"error: could not write {tmp_path / 'run' / 'metrics.csv'}: No space left on device; "
                   "what was written before is left as it was")


# --------------------------------------------------------------------------- bench scripts ----
@pytest.mark.parametrize("args, message", [
    (["--rates", "nan"], "--rates: the arrival rate"), (["--rates", "-4"], "--rates: the arrival rate"),
    (["--minutes", "inf"], "--minutes: the simulated minutes"), (["--busy", "nan/nan"], "--busy: a busy time"),
    (["--busy", "11"], "a busy pair is BLOCK/ROD"), (["--belt-speed", "0"], "--belt-speed"),
])
def test_the_capacity_bench_checks_its_flags_before_any_work(args, message):
    import subprocess
    import sys

    root = pathlib.Path(__file__).resolve().parents[1]
    policy = root / "tests" / "fixtures" / "conveyor_policy.npz"
    done = subprocess.run([sys.executable, str(root / "bench" / "cell_capacity.py"), str(policy), *args],
                          capture_output=True, text=True, timeout=120)
    assert done.returncode == 2 and message in done.stderr and "Traceback" not in done.stderr, done.stderr[-500:]


def test_the_capacity_bench_refuses_a_stopped_belt_policy(tmp_path):
    import subprocess
    import sys

    import jax

    from mjx_grasp.agents import MultiAgentTD3
    from mjx_grasp.config import TrainConfig, to_dict
    from mjx_grasp.export import write_policy

    cfg = TrainConfig()  # a stopped belt: the policy does not observe the belt's speed
    path = write_policy(tmp_path / "still.npz", MultiAgentTD3(cfg.agent).init(jax.random.PRNGKey(0)).actor,
                        to_dict(cfg), {"score": 0.0})
    root = pathlib.Path(__file__).resolve().parents[1]
    done = subprocess.run([sys.executable, str(root / "bench" / "cell_capacity.py"), str(path)],
                          capture_output=True, text=True, timeout=300)
    assert done.returncode == 2 and "trained on a stopped belt" in done.stderr, done.stderr[-500:]
    assert "Traceback" not in done.stderr


# ------------------------------------------------------------------------------- signals ----
def test_a_stop_whose_exception_python_dropped_prints_no_traceback():
    """A signal handled inside a finaliser: Python drops its exception ("Exception ignored in
    ..."); the record keeps the stop, so nothing is printed. Other dropped errors still are."""
    import subprocess
    import sys

    code = """if True:
        import signal
        from mjx_grasp import signals
        signals.stop_on_signals()
        class Finalised:
            def __init__(self, signum): self.signum = signum
            def __del__(self): signals._handler(self.signum, None)
        class Broken:
            def __del__(self): raise ValueError("a real bug")
        Finalised(signal.SIGTERM)
        print("pending", signals.pending())
        Broken()
    """
    p = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert p.stdout.strip() == "pending 15", p
    assert "Terminated" not in p.stderr and "Finalised" not in p.stderr, p.stderr
    assert "ValueError: a real bug" in p.stderr, p.stderr


def test_a_signal_after_the_command_finished_does_not_change_its_exit_code():
    """SIGTERM while a finished command's interpreter is torn down (its results printed, its
    files whole): Python puts the default handlers back there, and SIGTERM killed it (-15)."""
    import signal
    import subprocess
    import sys
    import time

    code = """if True:
        import atexit, time
        from mjx_grasp import signals
        signals.stop_on_signals()
        atexit.register(lambda: (print("tearing down", flush=True), time.sleep(0.3)))
        signals.exit_process(0)
    """
    p = subprocess.Popen([sys.executable, "-c", code], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    assert p.stdout.readline().strip() == "tearing down"
    while p.poll() is None:  # a scheduler's SIGTERM, again and again, until the process is gone
        p.send_signal(signal.SIGTERM)
        time.sleep(0.002)
    assert p.returncode == 0, p.stderr.read()


def test_a_signal_whose_exception_is_lost_still_stops_the_command(monkeypatch):
    import signal

    from mjx_grasp import signals

    monkeypatch.setattr(signals, "_received", [])
    assert signals.pending() is None
    with contextlib.suppress(signals.Terminated):  # the handler ran in a gc callback: its exception was dropped
        signals._handler(signal.SIGTERM, None)
    assert signals.pending() == signal.SIGTERM
    with pytest.raises(signals.Terminated) as e:
        signals.raise_if_pending()
    assert signals.outcome(e.value) == ("terminated", 143)
    assert training.StopRequest().requested  # a training loop that starts now stops at its first boundary


def _group(pid: int) -> list[str]:
    import subprocess

    return subprocess.run(["pgrep", "-g", str(pid)], capture_output=True, text=True).stdout.split()


@pytest.mark.long
def test_sigterm_stops_a_sweep_its_workers_and_leaves_no_file(tmp_path):
    import signal
    import subprocess
    import sys
    import time

    root = pathlib.Path(__file__).resolve().parents[1]
    out = tmp_path / "sweep"
    cmd = [sys.executable, str(root / "eval.py"), "belt", str(root / "tests" / "fixtures" / "conveyor_policy.npz"),
           "--speeds", "0.1", "--objects", "gangue", "wood", "--episodes", "50", "--out", str(out), "--workers", "2",
           "--json"]
    p = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, start_new_session=True)
    deadline = time.monotonic() + 120
    while len(_group(p.pid)) < 3 and time.monotonic() < deadline:  # the parent, its workers, the resource tracker
        time.sleep(0.5)
    assert len(_group(p.pid)) >= 3, "the sweep's workers never started"
    time.sleep(3)
    p.send_signal(signal.SIGTERM)
    _, err = p.communicate(timeout=120)
    assert p.returncode == 143 and "error: terminated" in err and "Traceback" not in err, err[-1000:]
    deadline = time.monotonic() + 20
    while _group(p.pid) and time.monotonic() < deadline:
        time.sleep(0.5)
    assert _group(p.pid) == [], "worker processes outlived the command"
    assert not out.exists() or list(out.iterdir()) == []


def test_sigterm_while_training_starts_up_says_so_and_exits_143(tmp_path):
    import signal
    import subprocess
    import sys
    import time

    root = pathlib.Path(__file__).resolve().parents[1]
    p = subprocess.Popen([sys.executable, str(root / "train.py"), "--preset", "smoke", "--run-dir", str(tmp_path / "run"),
                          "--no-progress"], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    time.sleep(2.0)
    p.send_signal(signal.SIGTERM)
    _, err = p.communicate(timeout=300)
    assert p.returncode == 143 and "error: terminated" in err, err[-1000:]
