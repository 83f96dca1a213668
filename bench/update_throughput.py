"""Jitted MATD3 updates/s at batch 256 (both agents, full-size networks) beside a plain PyTorch
eager implementation of the same networks and update (``torch_matd3.py``; optional: torch 2.13.0 CPU), and the
shape-aware matmul ceiling: the time of just the update's matrix products, jitted; and the
account of the rest (``account_ms``: matmuls, the optimizer and target updates alone, and what
is left). One run, medians of repeats, compile apart. Last line: JSON."""

from __future__ import annotations

import json
import statistics
import time

import jax
import jax.numpy as jnp
import optax

from mjx_grasp.agents import MultiAgentTD3, Transition
from mjx_grasp.config import AgentConfig
from mjx_grasp.observation import ACT_SIZE, N_AGENTS, OBS_SIZE

B, CALLS, REPEATS = 256, 50, 5


def _batch(key):
    k = jax.random.split(key, 4)
    n, o, a = N_AGENTS, OBS_SIZE, ACT_SIZE
    return Transition(obs=jax.random.normal(k[0], (B, n, o)), action=jax.random.uniform(k[1], (B, n, a), minval=-1, maxval=1),
                      reward=jax.random.normal(k[2], (B, n)), next_obs=jax.random.normal(k[3], (B, n, o)),
                      terminal=jnp.zeros((B, n), bool), truncated=jnp.zeros(B, bool), active=jnp.ones((B, n), bool))


def jax_rate(cfg: AgentConfig) -> tuple[float, float]:
    ag = MultiAgentTD3(cfg)
    batch, w = _batch(jax.random.PRNGKey(1)), jnp.ones(B)

    def many(st, key):
        return jax.lax.scan(lambda s, k: (ag.update(s, batch, w, k)[0], None), st, jax.random.split(key, CALLS))[0]

    f = jax.jit(many, donate_argnums=0)
    st = ag.init(jax.random.PRNGKey(0))
    t0 = time.perf_counter()
    st = jax.block_until_ready(f(st, jax.random.PRNGKey(2)))
    compile_s = time.perf_counter() - t0
    rates = []
    for r in range(REPEATS):
        t0 = time.perf_counter()
        st = jax.block_until_ready(f(st, jax.random.PRNGKey(3 + r)))
        rates.append(CALLS / (time.perf_counter() - t0))
    return statistics.median(rates), compile_s


def matmul_shapes(cfg: AgentConfig) -> list[tuple[int, int, int]]:
    """(m, k, n) of every product in one MATD3 update (forward x1, backward x2 per trained layer)."""
    actor = list(zip((OBS_SIZE, *cfg.actor_hidden), (*cfg.actor_hidden, ACT_SIZE)))
    critic = list(zip((N_AGENTS * (OBS_SIZE + ACT_SIZE), *cfg.critic_hidden), (*cfg.critic_hidden, 1)))
    fwd = lambda layers: [(B, k, n) for k, n in layers]
    train = lambda layers: fwd(layers) + [(B, n, k) for k, n in layers] + [(k, B, n) for k, n in layers]
    shapes = 2 * fwd(actor) + 4 * fwd(critic)  # targets: both target actors, 2 x 2 target critics
    shapes += 4 * train(critic)  # critic step
    shapes += (2 * train(actor) + 2 * train(critic))[:: 2]  # actor step every other update (half, amortised)
    return shapes


def ceiling_rate(cfg: AgentConfig) -> float:
    shapes = matmul_shapes(cfg)
    mats = [(jnp.ones((m, k)) * 0.01, jnp.ones((k, n)) * 0.01) for m, k, n in shapes]

    def products(ms, acc):
        # acc * 0 ties every product to the loop carry (no hoisting out of the loop) and max
        # keeps XLA from rewriting sum(a @ b) as a product of sums
        return acc + sum(jnp.max((a + acc * 0.0) @ b) for a, b in ms)

    f = jax.jit(lambda ms: jax.lax.fori_loop(0, CALLS, lambda i, acc: products(ms, acc), 0.0))
    jax.block_until_ready(f(mats))
    rates = []
    for _ in range(REPEATS):
        t0 = time.perf_counter()
        jax.block_until_ready(f(mats))
        rates.append(CALLS / (time.perf_counter() - t0))
    return statistics.median(rates)


def optimizer_rate(cfg: AgentConfig) -> float:
    """The update's parameter work alone, in updates/s: Adam on both agents' critics every
    update, and every ``policy_delay`` updates Adam on the actors and the soft target update,
    on the real parameter shapes (gradients stand in as a scaled copy of the parameters)."""
    ag = MultiAgentTD3(cfg)
    st = ag.init(jax.random.PRNGKey(0))
    scale = lambda tree: jax.tree_util.tree_map(lambda x: 1e-3 * x, tree)

    def one(s, i):
        upd, c_opt = ag.critic_tx.update(scale(s.critic), s.critic_opt, s.critic)
        s = s.replace(critic=optax.apply_updates(s.critic, upd), critic_opt=c_opt)

        def actor_and_targets(s):
            upd, a_opt = ag.actor_tx.update(scale(s.actor), s.actor_opt, s.actor)
            actor = optax.apply_updates(s.actor, upd)
            soft = lambda t, x: (1.0 - cfg.tau) * t + cfg.tau * x
            return s.replace(actor=actor, actor_opt=a_opt,
                             target_actor=jax.tree_util.tree_map(soft, s.target_actor, actor),
                             target_critic=jax.tree_util.tree_map(soft, s.target_critic, s.critic))

        return jax.lax.cond(i % cfg.policy_delay == 0, actor_and_targets, lambda s: s, s), None

    f = jax.jit(lambda s: jax.lax.scan(one, s, jnp.arange(CALLS))[0], donate_argnums=0)
    st = jax.block_until_ready(f(st))
    rates = []
    for _ in range(REPEATS):
        t0 = time.perf_counter()
        st = jax.block_until_ready(f(st))
        rates.append(CALLS / (time.perf_counter() - t0))
    return statistics.median(rates)


def torch_rate(cfg: AgentConfig) -> float | None:
    try:
        import torch
        from torch_matd3 import TorchMATD3  # bench/torch_matd3.py, beside this script
    except ImportError:
        return None
    torch.set_num_threads(2)
    agent = TorchMATD3(cfg)
    obs, nobs = torch.randn(B, N_AGENTS, OBS_SIZE), torch.randn(B, N_AGENTS, OBS_SIZE)
    act, rew, done = torch.rand(B, N_AGENTS, ACT_SIZE) * 2 - 1, torch.randn(B, N_AGENTS), torch.zeros(B, N_AGENTS)
    for _ in range(5):
        agent.update(obs, act, rew, nobs, done)
    rates = []
    for _ in range(REPEATS):
        t0 = time.perf_counter()
        for _ in range(CALLS):
            agent.update(obs, act, rew, nobs, done)
        rates.append(CALLS / (time.perf_counter() - t0))
    return statistics.median(rates)


def main() -> None:
    cfg = AgentConfig()
    jx, compile_s = jax_rate(cfg)
    print(f"jax: {jx:.1f} updates/s (compile {compile_s:.1f} s)", flush=True)
    ceil = ceiling_rate(cfg)
    print(f"matmul ceiling: {ceil:.1f} updates/s", flush=True)
    opt = optimizer_rate(cfg)
    print(f"optimizer and targets alone: {opt:.1f} updates/s", flush=True)
    th = torch_rate(cfg)
    print(f"torch eager: {th}", flush=True)
    print(json.dumps({"jax_updates_per_s": round(jx, 1), "torch_updates_per_s": None if th is None else round(th, 1),
                      "ceiling_updates_per_s": round(ceil, 1), "jax_compile_s": round(compile_s, 1),
                      "fraction_of_ceiling": round(jx / ceil, 3),
                      # where one update's milliseconds go: its matrix products, the parameter
                      # work (Adam, soft targets), and the rest (activations, losses, the
                      # concatenations, random numbers, the loop)
                      "account_ms": {"update": round(1e3 / jx, 3), "matmuls": round(1e3 / ceil, 3),
                                     "optimizer_and_targets": round(1e3 / opt, 3),
                                     "rest": round(1e3 / jx - 1e3 / ceil - 1e3 / opt, 3)},
                      "jax_over_torch": None if th is None else round(jx / th, 2)}))


if __name__ == "__main__":
    main()
