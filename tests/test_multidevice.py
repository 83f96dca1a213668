"""Scale-out: data parallelism on 2 forced host devices (multi-host: test_multihost.py).

It runs in a fresh process: the device count is fixed when JAX starts."""

import os
import pathlib
import subprocess
import sys

import pytest

ROOT = pathlib.Path(__file__).resolve().parent.parent


def _env(**extra: str) -> dict:
    """This process's environment for the child, its XLA flags without a device count of their own."""
    flags = " ".join(f for f in os.environ.get("XLA_FLAGS", "").split() if "device_count" not in f)
    env = {**os.environ, "XLA_FLAGS": flags, "JAX_PLATFORMS": "cpu"}
    if "XLA_FLAGS" in extra:
        extra = {**extra, "XLA_FLAGS": f"{flags} {extra['XLA_FLAGS']}".strip()}
    return {**env, **extra}


@pytest.mark.long
def test_data_parallel_checks_on_two_host_devices():
    proc = subprocess.run([sys.executable, "-m", "pytest", "-q", "-n", "0", str(ROOT / "tests" / "_multidevice_checks.py")],
                          cwd=ROOT, env=_env(XLA_FLAGS="--xla_force_host_platform_device_count=2"),
                          capture_output=True, text=True, timeout=1500)
    assert proc.returncode == 0, proc.stdout[-4000:] + proc.stderr[-2000:]
    assert "3 passed" in proc.stdout, proc.stdout[-2000:]
