"""Scale-out across processes: 2 processes on localhost under jax.distributed (CPU collectives
through gloo), each with one device, train one model."""

import json
import os
import pathlib
import socket
import subprocess
import sys

import pytest

ROOT = pathlib.Path(__file__).resolve().parent.parent


def _env() -> dict:
    """This process's environment for the children: one CPU device each (no forced device count)."""
    flags = " ".join(f for f in os.environ.get("XLA_FLAGS", "").split() if "device_count" not in f)
    return {**os.environ, "XLA_FLAGS": flags, "JAX_PLATFORMS": "cpu"}


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("localhost", 0))
        return s.getsockname()[1]


def _two_processes(args: list[str]) -> list[dict]:
    """Run train.py as processes 0 and 1 of one jax.distributed job; their summary lines."""
    port = _free_port()
    cmd = [sys.executable, "train.py", *args, "--no-progress", "--json", "--coordinator", f"localhost:{port}",
           "--num-processes", "2"]
    procs = [subprocess.Popen(cmd + ["--process-id", str(i)], cwd=ROOT, env=_env(), stdout=subprocess.PIPE,
                              stderr=subprocess.PIPE, text=True) for i in range(2)]
    outs = [p.communicate(timeout=1200) for p in procs]
    for p, (_, err) in zip(procs, outs):
        assert p.returncode == 0, err[-3000:]
    return [json.loads(out.strip().splitlines()[-1]) for out, _ in outs]


@pytest.mark.long
def test_two_processes_on_localhost_train_to_equal_parameters(tmp_path):
    run = tmp_path / "run"
    summaries = _two_processes(["--preset", "smoke", "--total-env-steps", "2560", "--run-dir", str(run)])
    assert [s["process"] for s in summaries] == [0, 1]
    assert all(s["devices"] == 2 and s["updates"] > 0 for s in summaries)
    assert summaries[0]["params_sha256"] == summaries[1]["params_sha256"]
    # process 0 alone wrote the run directory
    assert (run / "checkpoints" / "checkpoint.msgpack").is_file() and (run / "best_policy.npz").is_file()
    # the 2-process checkpoint loads back into 2 processes: every host gets the same parameters
    resumed = _two_processes(["--resume", str(run)])
    assert [s["params_sha256"] for s in resumed] == [summaries[0]["params_sha256"]] * 2
    assert [s["env_steps"] for s in resumed] == [summaries[0]["env_steps"]] * 2
