"""Policy export: the npz file, its numpy runtime (no JAX), ONNX, and every bad file refused."""

import json
import os
import pathlib
import pickle
import subprocess
import sys

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import eval as eval_cli
from mjx_grasp import export
from mjx_grasp.agents import MultiAgentTD3
from mjx_grasp.config import AgentConfig, TrainConfig, to_dict, to_json
from mjx_grasp.policy import PolicyFileError, load_policy
from mjx_grasp.rundir import RunDir


@pytest.fixture(scope="module")
def trained(tmp_path_factory):
    """A run directory's best policy as training writes it, with random (untrained) full-size actors."""
    cfg = TrainConfig(agent=AgentConfig())
    agent = MultiAgentTD3(cfg.agent)
    actor = agent.init(jax.random.PRNGKey(0)).actor
    run = tmp_path_factory.mktemp("run")
    export.write_policy(RunDir(run).best_policy, actor, to_dict(cfg), {"score": 0.5})
    (run / "config.json").write_text(to_json(cfg))
    return run, agent, actor


@pytest.fixture(scope="module")
def exported(trained, tmp_path_factory):
    run, _, _ = trained
    out = tmp_path_factory.mktemp("out")
    return export.export_npz(run, out / "policy.npz"), export.export_onnx(run, out / "policy.onnx")


def _obs(n, seed=0):
    return np.random.default_rng(seed).normal(size=(n, 2, 22)).astype(np.float32)


def test_numpy_and_onnx_match_the_jax_actor(trained, exported):
    _, agent, actor = trained
    npz, onnx_path = exported
    obs = _obs(512)
    ref = np.asarray(agent.act(actor, jnp.asarray(obs)))
    policy = load_policy(npz)
    # three runtimes, each with its own float32 kernels: a dot product of k <= 256 terms of unit
    # scale rounds by about sqrt(k) * eps = 2e-6 of its terms in whatever order it sums, so two
    # of them agree on a tanh output to within 1e-5; a wrong layer, layout or activation is off by 0.1
    tol = 1e-5
    a1, a2 = policy(obs[:, 0], obs[:, 1])
    np.testing.assert_allclose(np.stack([a1, a2], 1), ref, atol=tol)
    s1, s2 = policy(obs[0, 0], obs[0, 1])  # a single observation
    np.testing.assert_allclose(np.stack([s1, s2]), ref[0], atol=tol)
    import onnxruntime as ort

    sess = ort.InferenceSession(str(onnx_path), providers=["CPUExecutionProvider"])
    o1, o2 = sess.run(None, {"obs_arm1": obs[:, 0], "obs_arm2": obs[:, 1]})
    np.testing.assert_allclose(np.stack([o1, o2], 1), ref, atol=tol)


def test_the_file_describes_itself(exported):
    meta = load_policy(exported[0]).meta
    assert meta["network"]["sizes"] == [22, 256, 128, 64, 6]
    assert len(meta["observation"]["names"]) == 22 and meta["observation"]["names"][-1] == "done"
    assert meta["action"]["step_size"] == 0.1
    assert len(meta["joints"]["names"]) == 12 and meta["pose_constraint"]["mode"] == "tool_down"
    assert meta["training_config"]["agent"]["algo"] == "matd3"


def test_numpy_runtime_works_where_jax_cannot_be_imported(exported):
    code = ("import sys; sys.modules['jax'] = None; sys.modules['mujoco'] = None\n"
            "import numpy as np\n"
            "from mjx_grasp.policy import load_policy\n"
            f"p = load_policy({str(exported[0])!r})\n"
            "a1, a2 = p(np.zeros(22), np.zeros(22)); print(a1.shape, a2.shape)\n")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True,
                         cwd=os.path.dirname(os.path.dirname(__file__)))
    assert out.stdout.strip() == "(6,) (6,)"


def _rewrite(src, dst, edit):
    with np.load(src, allow_pickle=False) as f:
        arrays = {k: f[k] for k in f.files}
    edit(arrays)
    with open(dst, "wb") as f:
        np.savez(f, **arrays)
    return dst


def _meta_edit(fn):
    def edit(arrays):
        meta = json.loads(str(arrays["meta"]))
        fn(meta)
        arrays["meta"] = np.array(json.dumps(meta))
    return edit


@pytest.mark.parametrize("case,message", [
    ("missing", "not found"),
    ("truncated", r"not an \.npz archive \(truncated"),
    ("pickle", r"not an \.npz archive"),
    ("checksum", "checksum mismatch"),
    ("newer", "format version 2"),
    ("meta", "metadata checksum mismatch"),
    ("shape", "shapes"),
    ("nan", "NaN"),
])
def test_bad_files_are_refused(exported, tmp_path, case, message, capsys):
    good = exported[0]
    bad = tmp_path / "bad.npz"
    if case == "missing":
        bad = tmp_path / "nothing.npz"
    elif case == "truncated":
        bad.write_bytes(good.read_bytes()[: good.stat().st_size // 2])
    elif case == "pickle":  # numpy alone would take it for a pickle and suggest loading it unsafely
        bad.write_bytes(b"\x80\x04\x95\x10\x00\x00\x00\x00\x00\x00\x00}\x94.")
    elif case == "checksum":
        _rewrite(good, bad, lambda a: a.__setitem__("agent0.layer1.bias", a["agent0.layer1.bias"] + 1e-3))
    elif case == "newer":
        _rewrite(good, bad, _meta_edit(lambda m: m.__setitem__("format_version", 2)))
    elif case == "meta":  # a description edited by hand: here, a larger step size
        _rewrite(good, bad, _meta_edit(lambda m: m["action"].__setitem__("step_size", 0.2)))
    elif case == "shape":
        _rewrite(good, bad, lambda a: a.__setitem__("agent1.layer0.kernel", a["agent1.layer0.kernel"][:, :100]))
    elif case == "nan":
        def poison(a):
            a["agent0.layer2.kernel"] = a["agent0.layer2.kernel"].copy()
            a["agent0.layer2.kernel"][0, 0] = np.nan
        _rewrite(good, bad, poison)
    with pytest.raises(PolicyFileError, match=message):
        load_policy(bad)
    # and at the command line: one line, non-zero exit
    code = ("import sys\nfrom mjx_grasp.policy import load_policy, PolicyFileError\n"
            f"try:\n    load_policy({str(bad)!r})\nexcept PolicyFileError as e:\n"
            "    print(f'error: {e}', file=sys.stderr); sys.exit(2)\n")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert out.returncode == 2 and len(out.stderr.strip().splitlines()) == 1


def test_policy_writes_are_atomic(trained, tmp_path, monkeypatch):
    _, _, actor = trained
    target = tmp_path / "policy.npz"

    def broken_savez(f, **arrays):
        f.write(b"PK\x03\x04 half a file")
        raise OSError("disk full")

    monkeypatch.setattr(export.np, "savez", broken_savez)
    with pytest.raises(OSError, match="disk full"):
        export.write_policy(target, actor, to_dict(TrainConfig()), {})
    assert not target.exists() and list(tmp_path.iterdir()) == []


def test_export_command_line(trained, tmp_path, capsys):
    run, _, _ = trained
    assert eval_cli.main(["export", str(run), "--out", str(tmp_path / "p.npz"), "--onnx", str(tmp_path / "p.onnx")]) == 0
    assert (tmp_path / "p.npz").is_file() and (tmp_path / "p.onnx").is_file()
    assert eval_cli.main(["export", str(tmp_path / "missing"), "--out", str(tmp_path / "q.npz")]) == 2
    assert "no trained policy" in capsys.readouterr().err
    assert not (tmp_path / "q.npz").exists()
    bad = tmp_path / "bad"
    bad.mkdir()
    (bad / "best_policy.pkl").write_bytes(pickle.dumps({"nope": 1}))
    assert eval_cli.main(["export", str(bad), "--out", str(tmp_path / "r.npz")]) == 2
    assert "pickle" in capsys.readouterr().err and not (tmp_path / "r.npz").exists()
    # the ONNX target is checked before the .npz is written
    blocked = tmp_path / "file"
    blocked.write_text("a file where a folder should be")
    assert eval_cli.main(["export", str(run), "--out", str(tmp_path / "s.npz"), "--onnx", str(blocked / "p.onnx")]) == 2
    assert "not writable" in capsys.readouterr().err and not (tmp_path / "s.npz").exists()
    # ... and a folder made for --out goes again when the command then fails
    assert eval_cli.main(["export", str(run), "--out", str(tmp_path / "new" / "s.npz"), "--onnx",
                          str(blocked / "p.onnx")]) == 2
    assert "not writable" in capsys.readouterr().err and not (tmp_path / "new").exists()
    # an exported file is a policy source too, and export checks it in full
    assert eval_cli.main(["export", str(tmp_path / "p.npz"), "--out", str(tmp_path / "t.npz")]) == 0
    assert (tmp_path / "t.npz").read_bytes() == (tmp_path / "p.npz").read_bytes()


def test_export_writes_both_files_or_neither_and_replaces_only_when_told(trained, tmp_path, capsys, monkeypatch):
    run, _, _ = trained
    out, onnx = tmp_path / "p.npz", tmp_path / "p.onnx"
    out.write_bytes(b"a user's file")
    assert eval_cli.main(["export", str(run), "--out", str(out)]) == 2
    assert "exists; choose another --out or pass --overwrite" in capsys.readouterr().err
    assert out.read_bytes() == b"a user's file"

    def full_disk(source, path):
        raise OSError(28, "No space left on device", str(path))

    monkeypatch.setattr(export, "export_onnx", full_disk)
    assert eval_cli.main(["export", str(run), "--out", str(out), "--onnx", str(onnx), "--overwrite"]) == 2
    err = capsys.readouterr().err.strip()
    assert "No space left on device" in err and len(err.splitlines()) == 1
    assert out.read_bytes() == b"a user's file" and not onnx.exists()  # the .npz was not replaced either
    assert sorted(p.name for p in tmp_path.iterdir()) == ["p.npz"]  # no temporary file left
    monkeypatch.undo()
    assert eval_cli.main(["export", str(run), "--out", str(out), "--onnx", str(onnx), "--overwrite"]) == 0
    assert out.read_bytes() != b"a user's file" and onnx.is_file()


def test_export_and_flag_errors_never_import_jax(tmp_path):
    """The numpy-only paths stay numpy-only: exporting a policy and refusing a flag start in
    well under a second because they never import JAX, MuJoCo or trimesh."""
    root = pathlib.Path(__file__).resolve().parents[1]
    policy = root / "tests" / "fixtures" / "conveyor_policy.npz"
    code = f"""if True:
        import contextlib, io, sys
        sys.path.insert(0, {str(root)!r})
        import eval as eval_cli
        assert eval_cli.main(["export", {str(policy)!r}, "--out", {str(tmp_path / "p.npz")!r}]) == 0
        with contextlib.redirect_stderr(io.StringIO()), contextlib.suppress(SystemExit):
            eval_cli.main(["reach", {str(policy)!r}, "--episodes", "0"])
        print(sorted(m for m in ("jax", "mujoco", "trimesh", "matplotlib") if m in sys.modules))
    """
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stderr[-2000:]
    assert done.stdout.strip().splitlines()[-1] == "[]", done.stdout
    assert (tmp_path / "p.npz").is_file()
