"""Env-steps/s of the MJX reaching env (full step: physics, collision, reward, obs, auto-reset)
per batch size, compile time apart (trace, lower and compile of the 64-step scan, nothing run),
and of the classic twin in a Python loop, in one run.
Last line: JSON. Usage: python bench/env_throughput.py [--batches 1 16 64 256 1024]"""

from __future__ import annotations

import argparse
import json
import statistics
import time

import jax
import numpy as np

from mjx_grasp.env import ReachEnv
from mjx_grasp.twin import ClassicReachEnv
from mjx_grasp.wrappers import AutoReset


def mjx_rate(env: AutoReset, batch: int, steps: int, repeats: int) -> tuple[float, float]:
    def run(state, key):
        def body(s, k):
            a = jax.random.uniform(k, (batch, 2, 6), minval=-1, maxval=1)
            return jax.vmap(env.step)(s, a), None
        return jax.lax.scan(body, state, jax.random.split(key, steps))[0]

    state = jax.jit(jax.vmap(env.reset))(jax.random.split(jax.random.PRNGKey(0), batch))
    t0 = time.perf_counter()  # compile = trace + lower + XLA compile, without running anything
    f = jax.jit(run).lower(state, jax.random.PRNGKey(1)).compile()
    compile_s = time.perf_counter() - t0
    state = jax.block_until_ready(f(state, jax.random.PRNGKey(1)))  # warm-up run, not timed
    rates = []
    for r in range(repeats):
        t0 = time.perf_counter()
        state = jax.block_until_ready(f(state, jax.random.PRNGKey(2 + r)))
        rates.append(batch * steps / (time.perf_counter() - t0))
    return statistics.median(rates), compile_s


def classic_rate(steps: int) -> float:
    twin = ClassicReachEnv()
    key = jax.random.PRNGKey(0)
    task = twin.sample_task(key)
    rng = np.random.default_rng(0)
    state = twin.reset_to_task(task, key)
    t0 = time.perf_counter()
    for _ in range(steps):
        state = twin.step(state, rng.uniform(-1, 1, (2, 6)))
        if state.terminated or state.truncated:
            state = twin.reset_to_task(task, key)
    return steps / (time.perf_counter() - t0)


def main() -> None:
    from mjx_grasp import cli

    p = argparse.ArgumentParser()
    p.add_argument("--batches", type=cli.bounded_int(1, 65536, "a batch"), nargs="+", default=[1, 16, 64, 256, 1024])
    p.add_argument("--steps", type=cli.bounded_int(1, 100_000, "--steps"), default=64)
    p.add_argument("--repeats", type=cli.bounded_int(1, 100, "--repeats"), default=3)
    args = p.parse_args()
    env = AutoReset(ReachEnv())
    by_batch = {}
    for b in args.batches:
        rate, comp = mjx_rate(env, b, args.steps, args.repeats)
        by_batch[str(b)] = {"env_steps_per_s": round(rate, 1), "compile_s": round(comp, 2)}
        print(f"batch {b:5d}: {rate:10.1f} env-steps/s (compile {comp:.1f} s)", flush=True)
    best = max(by_batch, key=lambda k: by_batch[k]["env_steps_per_s"])
    classic = classic_rate(5000)
    print(f"classic twin: {classic:.1f} env-steps/s")
    print(json.dumps({"mjx_best": {"batch": int(best), **by_batch[best]},
                      "classic_env_steps_per_s": round(classic, 1), "by_batch": by_batch}))


if __name__ == "__main__":
    main()
