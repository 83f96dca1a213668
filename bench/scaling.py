"""Data-parallel scaling: training-iteration throughput on 1 and 2 devices, in one run.

    python bench/scaling.py                     # forces 2 host devices on a CPU
    python bench/scaling.py --devices 1 2 4 8   # on a machine with that many accelerators

Each device count runs the cpu preset's iteration (32 envs x 8 steps, then 16 MATD3 updates at
batch 256, all totals split over the devices) and, separately, the env-only iteration (no
updates). Reported: env-steps/s, updates/s, compile seconds apart, medians of repeats. On a CPU
the devices share the same cores, so the gain is small; on accelerators each device brings its
own compute. The last line is JSON: {"devices": {"1": {...}, "2": {...}}, ...}.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import sys
import time


def main() -> None:
    from mjx_grasp import cli

    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--devices", type=cli.bounded_int(1, 4096, "a device count"), nargs="+", default=[1, 2])
    p.add_argument("--iters", type=cli.bounded_int(1, 100_000, "--iters"), default=20, help="timed iterations per repeat")
    p.add_argument("--repeats", type=cli.bounded_int(1, 100, "--repeats"), default=3)
    args = p.parse_args()
    if "jax" not in sys.modules and "--xla_force_host_platform_device_count" not in os.environ.get("XLA_FLAGS", ""):
        # CPU: split the host into as many devices as asked (accelerators ignore this flag)
        os.environ["XLA_FLAGS"] = (os.environ.get("XLA_FLAGS", "") +
                                   f" --xla_force_host_platform_device_count={max(args.devices)}").strip()
    sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), ".."))
    import jax
    import numpy as np

    from mjx_grasp.config import preset
    from mjx_grasp.distributed import to_host
    from mjx_grasp.trainer import Trainer

    base = dataclasses.replace(preset("cpu"), warmup_env_steps=0)
    out = {}
    for n in args.devices:
        if n > jax.device_count():
            print(f"skipping {n} devices: JAX sees {jax.device_count()}", file=sys.stderr)
            continue
        row = {}
        for label, cfg in (("train", dataclasses.replace(base, num_devices=n)),
                           ("env_only", dataclasses.replace(base, num_devices=n, updates_per_iter=0))):
            trainer = Trainer(cfg)
            ts = trainer.init()
            t0 = time.perf_counter()
            for _ in range(2):  # compile, and fill the replay past one minibatch
                ts, stats = trainer.iterate(ts)
            to_host(stats)
            compile_s = time.perf_counter() - t0
            rates = []
            for _ in range(args.repeats):
                t = time.perf_counter()
                for _ in range(args.iters):
                    ts, stats = trainer.iterate(ts)
                to_host(stats)
                rates.append(args.iters / (time.perf_counter() - t))
            it_s = float(np.median(rates))
            row[label] = {"iterations_per_s": round(it_s, 3), "env_steps_per_s": round(it_s * cfg.env_steps_per_iter, 1),
                          "updates_per_s": round(it_s * cfg.updates_per_iter, 1), "compile_s": round(compile_s, 1)}
            print(f"{n} device(s) {label:8s} {row[label]}", file=sys.stderr)
        out[str(n)] = row
    result = {"devices": out, "platform": jax.devices()[0].platform, "device_kind": jax.devices()[0].device_kind}
    if "1" in out:
        result["speedup_vs_1"] = {k: round(v["train"]["iterations_per_s"] / out["1"]["train"]["iterations_per_s"], 3)
                                  for k, v in out.items()}
    print(json.dumps(result))


if __name__ == "__main__":
    main()
