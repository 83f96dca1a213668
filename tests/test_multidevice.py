"""Scale-out: data parallelism on 2 forced host devices, and 2 processes under jax.distributed.

Both run in fresh processes: the device count and jax.distributed are fixed when JAX starts."""

import json
import os
import pathlib
import socket
import subprocess
import sys

import pytest

ROOT = pathlib.Path(__file__).resolve().parent.parent


def _env(**extra: str) -> dict:
    env = {k: v for k, v in os.environ.items() if k != "XLA_FLAGS"}
    return {**env, "JAX_PLATFORMS": "cpu", **extra}


@pytest.mark.long
def test_data_parallel_checks_on_two_host_devices():
    proc = subprocess.run([sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider", str(ROOT / "tests" / "_multidevice_checks.py")],
                          cwd=ROOT, env=_env(XLA_FLAGS="--xla_force_host_platform_device_count=2"),
                          capture_output=True, text=True, timeout=1500)
    assert proc.returncode == 0, proc.stdout[-4000:] + proc.stderr[-2000:]
    assert "3 passed" in proc.stdout, proc.stdout[-2000:]


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("localhost", 0))
        return s.getsockname()[1]


@pytest.mark.long
def test_two_processes_on_localhost_train_to_equal_parameters(tmp_path):
    port = _free_port()
    run = tmp_path / "run"
    cmd = [sys.executable, "train.py", "--preset", "smoke", "--total-env-steps", "2560", "--run-dir", str(run),
           "--no-progress", "--coordinator", f"localhost:{port}", "--num-processes", "2"]
    procs = [subprocess.Popen(cmd + ["--process-id", str(i)], cwd=ROOT, env=_env(), stdout=subprocess.PIPE,
                              stderr=subprocess.PIPE, text=True) for i in range(2)]
    outs = [p.communicate(timeout=1200) for p in procs]
    for p, (out, err) in zip(procs, outs):
        assert p.returncode == 0, err[-3000:]
    summaries = [json.loads(out.strip().splitlines()[-1]) for out, _ in outs]
    assert [s["process"] for s in summaries] == [0, 1]
    assert all(s["devices"] == 2 and s["updates"] > 0 for s in summaries)
    assert summaries[0]["params_sha256"] == summaries[1]["params_sha256"]
    # process 0 alone wrote the run directory, including a checkpoint both can resume
    assert (run / "checkpoints" / "checkpoint.pkl").is_file() and (run / "best_policy.npz").is_file()
