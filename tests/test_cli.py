"""Command-line contracts: clear one-line errors."""

import eval as eval_cli
import train as train_cli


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
