"""Sum-tree prioritized replay and uniform replay (SPEC 4)."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy import stats

from mjx_grasp.replay import PrioritizedReplay, UniformReplay, beta_schedule


def _example():
    return {"obs": jnp.zeros((2, 3)), "r": jnp.zeros(())}


def _items(start, n):
    v = jnp.arange(start, start + n, dtype=jnp.float32)
    return {"obs": jnp.broadcast_to(v[:, None, None], (n, 2, 3)), "r": v}


@pytest.fixture(scope="module", params=[(8, "scan"), (3, "scan"), (8, "vector"), (3, "vector")],
                ids=lambda p: f"k{p[0]}-{p[1]}")
def per(request):
    # capacity not a power of the branching; branching 3 makes a 5-level tree of 100 items;
    # both ways of writing the tree (sequential on CPU, level-vectorised on accelerators)
    branching, method = request.param
    return PrioritizedReplay(capacity=100, alpha=0.5, eps=1e-6, branching=branching, method=method)


def _check_tree(buf, state):
    """Every node equals the sum of its children; the root equals the sum of the priorities."""
    tree = np.asarray(state.tree, np.float64)
    for level in range(buf.depth):
        nodes = tree[buf.offsets[level]:buf.offsets[level + 1]]
        children = tree[buf.offsets[level + 1]:buf.offsets[level + 1] + len(nodes) * buf.k].reshape(-1, buf.k)
        np.testing.assert_allclose(nodes, children.sum(1), rtol=1e-6, atol=0)
    assert np.isclose(tree[0], np.asarray(buf.priorities(state), np.float64).sum(), rtol=1e-5)


def test_partial_fill_never_samples_empty_slots(per):
    s = per.add(per.init(_example()), _items(0, 7))
    assert int(s.size) == 7
    _, idx, w = jax.jit(per.sample, static_argnums=2)(s, jax.random.PRNGKey(0), 4096, 0.4)
    assert set(np.asarray(idx).tolist()) <= set(range(7))
    assert len(set(np.asarray(idx).tolist())) == 7  # all equal priority: all drawn
    np.testing.assert_allclose(np.asarray(w), 1.0)


def test_wrap_around_overwrites_oldest(per):
    s = per.init(_example())
    add = jax.jit(per.add)
    for start in range(0, 130, 10):
        s = add(s, _items(start, 10))
    assert int(s.size) == 100 and int(s.insert) == 30
    r = np.asarray(per.items(s)["r"])
    np.testing.assert_array_equal(r[:30], np.arange(100, 130))
    np.testing.assert_array_equal(r[30:], np.arange(30, 100))
    _check_tree(per, s)


def test_sampling_frequencies_match_priorities_chi_square(per):
    s = per.add(per.init(_example()), _items(0, 100))
    td = jnp.asarray(np.random.default_rng(0).pareto(1.0, 100) * 3.0)  # skewed
    s = jax.jit(per.update_priorities)(s, jnp.arange(100), td)
    p = (np.abs(np.asarray(td)) + per.eps) ** per.alpha
    expected = p / p.sum()
    sample = jax.jit(per.sample, static_argnums=2)
    counts = np.zeros(100)
    for k in range(40):
        _, idx, _ = sample(s, jax.random.PRNGKey(k), 1000, 0.4)
        counts += np.bincount(np.asarray(idx), minlength=100)
    f_exp = expected / expected.sum() * counts.sum()
    chi2, pval = stats.chisquare(counts, f_exp * (counts.sum() / f_exp.sum()))
    assert pval > 0.001, (chi2, pval)


def test_importance_weights_match_the_formula(per):
    s = per.add(per.init(_example()), _items(0, 50))
    td = jnp.linspace(0.0, 5.0, 50)
    s = per.update_priorities(s, jnp.arange(50), td)
    beta = 0.7
    _, idx, w = per.sample(s, jax.random.PRNGKey(3), 256, beta)
    p = (np.abs(np.asarray(td)) + per.eps) ** per.alpha
    prob = p[np.asarray(idx)] / p.sum()
    ref = (50 * prob) ** -beta
    np.testing.assert_allclose(np.asarray(w), ref / ref.max(), rtol=1e-5)


def test_duplicate_indices_last_value_wins(per):
    s = per.add(per.init(_example()), _items(0, 10))
    s = per.update_priorities(s, jnp.array([3, 5, 3, 3, 5]), jnp.array([1.0, 2.0, 9.0, 4.0, 0.5]))
    pr = np.asarray(per.priorities(s))
    np.testing.assert_allclose(pr[3], (4.0 + per.eps) ** per.alpha, rtol=1e-6)
    np.testing.assert_allclose(pr[5], (0.5 + per.eps) ** per.alpha, rtol=1e-6)
    _check_tree(per, s)
    assert float(s.max_priority) == pytest.approx((9.0 + per.eps) ** per.alpha, rel=1e-6)


def test_new_items_get_the_running_maximum_priority(per):
    s = per.add(per.init(_example()), _items(0, 5))
    s = per.update_priorities(s, jnp.arange(5), jnp.array([0.1, 7.0, 0.2, 0.3, 0.4]))
    s = per.add(s, _items(5, 3))
    pr = np.asarray(per.priorities(s))
    np.testing.assert_allclose(pr[5:8], (7.0 + per.eps) ** per.alpha, rtol=1e-6)


def test_zero_priority_items_are_never_drawn():
    # a few huge priorities beside exact zeros: rounding of the sampled mass must not land on a zero
    buf = PrioritizedReplay(capacity=1000, alpha=1.0, eps=1e-6)
    s = buf.add(buf.init(_example()), _items(0, 1000))
    zero = jnp.arange(1000)
    tree = buf._set_leaves(s.tree, zero, jnp.zeros(1000))
    live = jnp.array([3, 500, 990, 996, 998])
    s = s.replace(tree=buf._set_leaves(tree, live, jnp.array([1e-3, 1e6, 3e7, 1.0, 7e5])))
    for k in range(20):
        _, idx, _ = buf.sample(s, jax.random.PRNGKey(k), 512, 1.0)
        assert set(np.asarray(idx).tolist()) <= set(np.asarray(live).tolist())
    # the last leaf is zero and u is pushed to the very top of the mass: still a live leaf
    _, idx, _ = buf.sample(s, jax.random.PRNGKey(0), 1, 1.0)
    assert int(idx[0]) in np.asarray(live).tolist()


def test_results_identical_under_jit(per):
    s = per.add(per.init(_example()), _items(0, 60))
    td = jnp.asarray(np.random.default_rng(1).normal(size=32))
    idx = jnp.asarray(np.random.default_rng(2).integers(0, 60, 32))
    a = per.update_priorities(s, idx, td)
    b = jax.jit(per.update_priorities)(s, idx, td)
    np.testing.assert_array_equal(np.asarray(a.tree), np.asarray(b.tree))
    (bx, ix, wx) = per.sample(a, jax.random.PRNGKey(0), 64, 0.5)
    (by, iy, wy) = jax.jit(per.sample, static_argnums=2)(a, jax.random.PRNGKey(0), 64, 0.5)
    np.testing.assert_array_equal(np.asarray(ix), np.asarray(iy))  # the same items, bit for bit
    for u, v in zip(jax.tree_util.tree_leaves(bx), jax.tree_util.tree_leaves(by)):
        np.testing.assert_array_equal(np.asarray(u), np.asarray(v))
    # XLA fuses the power differently when the whole sample is one program; a float32 pow is
    # accurate to a few ulps (1.2e-7 each), so two evaluations agree within 1e-6 (8 ulps)
    np.testing.assert_allclose(np.asarray(wx), np.asarray(wy), rtol=1e-6, atol=0)


def test_uniform_buffer_has_the_same_api_and_unit_weights():
    buf = UniformReplay(capacity=10)
    s = buf.add(buf.init(_example()), _items(0, 4))
    batch, idx, w = buf.sample(s, jax.random.PRNGKey(0), 256, 0.4)
    assert set(np.asarray(idx).tolist()) == {0, 1, 2, 3}
    np.testing.assert_array_equal(np.asarray(w), 1.0)
    np.testing.assert_array_equal(np.asarray(batch["r"]), np.asarray(idx, np.float32))
    assert buf.update_priorities(s, idx, jnp.ones(256)) is s


def test_beta_schedule():
    assert float(beta_schedule(0, 0.4, 1.0, 1e5)) == pytest.approx(0.4)
    assert float(beta_schedule(5e4, 0.4, 1.0, 1e5)) == pytest.approx(0.7)
    assert float(beta_schedule(1e6, 0.4, 1.0, 1e5)) == pytest.approx(1.0)


def test_state_round_trips_through_numpy(per, tmp_path):
    s = per.add(per.init(_example()), _items(0, 30))
    leaves, treedef = jax.tree_util.tree_flatten(s)
    np.savez(tmp_path / "buf.npz", *[np.asarray(x) for x in leaves])
    with np.load(tmp_path / "buf.npz") as f:
        back = jax.tree_util.tree_unflatten(treedef, [jnp.asarray(f[f"arr_{i}"]) for i in range(len(leaves))])
    for a, b in zip(jax.tree_util.tree_leaves(s), jax.tree_util.tree_leaves(back)):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))


@pytest.mark.parametrize("branching", [8, 3])
def test_scan_and_vector_writes_build_the_same_tree_bit_for_bit(branching):
    bufs = [PrioritizedReplay(capacity=100, alpha=0.6, branching=branching, method=m) for m in ("scan", "vector")]
    rng = np.random.default_rng(7)
    history = [(rng.integers(0, 100, 48), rng.pareto(1.0, 48)) for _ in range(6)]  # many repeats
    trees = []
    for buf in bufs:
        s, add, upd = buf.init(_example()), jax.jit(buf.add), jax.jit(buf.update_priorities)
        for step, (idx, td) in enumerate(history):
            s = add(s, _items(30 * step, 30))  # wraps around after the fourth add
            s = upd(s, jnp.asarray(idx), jnp.asarray(td, jnp.float32))
        _check_tree(buf, s)
        trees.append(np.asarray(s.tree))
    np.testing.assert_array_equal(trees[0], trees[1])


def test_mixed_dtype_transitions_come_back_exactly():
    example = {"obs": jnp.zeros((2, 3)), "flag": jnp.zeros(2, bool), "count": jnp.zeros((), jnp.int32),
               "nested": (jnp.zeros(4), jnp.zeros((), bool))}
    buf = PrioritizedReplay(capacity=20, alpha=0.5)
    r = np.random.default_rng(3)
    batch = {"obs": jnp.asarray(r.normal(size=(12, 2, 3)), jnp.float32), "flag": jnp.asarray(r.uniform(size=(12, 2)) < 0.5),
             "count": jnp.arange(12, dtype=jnp.int32) * 7,
             "nested": (jnp.asarray(r.normal(size=(12, 4)), jnp.float32), jnp.asarray(r.uniform(size=12) < 0.5))}
    s = buf.add(buf.init(example), batch)
    assert len(s.storage) == 3  # one matrix per dtype: float32, bool, int32
    got, idx, _ = jax.jit(buf.sample, static_argnums=2)(s, jax.random.PRNGKey(0), 64, 0.4)
    want = jax.tree_util.tree_map(lambda x: np.asarray(x)[np.asarray(idx)], batch)
    for g, w in zip(jax.tree_util.tree_leaves(got), jax.tree_util.tree_leaves(want)):
        assert g.dtype == w.dtype and g.shape == w.shape
        np.testing.assert_array_equal(np.asarray(g), w)
    with pytest.raises(ValueError, match="item shape"):
        buf.add(s, {**batch, "obs": jnp.zeros((12, 3, 2))})
