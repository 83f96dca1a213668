"""MATD3 / MADDPG targets, delays, soft updates and importance weights (SPEC 4)."""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from mjx_grasp.agents import MultiAgentTD3, Transition
from mjx_grasp.config import AgentConfig

SMALL = AgentConfig(actor_hidden=(16,), critic_hidden=(16,), batch_size=8)


def _batch(key, b=8, terminal=None):
    k = jax.random.split(key, 4)
    return Transition(obs=jax.random.normal(k[0], (b, 2, 22)), action=jax.random.uniform(k[1], (b, 2, 6), minval=-1, maxval=1),
                      reward=jax.random.normal(k[2], (b, 2)), next_obs=jax.random.normal(k[3], (b, 2, 22)),
                      terminal=jnp.zeros((b, 2), bool) if terminal is None else terminal,
                      truncated=jnp.zeros(b, bool), active=jnp.ones((b, 2), bool))


def _mlp(params, x, out_tanh):
    """Independent numpy forward pass of a flax Dense stack (ReLU hidden)."""
    layers = sorted(params["params"], key=lambda n: int(n.split("_")[1]))
    for i, name in enumerate(layers):
        x = x @ np.asarray(params["params"][name]["kernel"]) + np.asarray(params["params"][name]["bias"])
        if i < len(layers) - 1:
            x = np.maximum(x, 0)
    return np.tanh(x) if out_tanh else x


def _take(tree, *idx):
    return jax.tree_util.tree_map(lambda p: p[idx], tree)


@pytest.mark.parametrize("algo", ["matd3", "maddpg"])
def test_td_target_against_hand_computation(algo):
    ag = MultiAgentTD3(dataclasses.replace(SMALL, algo=algo, policy_noise=0.0))
    st = ag.init(jax.random.PRNGKey(0))
    term = jnp.array([[True, False]] + [[False, False]] * 7)
    b = _batch(jax.random.PRNGKey(1), terminal=term)
    y = np.asarray(ag.td_target(st, b, jax.random.PRNGKey(2)))
    nobs = np.asarray(b.next_obs)
    a_next = np.stack([_mlp(_take(st.target_actor, j), nobs[:, j], True) for j in range(2)], 1)
    s_a = np.concatenate([nobs.reshape(8, -1), a_next.reshape(8, -1)], -1)
    for j in range(2):
        qs = [_mlp(_take(st.target_critic, j, k), s_a, False)[:, 0] for k in range(ag.twins)]
        ref = np.asarray(b.reward)[:, j] + 0.99 * (1 - np.asarray(term)[:, j]) * np.min(qs, axis=0)
        np.testing.assert_allclose(y[j], ref, rtol=1e-5, atol=1e-5)
    assert ag.twins == (2 if algo == "matd3" else 1)


def test_target_policy_smoothing_is_clipped():
    ag = MultiAgentTD3(dataclasses.replace(SMALL, policy_noise=100.0, noise_clip=0.5))
    st = ag.init(jax.random.PRNGKey(0))
    b = _batch(jax.random.PRNGKey(1))
    # huge noise clipped to +-0.5: the target equals one of the targets with actions within 0.5
    y = ag.td_target(st, b, jax.random.PRNGKey(3))
    assert np.isfinite(np.asarray(y)).all()
    a0 = ag.act(st.target_actor, b.next_obs)
    noise = jnp.clip(100.0 * jax.random.normal(jax.random.PRNGKey(3), a0.shape), -0.5, 0.5)
    a = jnp.clip(a0 + noise, -1, 1)
    q = jnp.min(ag.q_values(st.target_critic, b.next_obs, a), axis=1)
    np.testing.assert_allclose(np.asarray(y), np.asarray(b.reward.T + 0.99 * q), rtol=1e-5, atol=1e-5)


def test_actor_and_targets_update_exactly_every_second_step():
    ag = MultiAgentTD3(SMALL)
    st = ag.init(jax.random.PRNGKey(0))
    b = _batch(jax.random.PRNGKey(1))
    upd = jax.jit(ag.update)
    changed = []
    for k in range(6):
        before = st.actor
        st, _, _ = upd(st, b, jnp.ones(8), jax.random.PRNGKey(k))
        diff = jax.tree_util.tree_reduce(lambda a, x: a + float(jnp.abs(x).sum()),
                                         jax.tree_util.tree_map(lambda a, c: a - c, st.actor, before), 0.0)
        changed.append(diff > 0)
    assert changed == [False, True, False, True, False, True]
    # MADDPG: no delay
    ag2 = MultiAgentTD3(dataclasses.replace(SMALL, algo="maddpg"))
    st2 = ag2.init(jax.random.PRNGKey(0))
    before = st2.actor
    st2, _, _ = jax.jit(ag2.update)(st2, b, jnp.ones(8), jax.random.PRNGKey(0))
    kernel = lambda actor: np.asarray(actor["params"]["Dense_0"]["kernel"])
    assert not np.allclose(kernel(st2.actor), kernel(before))


def test_soft_update_formula():
    tau = 0.25
    ag = MultiAgentTD3(dataclasses.replace(SMALL, tau=tau, policy_delay=1))
    st = ag.init(jax.random.PRNGKey(0))
    st = st.replace(target_actor=jax.tree_util.tree_map(lambda x: x * 0 + 1.0, st.target_actor))
    old_target = st.target_actor
    st2, _, _ = ag.update(st, _batch(jax.random.PRNGKey(1)), jnp.ones(8), jax.random.PRNGKey(2))
    ref = jax.tree_util.tree_map(lambda t, s: (1 - tau) * t + tau * s, old_target, st2.actor)
    for a, r in zip(jax.tree_util.tree_leaves(st2.target_actor), jax.tree_util.tree_leaves(ref)):
        np.testing.assert_allclose(np.asarray(a), np.asarray(r), rtol=1e-6)


def test_importance_weights_reach_the_critic_loss():
    ag = MultiAgentTD3(SMALL)
    st = ag.init(jax.random.PRNGKey(0))
    b = _batch(jax.random.PRNGKey(1))
    w = jnp.ones(8)
    _, _, l1 = ag.update(st, b, w, jax.random.PRNGKey(2))
    _, _, l2 = ag.update(st, b, w.at[0].set(0.0), jax.random.PRNGKey(2))
    _, _, l3 = ag.update(st, b, 2 * w, jax.random.PRNGKey(2))
    assert float(l1["critic_loss"]) != float(l2["critic_loss"])
    np.testing.assert_allclose(float(l3["critic_loss"]), 2 * float(l1["critic_loss"]), rtol=1e-5)


def test_td_errors_feed_priorities_from_both_critics_and_agents():
    ag = MultiAgentTD3(dataclasses.replace(SMALL, policy_noise=0.0))
    st = ag.init(jax.random.PRNGKey(0))
    b = _batch(jax.random.PRNGKey(1))
    _, td, _ = ag.update(st, b, jnp.ones(8), jax.random.PRNGKey(2))
    y = ag.td_target(st, b, jax.random.PRNGKey(2))
    q = ag.q_values(st.critic, b.obs, b.action)
    sigma = jnp.mean(jnp.abs(q - y[:, None]), axis=1)  # (|d1| + |d2|) / 2 per agent
    np.testing.assert_allclose(np.asarray(td), np.asarray(sigma.mean(0)), rtol=1e-5)
