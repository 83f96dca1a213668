"""Command-line contracts: files are data, never code; bad input is one line and exit 2, before
any work; stdout carries only the command's result."""

import json
import os
import pathlib
import pickle
import subprocess
import sys

import jax
import pytest

import eval as eval_cli
import train as train_cli
from mjx_grasp import export
from mjx_grasp.agents import MultiAgentTD3
from mjx_grasp.config import TrainConfig, to_dict, to_json

ROOT = pathlib.Path(__file__).resolve().parents[1]


class _Payload:
    """A pickle that creates a file when it is loaded: what a hostile run directory could hold."""

    def __init__(self, marker: pathlib.Path) -> None:
        self.marker = marker

    def __reduce__(self):
        return (pathlib.Path.touch, (self.marker,))


def _crafted_run(tmp_path: pathlib.Path) -> tuple[pathlib.Path, pathlib.Path]:
    run, marker = tmp_path / "shared_run", tmp_path / "code_ran"
    (run / "checkpoints").mkdir(parents=True)
    payload = pickle.dumps(_Payload(marker))
    (run / "best_policy.pkl").write_bytes(payload)
    (run / "checkpoints" / "checkpoint.pkl").write_bytes(payload)
    (run / "config.json").write_text(to_json(TrainConfig()))
    assert not marker.exists()
    return run, marker


@pytest.fixture(scope="module")
def policy_file(tmp_path_factory):
    cfg = TrainConfig()
    actor = MultiAgentTD3(cfg.agent).init(jax.random.PRNGKey(0)).actor
    return export.write_policy(tmp_path_factory.mktemp("policy") / "policy.npz", actor, to_dict(cfg), {"score": 0.0})


def test_eval_refuses_a_missing_policy(tmp_path, capsys):
    assert eval_cli.main(["reach", str(tmp_path / "nope")]) == 2
    assert "no trained policy" in capsys.readouterr().err


@pytest.mark.parametrize("command", [["reach"], ["robustness"], ["replay", "--episodes", "1"], ["export", "--out", "x.npz"]])
def test_a_crafted_pickle_is_refused_and_never_runs(tmp_path, capsys, command):
    run, marker = _crafted_run(tmp_path)
    for source in (run, run / "best_policy.pkl"):
        argv = [command[0], str(source), *command[1:]]
        if command[0] == "export":
            argv[-1] = str(tmp_path / "x.npz")
        assert eval_cli.main(argv) == 2
        err = capsys.readouterr().err.strip()
        assert len(err.splitlines()) == 1 and "pickle" in err and "not loaded" in err
    assert not marker.exists()
    assert not (tmp_path / "x.npz").exists()


def test_train_refuses_a_pickled_checkpoint_without_loading_it(tmp_path, capsys):
    run, marker = _crafted_run(tmp_path)
    assert train_cli.main(["--resume", str(run), "--no-progress"]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "checkpoint.pkl is a pickle" in err
    assert not marker.exists()


def test_train_refuses_resume_without_a_run(tmp_path, capsys):
    assert train_cli.main(["--resume", str(tmp_path)]) == 2
    assert "cannot resume" in capsys.readouterr().err


@pytest.mark.parametrize("edit,message", [
    (lambda d: d.pop("seed"), "field 'seed' is missing"),
    (lambda d: d["agent"].pop("batch_size"), "field 'batch_size' is missing"),
    (lambda d: d.__setitem__("sede", 1), "unknown field 'sede'"),
    (lambda d: d.__setitem__("num_envs", "32"), "num_envs must be int"),
    (lambda d: d["env"].__setitem__("p_dual", 2.0), "p_dual must be in"),
    (None, "not valid JSON"),
])
def test_a_damaged_or_edited_config_is_refused_on_resume(tmp_path, capsys, edit, message):
    if edit is None:
        (tmp_path / "config.json").write_text('{"seed": 0,')
    else:
        d = json.loads(to_json(TrainConfig()))
        edit(d)
        (tmp_path / "config.json").write_text(json.dumps(d))
    before = (tmp_path / "config.json").read_bytes()
    assert train_cli.main(["--resume", str(tmp_path), "--no-progress"]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and message in err, err
    assert (tmp_path / "config.json").read_bytes() == before


@pytest.mark.parametrize("argv", [
    ["--total-env-steps", "2147483648"], ["--seed", "-1"], ["--seed", str(2**64)], ["--devices", "0"],
    ["--resume", "x", "--overwrite"],
])
def test_train_range_checks(argv, capsys):
    with pytest.raises(SystemExit) as e:
        train_cli.main(argv)
    assert e.value.code == 2 and "error:" in capsys.readouterr().err


@pytest.mark.parametrize("argv", [
    ["reach", "p", "--noise", "nan"], ["reach", "p", "--noise", "inf"], ["reach", "p", "--episodes", "1000000000000"],
    ["reach", "p", "--episodes", "0"], ["replay", "p", "--seed", "-1"], ["robustness", "p", "--noises", "0.01", "nan"],
    ["replay", "p", "--video-size", "0", "10"],
])
def test_eval_range_checks(argv, capsys):
    with pytest.raises(SystemExit) as e:
        eval_cli.main(argv)
    assert e.value.code == 2 and "error:" in capsys.readouterr().err


def test_outputs_are_checked_before_any_work(policy_file, tmp_path, capsys):
    blocked = tmp_path / "a_file"
    blocked.write_text("a file where a folder should be")
    for flag in ("--video", "--plots"):
        target = blocked / ("out.mp4" if flag == "--video" else "plots")
        assert eval_cli.main(["replay", str(policy_file), "--episodes", "1", "--json", flag, str(target)]) == 2
        out, err = capsys.readouterr()
        assert out == "" and len(err.strip().splitlines()) == 1 and "not writable" in err  # no episode ran
    assert train_cli.main(["--preset", "smoke", "--run-dir", str(blocked / "run"), "--no-progress"]) == 2
    assert "not writable" in capsys.readouterr().err


def test_a_run_folder_made_for_a_run_that_fails_before_writing_goes_again(tmp_path, capsys, monkeypatch):
    from mjx_grasp import training

    def disk_full(cfg, run_dir, **kwargs):
        raise OSError(28, "No space left on device", str(pathlib.Path(run_dir) / "config.json"))

    monkeypatch.setattr(training, "train", disk_full)
    (tmp_path / "kept").mkdir()  # there before: stays
    assert train_cli.main(["--preset", "smoke", "--run-dir", str(tmp_path / "kept" / "new" / "run"), "--no-progress"]) == 2
    assert "No space left" in capsys.readouterr().err
    assert [p.name for p in tmp_path.iterdir()] == ["kept"] and not any((tmp_path / "kept").iterdir())


def test_a_finished_run_needs_resume_or_overwrite(tmp_path, capsys):
    (tmp_path / "config.json").write_text(to_json(TrainConfig()))
    (tmp_path / "metrics.csv").write_text("iteration\n1\n")
    before = {p.name: p.read_bytes() for p in tmp_path.iterdir()}
    assert train_cli.main(["--preset", "smoke", "--run-dir", str(tmp_path), "--no-progress"]) == 2
    err = capsys.readouterr().err
    assert "already holds a run" in err and "--resume" in err and "--overwrite" in err
    assert {p.name: p.read_bytes() for p in tmp_path.iterdir()} == before


@pytest.mark.long
def test_json_stdout_is_one_standard_json_line(policy_file):
    """A subprocess, as a user's pipe into jq sees it: nothing on stdout but the result."""
    out = subprocess.run([sys.executable, "eval.py", "reach", str(policy_file), "--episodes", "2", "--json"],
                         cwd=ROOT, capture_output=True, text=True, env={**os.environ, "JAX_PLATFORMS": "cpu"})
    assert out.returncode == 0, out.stderr[-2000:]
    lines = out.stdout.strip().splitlines()
    assert len(lines) == 1, out.stdout
    result = json.loads(lines[0], parse_constant=lambda c: pytest.fail(f"non-standard JSON constant {c}"))
    assert result["episodes"] == 2 and result["mean_steps"] is None  # no success: null, not NaN
    assert "warp" not in out.stdout


def test_an_interrupted_training_exits_130_with_the_resume_command(tmp_path, capsys, monkeypatch):
    from mjx_grasp import training

    def stopped(cfg, run_dir, **kwargs):
        raise training.Interrupted(run_dir, 7, 1792)

    monkeypatch.setattr(training, "train", stopped)
    assert train_cli.main(["--preset", "smoke", "--run-dir", str(tmp_path / "run"), "--no-progress"]) == 130
    out, err = capsys.readouterr()
    assert out == "" and len(err.strip().splitlines()) == 1
    assert f"python train.py --resume {tmp_path / 'run'}" in err and "iteration 7" in err
