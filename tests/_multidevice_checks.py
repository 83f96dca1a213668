"""Data-parallel checks that need two devices. tests/test_multidevice.py runs this file in a
fresh process with XLA_FLAGS=--xla_force_host_platform_device_count=2 (the device count is
fixed when JAX starts, so it cannot run inside the main test process)."""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from jax.sharding import Mesh
from jax.sharding import PartitionSpec as P

from mjx_grasp.agents import MultiAgentTD3, Transition
from mjx_grasp.config import AgentConfig
from mjx_grasp.distributed import to_host
from mjx_grasp.experiments import quick_config
from mjx_grasp.rundir import RunDir, load_checkpoint
from mjx_grasp.trainer import Trainer
from mjx_grasp.training import train

pytestmark = pytest.mark.skipif(jax.device_count() < 2, reason="needs 2 devices (run via test_multidevice.py)")


def _random_batch(n: int, seed: int = 0) -> Transition:
    r = np.random.default_rng(seed)
    return Transition(obs=jnp.asarray(r.normal(size=(n, 2, 22)), jnp.float32),
                      action=jnp.asarray(r.uniform(-1, 1, (n, 2, 6)), jnp.float32),
                      reward=jnp.asarray(r.normal(size=(n, 2)), jnp.float32),
                      next_obs=jnp.asarray(r.normal(size=(n, 2, 22)), jnp.float32),
                      terminal=jnp.asarray(r.uniform(size=(n, 2)) < 0.1), truncated=jnp.zeros(n, bool),
                      active=jnp.asarray(r.uniform(size=(n, 2)) < 0.8))


def test_a_sharded_update_equals_the_full_batch_update():
    # no target smoothing noise: its draw depends on the batch shape, everything else must agree
    cfg = AgentConfig(batch_size=64, actor_hidden=(32, 32), critic_hidden=(32, 32), policy_noise=0.0)
    one, two = MultiAgentTD3(cfg), MultiAgentTD3(cfg, axis_name="data")
    state = one.init(jax.random.PRNGKey(0))
    batch, key = _random_batch(64), jax.random.PRNGKey(2)
    weights = jnp.asarray(np.random.default_rng(1).uniform(0.2, 1, 64), jnp.float32)
    mesh = Mesh(np.array(jax.devices()[:2]), ("data",))
    sharded = jax.jit(jax.shard_map(lambda s, b, w: two.update(s, b, w, key), mesh=mesh,
                                    in_specs=(P(), P("data"), P("data")), out_specs=(P(), P("data"), P()),
                                    check_vma=False))
    full = jax.jit(lambda s, b, w: one.update(s, b, w, key))
    s1, s2 = state, state
    for _ in range(2):  # the second update also steps the actors and the targets (delay 2)
        s1, td1, l1 = full(s1, batch, weights)
        s2, td2, l2 = sharded(s2, batch, weights)
    # the same sums over 64 samples in another order (each half, then across the devices): float32
    # rounds a sum of n terms by about n * eps of their magnitudes, 64 * 1.2e-7 = 8e-6, under 1e-5
    for a, b in zip(jax.tree_util.tree_leaves(to_host(s1)), jax.tree_util.tree_leaves(to_host(s2))):
        np.testing.assert_allclose(a, b, rtol=1e-5, atol=1e-6)
    np.testing.assert_allclose(td1, td2, rtol=1e-5, atol=1e-6)
    np.testing.assert_allclose(l1["critic_loss"], l2["critic_loss"], rtol=1e-5)


def _same_data_config():
    """Set up so that 1 and 2 devices see the same data: no exploration noise or warm-up (the
    actions are the actor's), no target smoothing noise, and a replay of exactly one iteration's
    transitions with one full-batch update per iteration (prioritized sampling of a whole buffer
    of equal priorities draws every slot once, on 1 device and on each of 2: the new transitions
    all enter at the maximum priority). Each env keeps its own random stream, so the rollouts are
    the same too; the runs differ only in how the batch is summed. The actors update with every
    critic update (delay 1), so each iteration has an actor loss for the trainer's NaN guard.
    One config (and one compile) serves every test here."""
    base = quick_config()
    n = base.num_envs * base.steps_per_iter
    return dataclasses.replace(base, num_devices=2, warmup_env_steps=0, explore_noise=(0.0, 0.0), updates_per_iter=1,
                               replay_capacity=n, total_env_steps=8 * n, checkpoint_every_iters=4,
                               agent=dataclasses.replace(base.agent, batch_size=n, policy_noise=0.0, policy_delay=1))


@pytest.fixture(scope="module")
def two_device_trainer():
    return Trainer(_same_data_config())


def _device_copies_equal(tree) -> bool:
    for leaf in jax.tree_util.tree_leaves(tree):
        shards = [np.asarray(s.data) for s in leaf.addressable_shards]
        if len(shards) != 2 or not all(np.array_equal(shards[0], s) for s in shards[1:]):
            return False
    return True


def test_two_devices_keep_identical_parameters_and_resume_exactly(two_device_trainer, tmp_path):
    tr = two_device_trainer
    cfg = tr.cfg
    straight = train(cfg, tmp_path / "straight", progress=False, trainer=tr)["state"]
    assert int(to_host(straight.agent.updates)) > 0
    assert _device_copies_equal(straight.agent)  # parameters, optimiser moments, targets
    # the replay and the envs are really split: each device holds its own half
    storage = straight.replay.storage[0]
    assert storage.sharding.shard_shape(storage.shape)[0] == 1
    # cut after 6 iterations (last checkpoint at 4), resume, finish: the same state, bit for bit
    train(cfg, tmp_path / "cut", progress=False, trainer=tr, stop_after_iters=6)
    resumed = train(cfg, tmp_path / "cut", resume=True, progress=False, trainer=tr)["state"]
    for a, b in zip(jax.tree_util.tree_leaves(to_host(straight)), jax.tree_util.tree_leaves(to_host(resumed))):
        assert np.array_equal(a, b)
    host, _ = load_checkpoint(RunDir(tmp_path / "cut"), tr.init())
    ts = tr.put(host)
    assert _device_copies_equal(ts.agent)


def test_two_devices_learn_like_one(two_device_trainer):
    """2 devices compute what 1 does on the same data (``_same_data_config``)."""
    cfg = two_device_trainer.cfg

    def losses(trainer):
        ts, out = trainer.init(), []
        for _ in range(trainer.cfg.iterations):
            ts, stats = trainer.iterate(ts)
            stats = to_host(stats)
            assert stats["learned"]
            out.append((float(stats["critic_loss"]), float(stats["actor_loss"])))
        return np.array(out)

    two = losses(two_device_trainer)
    one = losses(Trainer(dataclasses.replace(cfg, num_devices=1)))
    assert len(one) == cfg.iterations and np.isfinite(one[:, 0]).all() and np.isfinite(one[:, 1]).all()
    # A float32 sum of n terms taken in another order differs by at most about n * eps of the sum
    # of their magnitudes: n = 128, eps = 1.2e-7, so 1.5e-5 of a mean of squares. The parameters
    # the later losses are computed with differ by such rounding too (an Adam step can flip where
    # a gradient vanishes, which moves a loss only to second order), so 1e-4 bounds the losses;
    # a wrong split of the batch or of the envs, or unsynchronized parameters, moves them by %.
    np.testing.assert_allclose(two, one, rtol=1e-4)
