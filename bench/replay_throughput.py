"""add (batch 64), sample (256) and update_priorities (256) calls/s for our sum-tree buffer and
flashbax's prioritised buffer (optional bench dependency), both jitted with donated state, at
capacity 2e4 and 1e6, in one run. Medians of repeats; compile apart. Last line: JSON."""

from __future__ import annotations

import json
import statistics
import time

import jax
import jax.numpy as jnp

from mjx_grasp.replay import PrioritizedReplay

EXAMPLE = {"obs": jnp.zeros((2, 22)), "act": jnp.zeros((2, 6)), "rew": jnp.zeros(2), "next_obs": jnp.zeros((2, 22)),
           "done": jnp.zeros(2)}
ADD, SAMPLE, CALLS, REPEATS = 64, 256, 200, 5


def _rate(fn, state, *args):
    state = jax.block_until_ready(fn(state, *args))  # compile
    rates = []
    for _ in range(REPEATS):
        t0 = time.perf_counter()
        for _ in range(CALLS):
            state = fn(state, *args)
        jax.block_until_ready(state)
        rates.append(CALLS / (time.perf_counter() - t0))
    return statistics.median(rates), state


def _bench_ops(init, add, sample, update) -> dict:
    """Time add, sample and update of one buffer, each jitted with its state donated."""
    batch = jax.tree_util.tree_map(lambda x: jnp.ones((ADD, *x.shape)), EXAMPLE)
    state = init(EXAMPLE)
    add = jax.jit(add, donate_argnums=0)
    for _ in range(8):
        state = add(state, batch)
    add_rate, state = _rate(add, state, batch)
    sample_j = jax.jit(lambda s, k: (s, sample(s, k)), donate_argnums=0)
    sample_rate, state = _rate(lambda s, k: sample_j(s, k)[0], state, jax.random.PRNGKey(0))
    idx = jnp.arange(SAMPLE) * 3
    values = jnp.linspace(0.1, 2.0, SAMPLE)
    upd_rate, _ = _rate(jax.jit(update, donate_argnums=0), state, idx, values)
    return {"add_per_s": round(add_rate), "sample_per_s": round(sample_rate), "update_per_s": round(upd_rate)}


def bench_ours(capacity: int) -> dict:
    buf = PrioritizedReplay(capacity, alpha=0.4)
    return _bench_ops(buf.init, buf.add, lambda s, k: buf.sample(s, k, SAMPLE, 0.4), buf.update_priorities)


def bench_flashbax(capacity: int) -> dict | None:
    try:
        import flashbax as fbx
    except ImportError:
        return None
    buf = fbx.make_prioritised_flat_buffer(max_length=capacity, min_length=1, sample_batch_size=SAMPLE,
                                           add_batch_size=ADD, priority_exponent=0.4)
    return _bench_ops(buf.init, buf.add, buf.sample, buf.set_priorities)


def main() -> None:
    out, ratios = {}, []
    for cap in (20_000, 1_000_000):
        ours, theirs = bench_ours(cap), bench_flashbax(cap)
        out[str(cap)] = {"ours": ours, "flashbax": theirs}
        print(f"capacity {cap}: ours {ours}  flashbax {theirs}", flush=True)
        if theirs:
            ratios += [ours[k] / theirs[k] for k in ours]
    print(json.dumps({"capacity": out, "min_ratio_ours_over_flashbax": round(min(ratios), 3) if ratios else None}))


if __name__ == "__main__":
    main()
