"""Microseconds per call of the exported policy: numpy runtime for one observation per arm and
for a batch of 256, and onnxruntime for one observation. Medians of repeats. Last line: JSON.
Usage: python bench/policy_latency.py [POLICY.npz] (default: random weights of the full size)."""

from __future__ import annotations

import json
import pathlib
import statistics
import sys
import tempfile
import time

import numpy as np


def _per_call_us(fn, calls: int = 2000, repeats: int = 7) -> float:
    fn()
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        for _ in range(calls):
            fn()
        times.append((time.perf_counter() - t0) / calls * 1e6)
    return statistics.median(times)


def _random_policy(tmp: pathlib.Path) -> tuple[pathlib.Path, pathlib.Path]:
    import jax

    from mjx_grasp import export
    from mjx_grasp.agents import MultiAgentTD3
    from mjx_grasp.config import TrainConfig, to_dict

    cfg = TrainConfig()
    npz = export.write_policy(tmp / "policy.npz", MultiAgentTD3(cfg.agent).init(jax.random.PRNGKey(0)).actor,
                              to_dict(cfg), {})
    return npz, export.export_onnx(npz, tmp / "policy.onnx")


def main() -> None:
    from mjx_grasp.policy import load_policy

    with tempfile.TemporaryDirectory() as d:
        tmp = pathlib.Path(d)
        if len(sys.argv) > 1:
            from mjx_grasp import export

            npz = pathlib.Path(sys.argv[1])
            onnx_path = None
        else:
            npz, onnx_path = _random_policy(tmp)
        policy = load_policy(npz)
        o1, o2 = np.zeros(22, np.float32), np.zeros(22, np.float32)
        b1, b2 = np.zeros((256, 22), np.float32), np.zeros((256, 22), np.float32)
        single = _per_call_us(lambda: policy(o1, o2))
        batch = _per_call_us(lambda: policy(b1, b2), calls=200)
        onnx_us = None
        try:
            import onnxruntime as ort

            if onnx_path is None:
                onnx_path = export.export_onnx(npz, tmp / "policy.onnx")
            if onnx_path is not None:
                opts = ort.SessionOptions()
                opts.intra_op_num_threads = 1
                sess = ort.InferenceSession(str(onnx_path), opts, providers=["CPUExecutionProvider"])
                feed = {"obs_arm1": o1[None], "obs_arm2": o2[None]}
                onnx_us = _per_call_us(lambda: sess.run(None, feed))
        except ImportError:
            print("onnxruntime not installed (pip install -e '.[test]'): no ONNX timing", file=sys.stderr)
    print(f"numpy single: {single:.1f} us, numpy batch 256: {batch:.1f} us, onnx single: {onnx_us}")
    print(json.dumps({"numpy_single_us": round(single, 2), "numpy_batch256_us": round(batch, 2),
                      "onnx_single_us": None if onnx_us is None else round(onnx_us, 2)}))


if __name__ == "__main__":
    main()
