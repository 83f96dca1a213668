"""Disturbances (action noise, camera error, latency), the completion rules and the oracle's
ceiling: the statistics they are configured with, and nothing at all when they are off."""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from mjx_grasp import evaluation, kinematics, reach
from mjx_grasp.config import DisturbanceConfig, EnvConfig, EstimatorConfig, RewardConfig, SceneConfig, TrainConfig
from mjx_grasp.env import ReachEnv
from mjx_grasp.modes import Mode
from mjx_grasp.twin import ClassicReachEnv

DR = DisturbanceConfig(action_noise=(0.0, 0.1), target_noise=(0.002, 0.01), target_bias=(0.0, 0.02), delay_prob=0.3)
RAW = EstimatorConfig(filter_camera=False, predict_latency=False)  # the sensors as they are, no estimator


@pytest.fixture(scope="module")
def dr_env():
    return ReachEnv(EnvConfig(disturbance=DR))


def test_episode_levels_follow_their_configured_ranges(dr_env):
    keys = jax.random.split(jax.random.PRNGKey(0), 4000)
    lv = jax.device_get(jax.jit(jax.vmap(lambda k: dr_env.reset(k).levels))(keys))
    for name, (lo, hi) in (("action_noise", DR.action_noise), ("target_noise", DR.target_noise)):
        x = np.asarray(getattr(lv, name))
        assert lo <= x.min() and x.max() <= hi
        assert abs(x.mean() - (lo + hi) / 2) < 0.02 * (hi - lo) + 1e-6  # uniform: its mean, within ~4 sigma
        assert abs(x.std() - (hi - lo) / np.sqrt(12)) < 0.03 * (hi - lo)
    assert abs(np.asarray(lv.delayed).mean() - DR.delay_prob) < 0.03
    # the offsets: Gaussian per episode, scaled by a bias level uniform in its range
    offset = np.asarray(lv.target_offset).reshape(len(keys), -1)
    assert abs(offset.mean()) < 0.001 and abs(offset.std() - np.sqrt(DR.target_bias[1] ** 2 / 3)) < 0.001


def test_a_step_applies_each_disturbance_with_its_level(dr_env):
    """Fixed levels (a Spec): the observed target's error and the executed action's noise have
    the configured sigmas; a delayed episode executes the previous action (raw sensors)."""
    env = ReachEnv(EnvConfig(estimator=RAW))
    spec = reach.Spec(action_noise=0.05, target_noise=0.004, target_bias=0.0, delay_prob=0.0)
    keys = jax.random.split(jax.random.PRNGKey(1), 2000)
    s = jax.jit(jax.vmap(lambda k: env.reset(k, Mode.DUAL, spec)))(keys)
    action = jnp.zeros((len(keys), 2, 6))
    s2 = jax.jit(jax.vmap(env.step))(s, action)
    true = np.asarray(s2.task.targets) - _tcp(env, s2)  # the true target minus TCP
    err = np.asarray(s2.obs[..., 18:21]) - true
    assert abs(err.std() - 0.004) < 0.0003 and abs(err.mean()) < 0.0003
    dq = (np.asarray(s2.q) - np.asarray(s.q))[..., [0, 1, 2, 5]] / float(env.cfg.step_size)  # zero action: noise only
    assert abs(dq.std() - 0.05) < 0.003
    # latency: the first step executes the (zero) pending action, the second the first action
    late = jax.jit(lambda k: env.reset(k, Mode.DUAL, reach.Spec(delay_prob=1.0)))(keys[0])
    push = jnp.full((2, 6), 0.5)
    step = jax.jit(env.step)
    one = step(late, push)
    np.testing.assert_allclose(np.asarray(one.q), np.asarray(late.q), atol=1e-6)  # the pending zero action
    two = step(one, jnp.zeros((2, 6)))
    np.testing.assert_allclose(np.asarray(two.q)[:, 0], np.asarray(late.q)[:, 0] + 0.5 * env.cfg.step_size, atol=1e-6)


def _tcp(env, s):
    """The TCP positions of a batch of states, from their MJX data."""
    return np.asarray(s.data.site_xpos[:, env.index.tcp_site])


def test_no_disturbance_is_exactly_no_disturbance():
    """Off (the default config) and a Spec of zeros give bitwise the same episode, whose
    observation is exactly target minus TCP: the disturbance model adds nothing."""
    env = ReachEnv()
    key = jax.random.PRNGKey(3)
    acts = jax.random.uniform(jax.random.PRNGKey(4), (20, 2, 6), minval=-1, maxval=1)
    def body(s, a):
        s = env.step(s, a)
        return s, s.obs

    run = jax.jit(lambda s, a: jax.lax.scan(body, s, a)[1])
    off = run(env.reset(key, Mode.DUAL), acts)
    zero = run(env.reset(key, Mode.DUAL, reach.Spec()), acts)
    np.testing.assert_array_equal(np.asarray(off), np.asarray(zero))
    raw = ReachEnv(EnvConfig(estimator=RAW))  # the estimator has nothing to correct: it changes no bit

    def raw_body(s, a):
        s = raw.step(s, a)
        return s, s.obs

    raw_obs = jax.jit(lambda s, a: jax.lax.scan(raw_body, s, a)[1])(raw.reset(key, Mode.DUAL), acts)
    np.testing.assert_array_equal(np.asarray(off), np.asarray(raw_obs))
    s = jax.jit(env.step)(env.reset(key, Mode.DUAL), acts[0])
    np.testing.assert_array_equal(np.asarray(s.obs[:, 18:21]), np.asarray(s.task.targets - s.data.site_xpos[env.index.tcp_site]))


def test_the_twin_has_the_same_disturbance_model():
    twin = ClassicReachEnv(EnvConfig(disturbance=DisturbanceConfig(target_noise=(0.005, 0.005), delay_prob=1.0),
                                     estimator=RAW))
    s = twin.reset(jax.random.PRNGKey(5), Mode.DUAL)
    errs = []
    for _ in range(200):
        true = s.task.targets - twin.data.site_xpos[twin.index.tcp_site]
        errs.append(s.obs[:, 18:21] - true)
        s = twin.step(s, np.full((2, 6), 0.01))
    assert bool(s.levels.delayed) and abs(np.std(errs) - 0.005) < 0.0006


def test_count_rule_against_a_hand_count():
    cfg = RewardConfig(completion_rule="count", done_hold_steps=5)
    dist = np.array([0.005, 0.02, 0.005, 0.005, 0.5, 0.001, 0.009, 0.0099, 0.005])
    hold, done, count, first_done = np.zeros(1, np.int32), np.zeros(1, bool), 0, None
    for t, d in enumerate(dist):
        hold, done, _, terms, _ = reach.judge(hold, done, np.array([d]), np.array([1.0]), np.zeros(1, bool),
                                           np.ones(1, bool), cfg, np)
        count += d < cfg.done_radius
        assert int(hold[0]) == count
        if first_done is None and done[0]:
            first_done = t
            assert terms["done"][0] == cfg.done_bonus
    assert first_done == 6  # the 5th step inside, after two breaks; the hold rule would not be done yet
    held = RewardConfig(done_hold_steps=5)
    hold = np.zeros(1, np.int32)
    for d in dist:
        hold = reach.update_hold(hold, np.array([d]), held, np)
    assert int(hold[0]) == 4  # consecutive steps since the last break


@pytest.fixture(scope="module")
def oracle_run():
    cfg = TrainConfig()
    ev = evaluation.ReachEvaluator(cfg, 200, seed=11, modes=("single",), oracle=True)
    return cfg, ev, ev(None, reach.Spec(action_noise=0.05))


def test_the_oracle_ceiling_matches_a_direct_monte_carlo_estimate(oracle_run):
    """The same oracle written out in numpy with the independent forward kinematics, on the
    same targets: its hold success under noise 0.05 agrees with the MJX evaluation's."""
    cfg, ev, result = oracle_run
    env = ReachEnv(cfg.env)
    starts = jax.device_get(jax.vmap(lambda k, m: env.reset(k, m))(ev.keys, ev.codes))
    rng = np.random.default_rng(0)
    step, sigma, scene = cfg.step_size_schedule[-1], 0.05, SceneConfig()
    successes = 0
    for i in range(len(ev.codes)):
        arm = int(np.flatnonzero(starts.task.has_target[i])[0])
        base = np.eye(4)
        base[:3, 3] = scene.arm_bases[arm]
        target = starts.task.targets[i, arm].astype(float)
        goal, ok = kinematics.tool_down_ik(target - base[:3, 3])
        assert ok
        q, hold = np.asarray(starts.q[i, arm], float), 0
        for _ in range(cfg.env.episode_length):
            a = np.clip((goal - q) / step, -1, 1)
            a[3:] = 0.0
            q = kinematics.apply_tool_down(np.clip(q + step * (a + sigma * rng.standard_normal(6)),
                                                   kinematics.JOINT_LIMITS[:, 0], kinematics.JOINT_LIMITS[:, 1]))
            hold = hold + 1 if np.linalg.norm(kinematics.forward_kinematics(q, base)[1][:3, 3] - target) < 0.01 else 0
            if hold >= cfg.env.reward.done_hold_steps:
                successes += 1
                break
    p_mc, p_env, n = successes / len(ev.codes), result["single"]["success_rate"], len(ev.codes)
    assert 0.5 < p_env < 1.0  # the noise bites, but an oracle mostly holds
    tolerance = 3.5 * np.sqrt(2 * p_mc * (1 - p_mc) / n) + 0.01
    assert abs(p_env - p_mc) < tolerance, (p_env, p_mc)


def test_without_noise_the_oracle_always_succeeds(oracle_run):
    _, ev, _ = oracle_run
    res = ev(None, reach.Spec())
    assert res["single"]["success_rate"] == 1.0


def test_the_disturbance_config_is_checked():
    from mjx_grasp.config import ConfigError

    with pytest.raises(ConfigError, match="target_noise"):
        DisturbanceConfig(target_noise=(0.01, 0.0)).validate()
    with pytest.raises(ConfigError, match="delay_prob"):
        DisturbanceConfig(delay_prob=1.5).validate()
    with pytest.raises(ConfigError, match="completion_rule"):
        dataclasses.replace(RewardConfig(), completion_rule="sometimes").validate()


def test_before_the_curriculum_starts_a_disturbed_env_is_exactly_an_undisturbed_one():
    """AutoReset with the training ranges but ``disturbed`` False (the curriculum's first part)
    steps bitwise like an env without disturbances, resets included."""
    from mjx_grasp.wrappers import AutoReset

    plain, dr = AutoReset(ReachEnv()), AutoReset(ReachEnv(EnvConfig(disturbance=DR)))
    keys = jax.random.split(jax.random.PRNGKey(8), 8)
    acts = jax.random.uniform(jax.random.PRNGKey(9), (30, 8, 2, 6), minval=-1, maxval=1)

    def rollout(env, disturbed):
        s = jax.vmap(lambda k: env.reset(k, disturbed=disturbed))(keys)
        s = s.replace(step_count=jnp.full_like(s.step_count, env.cfg.episode_length - 10))  # resets inside the run

        def body(c, a):
            c = jax.vmap(env.step)(c, a)
            return c, (c.obs, c.q)
        return jax.jit(lambda s, a: jax.lax.scan(body, s, a)[1])(s, acts)

    for x, y in zip(rollout(plain, True), rollout(dr, False)):
        np.testing.assert_array_equal(np.asarray(x), np.asarray(y))


# ------------------------------------------------------------------------------ estimator ----
def test_the_camera_filter_shrinks_the_error_as_one_over_root_frames():
    """Averaging every frame of a still target: after n frames the observed target's error has
    sigma / sqrt(n) (raw frames keep sigma), and in the twin the same; a calibration offset stays."""
    sigma, bias = 0.005, 0.003
    env = ReachEnv()  # the estimator is on by default
    keys = jax.random.split(jax.random.PRNGKey(21), 1000)
    spec = reach.Spec(target_noise=sigma, target_bias=bias)
    s = jax.jit(jax.vmap(lambda k: env.reset(k, Mode.DUAL, spec)))(keys)
    still = jnp.zeros((len(keys), 2, 6))
    step = jax.jit(jax.vmap(env.step))
    for _ in range(15):
        s = step(s, still)
    frames = 16
    err = np.asarray(s.obs[..., 18:21]) - (np.asarray(s.task.targets) - _tcp(env, s))
    offset = np.asarray(s.levels.target_offset)
    np.testing.assert_allclose((err - offset).std(), sigma / np.sqrt(frames), rtol=0.05)
    np.testing.assert_allclose(err.std(), np.sqrt(bias ** 2 + sigma ** 2 / frames), rtol=0.05)
    twin = ClassicReachEnv(EnvConfig(disturbance=DisturbanceConfig(target_noise=(sigma, sigma))))
    errs = []
    for i in range(40):
        t = twin.reset(jax.random.PRNGKey(100 + i), Mode.DUAL)
        for _ in range(frames - 1):
            t = twin.step(t, np.zeros((2, 6)))
        errs.append(t.obs[:, 18:21] - (t.task.targets - twin.data.site_xpos[twin.index.tcp_site]))
    assert abs(np.std(errs) - sigma / np.sqrt(frames)) < 0.25 * sigma / np.sqrt(frames)  # 240 draws


def test_the_latency_predictor_shows_the_pose_the_pending_action_leaves():
    """In a delayed episode without action noise, the pose the policy is shown after a step is
    exactly the one the next step reaches (joint anchors and target - TCP: what the raw sensors
    then report), in MJX and alike in the twin."""
    spec, key = reach.Spec(delay_prob=1.0), jax.random.PRNGKey(22)
    env, raw, twin = ReachEnv(), ReachEnv(EnvConfig(estimator=RAW)), ClassicReachEnv()
    actions = np.asarray(jax.random.uniform(jax.random.PRNGKey(23), (6, 2, 6), minval=-1, maxval=1))
    s, r, t = env.reset(key, Mode.DUAL, spec), raw.reset(key, Mode.DUAL, spec), twin.reset(key, Mode.DUAL, spec)
    step, raw_step = jax.jit(env.step), jax.jit(raw.step)
    shown, reached = [], []
    for a in actions:
        s, r, t = step(s, a), raw_step(r, a), twin.step(t, a)
        shown.append(np.asarray(s.obs)[:, :21])
        reached.append(np.asarray(r.obs)[:, :21])
        np.testing.assert_allclose(np.asarray(s.obs), t.obs, atol=2e-5)  # the twin predicts alike
    np.testing.assert_allclose(np.stack(shown[:-1]), np.stack(reached[1:]), atol=2e-5)
    assert np.abs(np.stack(shown) - np.stack(reached)).max() > 0.01  # it does show another pose than the one reached


def test_old_policy_files_keep_their_raw_sensors():
    from mjx_grasp.config import migrate

    env = migrate({"env": {}}).data["env"]
    assert env["estimator"] == {"filter_camera": False, "predict_latency": False}


def test_training_leaves_out_the_estimator_parts_its_episodes_cannot_need():
    assert EstimatorConfig().needed(DisturbanceConfig()) == RAW  # exact actuators: nothing to correct
    assert EstimatorConfig().needed(DR) == EstimatorConfig()
    assert RAW.needed(DR) == RAW
    assert EstimatorConfig().needed(DisturbanceConfig(target_bias=(0.0, 0.01))) == RAW  # an offset is not filtered
