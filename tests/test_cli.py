"""Command-line contracts: clear one-line errors, and the Wilson interval."""

import pytest

import eval as eval_cli
import train as train_cli


def test_wilson_interval_known_values():
    lo, hi = eval_cli.wilson_interval(8, 10)
    assert lo == pytest.approx(0.4902, abs=1e-4) and hi == pytest.approx(0.9433, abs=1e-4)
    lo, hi = eval_cli.wilson_interval(0, 50)
    assert lo == 0.0 and hi == pytest.approx(0.0714, abs=1e-4)


def test_eval_refuses_a_missing_policy(tmp_path, capsys):
    assert eval_cli.main(["reach", str(tmp_path / "nope")]) == 2
    assert "no trained policy" in capsys.readouterr().err


def test_eval_refuses_a_corrupt_policy(tmp_path, capsys):
    bad = tmp_path / "best_policy.pkl"
    bad.write_bytes(b"not a pickle")
    assert eval_cli.main(["reach", str(bad)]) == 2
    assert "not a policy" in capsys.readouterr().err


def test_train_refuses_resume_without_a_run(tmp_path, capsys):
    assert train_cli.main(["--resume", str(tmp_path)]) == 2
    assert "cannot resume" in capsys.readouterr().err
