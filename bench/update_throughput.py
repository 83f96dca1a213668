"""Jitted MATD3 updates/s at batch 256 (both agents, full-size networks) beside a plain PyTorch
eager implementation of the same networks and update (optional: torch 2.13.0 CPU), and the
shape-aware matmul ceiling: the time of just the update's matrix products, jitted. One run,
medians of repeats, compile apart. Last line: JSON."""

from __future__ import annotations

import json
import statistics
import time

import jax
import jax.numpy as jnp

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


def torch_rate(cfg: AgentConfig) -> float | None:
    try:
        import torch
    except ImportError:
        return None
    torch.set_num_threads(2)

    def mlp(sizes, tanh):
        layers = []
        for i, (a, b) in enumerate(zip(sizes[:-1], sizes[1:])):
            layers.append(torch.nn.Linear(a, b))
            if i < len(sizes) - 2:
                layers.append(torch.nn.ReLU())
        if tanh:
            layers.append(torch.nn.Tanh())
        return torch.nn.Sequential(*layers)

    actors = [mlp([OBS_SIZE, *cfg.actor_hidden, ACT_SIZE], True) for _ in range(N_AGENTS)]
    critics = [[mlp([N_AGENTS * (OBS_SIZE + ACT_SIZE), *cfg.critic_hidden, 1], False) for _ in range(2)] for _ in range(N_AGENTS)]
    import copy

    t_actors, t_critics = copy.deepcopy(actors), copy.deepcopy(critics)
    a_opt = [torch.optim.Adam(a.parameters(), lr=cfg.actor_lr) for a in actors]
    c_opt = [torch.optim.Adam([p for c in cs for p in c.parameters()], lr=cfg.critic_lr) for cs in critics]
    obs, nobs = torch.randn(B, N_AGENTS, OBS_SIZE), torch.randn(B, N_AGENTS, OBS_SIZE)
    act, rew = torch.rand(B, N_AGENTS, ACT_SIZE) * 2 - 1, torch.randn(B, N_AGENTS)

    def update(step):
        with torch.no_grad():
            na = torch.stack([t_actors[j](nobs[:, j]) for j in range(N_AGENTS)], 1)
            na = (na + (0.2 * torch.randn_like(na)).clamp(-0.5, 0.5)).clamp(-1, 1)
            x_next = torch.cat([nobs.reshape(B, -1), na.reshape(B, -1)], -1)
        x = torch.cat([obs.reshape(B, -1), act.reshape(B, -1)], -1)
        for j in range(N_AGENTS):
            with torch.no_grad():
                y = rew[:, j] + cfg.gamma * torch.min(t_critics[j][0](x_next), t_critics[j][1](x_next))[:, 0]
            loss = sum(((c(x)[:, 0] - y) ** 2).mean() for c in critics[j])
            c_opt[j].zero_grad()
            loss.backward()
            c_opt[j].step()
        if step % 2 == 0:
            for j in range(N_AGENTS):
                a = act.clone()
                a[:, j] = actors[j](obs[:, j])
                q = critics[j][0](torch.cat([obs.reshape(B, -1), a.reshape(B, -1)], -1))
                loss = -q.mean()
                a_opt[j].zero_grad()
                loss.backward()
                a_opt[j].step()
            with torch.no_grad():
                for net, tgt in [(actors[j], t_actors[j]) for j in range(N_AGENTS)] + [
                        (critics[j][k], t_critics[j][k]) for j in range(N_AGENTS) for k in range(2)]:
                    for p, tp in zip(net.parameters(), tgt.parameters()):
                        tp.mul_(1 - cfg.tau).add_(cfg.tau * p)

    for s in range(5):
        update(s)
    rates = []
    for _ in range(REPEATS):
        t0 = time.perf_counter()
        for s in range(CALLS):
            update(s)
        rates.append(CALLS / (time.perf_counter() - t0))
    return statistics.median(rates)


def main() -> None:
    cfg = AgentConfig()
    jx, compile_s = jax_rate(cfg)
    print(f"jax: {jx:.1f} updates/s (compile {compile_s:.1f} s)", flush=True)
    ceil = ceiling_rate(cfg)
    print(f"matmul ceiling: {ceil:.1f} updates/s", flush=True)
    th = torch_rate(cfg)
    print(f"torch eager: {th}", flush=True)
    print(json.dumps({"jax_updates_per_s": round(jx, 1), "torch_updates_per_s": None if th is None else round(th, 1),
                      "ceiling_updates_per_s": round(ceil, 1), "jax_compile_s": round(compile_s, 1),
                      "jax_over_torch": None if th is None else round(jx / th, 2)}))


if __name__ == "__main__":
    main()
