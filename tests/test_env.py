"""The MJX reaching environment and its classic twin (SPEC 3)."""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from mjx_grasp import compiling, kinematics, reach, reach_tasks
from mjx_grasp import reward as reward_lib
from mjx_grasp.config import EnvConfig, RewardConfig, SceneConfig
from mjx_grasp.env import CARRIED_DATA_FIELDS, ReachEnv, carried_only, contact_slot_geoms, traced_slot_geoms
from mjx_grasp.modes import Mode
from mjx_grasp.twin import ClassicReachEnv
from mjx_grasp.wrappers import AutoReset


@pytest.fixture(scope="module")
def env() -> ReachEnv:
    return ReachEnv()


@pytest.fixture(scope="module")
def fns(env):
    """The auto-resetting env's functions, compiled once for the module as the package compiles
    its programs (the twin's task sampling too: the same options give the same bits)."""
    auto = AutoReset(env)
    return {"reset": compiling.jit(auto.reset), "step": compiling.jit(auto.step),
            "vstep": compiling.jit(jax.vmap(auto.step)), "vreset": compiling.jit(jax.vmap(auto.reset))}


def test_targets_avoid_grown_coal_boxes_and_are_reachable():
    scene, cfg = SceneConfig(), EnvConfig()
    keys = jax.random.split(jax.random.PRNGKey(3), 3000)
    t = reach_tasks.to_numpy(jax.jit(jax.vmap(lambda k: reach_tasks.sample_task(k, scene, cfg)))(keys))
    assert t.valid.all()
    bases = np.array(scene.arm_bases)
    for arm in range(2):
        sel = t.has_target[:, arm]
        p = t.targets[sel, arm]
        rel = p - bases[arm]
        _, ok = kinematics.tool_down_ik(rel)
        assert ok.all() and (np.linalg.norm(rel, axis=1) <= kinematics.MAX_REACH).all()
        lo, hi = t.coal_lo[sel], t.coal_hi[sel]
        m = cfg.coal_margin
        inside = np.all((p[:, None, :2] >= lo[:, :, :2] - m) & (p[:, None, :2] <= hi[:, :, :2] + m), -1)
        assert not inside.any()
        # each arm's area
        assert ((p[:, 1] < 0) if arm == 0 else (p[:, 1] > 0)).all()
    # the mix: about half dual, single tasks split between arms, primary region about 70 %
    assert 0.45 < (t.mode == Mode.DUAL).mean() < 0.55
    single = t.mode == Mode.SINGLE
    arm0 = t.has_target[single, 0]
    assert 0.45 < arm0.mean() < 0.55
    p = np.where(arm0[:, None], t.targets[single, 0], t.targets[single, 1])
    b = np.where(arm0[:, None], bases[0], bases[1])
    primary = np.linalg.norm(p[:, :2] - b[:, :2], axis=1) <= cfg.primary_radius
    assert 0.65 < primary.mean() < 0.75
    # dual targets: one rod, grasp points at the configured separation
    dual = t.mode == Mode.DUAL
    sep = np.linalg.norm(t.targets[dual, 1] - t.targets[dual, 0], axis=1)
    assert (sep >= cfg.rod_grasp_separation[0] - 1e-5).all() and (sep <= cfg.rod_grasp_separation[1] + 1e-5).all()


def test_trig_free_reachability_equals_the_inverse_kinematics():
    scene = SceneConfig()
    r = np.random.default_rng(11)
    base = np.array(scene.arm_bases[0])
    # points all around the arm, many of them near the edges of its tool-down reach
    p = base + r.uniform([-1.3, -1.3, -0.9], [1.3, 1.3, 0.9], (20000, 3))
    got = np.asarray(reach_tasks.reachable(jnp.asarray(p, jnp.float32), jnp.asarray(base, jnp.float32), scene))
    _, ok = kinematics.tool_down_ik(p - base)
    want = ok & (np.linalg.norm(p - base, axis=1) <= scene.max_reach)
    assert 0.2 < want.mean() < 0.8  # both answers are common
    assert (got != want).sum() <= 2  # float32 against float64, right on a boundary at most


@pytest.mark.parametrize("xp", [np, jnp])
def test_tool_points_down_for_any_shoulder_and_elbow(xp):
    rng = np.random.default_rng(0)
    lo, hi = kinematics.JOINT_LIMITS.T
    q = rng.uniform(lo, hi, size=(500, 6))
    qc = np.asarray(kinematics.apply_tool_down(xp.asarray(q), xp))
    np.testing.assert_array_equal(qc[:, [0, 1, 2, 5]], q[:, [0, 1, 2, 5]].astype(qc.dtype))
    for row in qc:
        _, tcp = kinematics.forward_kinematics(row.astype(float))
        np.testing.assert_allclose(tcp[:3, 2], [0, 0, -1], atol=1e-6)


def test_reward_terms_on_hand_built_cases():
    cfg = RewardConfig()
    d = np.array([0.5, 0.15, 0.05, 0.005])
    np.testing.assert_allclose(reward_lib.distance_term(d, cfg, np), [-0.5, -0.15 + 0.1, -0.05 + 0.3, -0.005 + 0.6])
    np.testing.assert_allclose(reward_lib.guidance_term(np.array([0.1, 0.2, 0.2]), np.array([0.2, 0.1, 0.2]), cfg, np),
                               [0.05, -0.1, 0.0])
    def only(**on):
        flags = {"use_distance": False, "use_guidance": False, "use_done": False, "use_collision": False}
        return dataclasses.replace(cfg, **{**flags, **on})

    one = np.ones(2)
    def reward(dist, prev, collided, newly_done, active, c):
        terms = reward_lib.reward_terms(dist, prev, collided, newly_done, active, c, np)
        assert list(terms) == list(reward_lib.term_names(c))
        return terms, reward_lib.total_reward(terms, c, np)

    terms, r = reward(one, one, np.array([True, False]), np.array([False, False]), np.array([True, True]),
                      only(use_collision=True))
    np.testing.assert_allclose(r, [-1.0, 0.0])
    np.testing.assert_allclose(terms["collision"], [-1.0, 0.0])
    assert all(not terms[k].any() for k in terms if k != "collision")  # switched-off terms are zero
    _, r = reward(one, one, np.array([False, False]), np.array([True, False]), np.array([True, True]),
                  only(use_done=True))
    np.testing.assert_allclose(r, [10.0, 0.0])
    terms, r = reward(one, 2 * one, np.array([True, True]), np.array([True, True]), np.array([False, True]), cfg)
    assert r[0] == 0.0 and all(v[0] == 0.0 for v in terms.values())  # an agent with no live target gets nothing
    # the terms by name add up to the reward, and the staircase R_add pays each threshold passed
    d = np.array([0.5, 0.15, 0.05, 0.005])
    terms, r = reward(d, d + 0.01, np.zeros(4, bool), np.zeros(4, bool), np.ones(4, bool), cfg)
    np.testing.assert_allclose(r, sum(terms.values()))
    np.testing.assert_allclose(terms["add_0.2"] + terms["add_0.1"] + terms["add_0.01"], [0.0, 0.1, 0.3, 0.6])
    np.testing.assert_allclose(terms["guidance"], 0.05)


@pytest.mark.parametrize("xp", [np, jnp])
def test_step_core_commands_and_hold_rule(xp):
    """The one definition of the step's rules (reach.command / reach.judge), on both array types."""
    cfg = EnvConfig()
    q = xp.asarray(np.tile(np.array(cfg.home_pose), (2, 1)))
    action = xp.asarray(np.array([[3.0, -3.0, 0.5, 1.0, 1.0, 0.25]] * 2))  # out of range: clipped to [-1, 1]
    q_new = np.asarray(reach.command(q, action, None, xp.asarray([True, False]), 0.1, cfg, xp))
    want = kinematics.apply_tool_down(np.asarray(q)[0] + 0.1 * np.clip(np.asarray(action)[0], -1, 1))
    np.testing.assert_allclose(q_new[0], want, atol=1e-6)
    np.testing.assert_array_equal(q_new[1], np.asarray(q)[1])  # an agent that is not active holds still
    limit = kinematics.JOINT_LIMITS[2, 1]
    at_limit = np.asarray(q).copy()
    at_limit[0, 2] = limit
    out = np.asarray(reach.command(xp.asarray(at_limit), xp.ones((2, 6)), None, xp.asarray([True, True]), 0.2, cfg, xp))
    assert out[0, 2] == pytest.approx(limit)  # never past a joint limit
    # the hold counts steps strictly inside the radius: at exactly the radius it starts again
    rc = RewardConfig()
    hold, done, _, terms, r = reach.judge(xp.asarray([49, 49]), xp.asarray([False, False]),
                                       xp.asarray([rc.done_radius / 2, rc.done_radius]), xp.asarray([0.1, 0.1]),
                                       xp.asarray([False, False]), xp.asarray([True, True]), rc, xp)
    assert np.asarray(hold).tolist() == [50, 0] and np.asarray(done).tolist() == [True, False]
    assert float(np.asarray(terms["done"])[0]) == rc.done_bonus and float(np.asarray(terms["done"])[1]) == 0.0


def _at_home_target(env, state, arm_targets_home=(True, True)):
    tcp = jnp.asarray(env.home_tcp)
    task = state.task.replace(targets=tcp, has_target=jnp.array(arm_targets_home))
    return state.replace(task=task, done=~task.has_target, dist=jnp.zeros(2), obs=state.obs)


def test_done_bonus_after_exactly_50_consecutive_steps(env, fns):
    s = _at_home_target(env, fns["reset"](jax.random.PRNGKey(0)))
    zero = jnp.zeros((2, 6))
    bonus_steps = []
    for t in range(1, 60):
        s = fns["step"](s, zero)
        r = np.asarray(s.reward)
        if (r > 5).any():
            bonus_steps.append(t)
            assert np.allclose(r, 10.0 + 0.6)  # done bonus + R_add, distance 0, no guidance change
        if t == 50:
            # both agents done: the episode terminated (and auto-reset into a new one)
            assert bool(s.terminated) and bool(s.metrics["episode_success"]) and int(s.step_count) == 0
            break
    assert bonus_steps == [50]


def test_done_agent_holds_still_and_episode_ends_when_all_done(env, fns):
    s = fns["reset"](jax.random.PRNGKey(1), Mode.DUAL)
    s = s.replace(done=jnp.array([True, False]))
    q0 = np.asarray(s.q)
    s2 = fns["step"](s, jnp.ones((2, 6)))
    np.testing.assert_array_equal(np.asarray(s2.q)[0], q0[0])
    assert not np.allclose(np.asarray(s2.q)[1], q0[1])
    assert float(s2.reward[0]) == 0.0


def test_episode_truncates_at_the_step_limit(env, fns):
    s = fns["reset"](jax.random.PRNGKey(2))
    s = s.replace(step_count=jnp.asarray(env.cfg.episode_length - 1, jnp.int32))
    s = fns["step"](s, jnp.zeros((2, 6)))
    assert bool(s.truncated) and int(s.step_count) == 0  # auto-reset happened
    assert bool(s.metrics["episode_done"]) and not bool(s.metrics["episode_success"])


def _posed(env, fns, q):
    s = fns["reset"](jax.random.PRNGKey(4), Mode.DUAL)
    s = s.replace(q=jnp.asarray(q, jnp.float32))
    return fns["step"](s, jnp.zeros((2, 6)))


def test_collisions_detected_for_hand_placed_contacts_and_absent_at_home(env, fns):
    home = env.home_q.copy()
    assert not np.asarray(_posed(env, fns, home).collided).any()
    # both arms send their TCP to the same point between them
    meet = np.array([0.6, 0.0, SceneConfig().belt_top + 0.15])
    q = home.copy()
    for arm in range(2):
        q[arm], ok = kinematics.tool_down_ik(meet - np.array(SceneConfig().arm_bases[arm]))
        assert ok
    assert np.asarray(_posed(env, fns, q).collided).tolist() == [True, True]
    # arm 1 pushes its TCP 5 cm below the belt top
    below = np.array([0.6, -0.5, SceneConfig().belt_top - 0.05]) - np.array(SceneConfig().arm_bases[0])
    q1, ok = kinematics.tool_down_ik(below)
    assert ok
    q = home.copy()
    q[0] = q1
    assert np.asarray(_posed(env, fns, q).collided).tolist() == [True, False]


def test_contact_slots_read_from_the_pair_list_are_those_the_collision_fills(env, fns):
    listed = contact_slot_geoms(env.mj_model, env.mjx_model, env._home_data)
    np.testing.assert_array_equal(listed, traced_slot_geoms(env.mjx_model, env._home_data))
    # and those a step fills: every slot is a pair of geoms, each of an arm's slots touches it
    stepped = fns["step"](fns["reset"](jax.random.PRNGKey(0)), jnp.zeros((2, 6)))
    np.testing.assert_array_equal(np.asarray(stepped.data._impl.contact.geom), listed)
    assert env.slot_agent.any(axis=1).all() and (env.slot_agent.sum(axis=0) <= 2).all()


def test_vmap_of_64_envs_equals_64_single_runs(env, fns):
    keys = jax.random.split(jax.random.PRNGKey(5), 64)
    sb = fns["vreset"](keys)
    singles = [fns["reset"](k) for k in keys]
    acts = jax.random.uniform(jax.random.PRNGKey(6), (5, 64, 2, 6), minval=-1, maxval=1)
    for a in acts:
        sb = fns["vstep"](sb, a)
        singles = [fns["step"](s, a[i]) for i, s in enumerate(singles)]
    for i in (0, 17, 63):
        np.testing.assert_allclose(np.asarray(sb.obs[i]), np.asarray(singles[i].obs), atol=1e-6)
        np.testing.assert_allclose(np.asarray(sb.reward[i]), np.asarray(singles[i].reward), atol=1e-6)
    np.testing.assert_allclose(np.asarray(sb.obs), np.stack([np.asarray(s.obs) for s in singles]), atol=1e-6)


def test_a_rollout_that_carries_only_the_data_fields_a_step_reads_computes_the_same(env):
    auto = AutoReset(env.truncated_at(5))  # episodes end and restart inside the rollout
    acts = jax.random.uniform(jax.random.PRNGKey(7), (12, 16, 2, 6), minval=-1, maxval=1)

    def rollout(lean: bool):
        def body(s, a):
            nxt = jax.vmap(auto.step)(s, a)
            return (carried_only(nxt, s) if lean else nxt), nxt.replace(data=None)
        return compiling.jit(lambda s: jax.lax.scan(body, s, acts))

    start = compiling.jit(jax.vmap(auto.reset))(jax.random.split(jax.random.PRNGKey(8), 16))
    (full_end, full), (lean_end, lean) = rollout(False)(start), rollout(True)(start)
    assert np.asarray(full.truncated).sum() == 2 * 16  # two episode ends per env
    for a, b in zip(jax.tree_util.tree_leaves(full), jax.tree_util.tree_leaves(lean)):  # every step's state
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
    for name in CARRIED_DATA_FIELDS:
        np.testing.assert_array_equal(np.asarray(getattr(full_end.data, name)), np.asarray(getattr(lean_end.data, name)))
    # the derived fields are the start's (stale), where the full rollout's are the last pose's
    np.testing.assert_array_equal(np.asarray(lean_end.data.site_xpos), np.asarray(start.data.site_xpos))
    assert not np.array_equal(np.asarray(full_end.data.site_xpos), np.asarray(start.data.site_xpos))


@pytest.mark.parametrize("mode", [Mode.SINGLE, Mode.DUAL])
def test_mjx_and_classic_twin_agree_over_a_full_episode(env, fns, mode):
    twin = ClassicReachEnv()
    key = jax.random.PRNGKey(10 + mode)
    s = fns["reset"](key, mode)
    t = twin.reset(key, mode)  # one interface: the same key gives the same task
    np.testing.assert_array_equal(t.task.targets, np.asarray(s.task.targets))
    np.testing.assert_allclose(t.obs, np.asarray(s.obs), atol=1e-5)
    rng = np.random.default_rng(mode)
    # smooth random actions (a random walk) so that the arm wanders without flailing
    a = np.zeros((2, 6))
    for k in range(env.cfg.episode_length):
        a = np.clip(0.9 * a + 0.3 * rng.normal(size=(2, 6)), -1, 1)
        s = fns["step"](s, jnp.asarray(a, jnp.float32))
        t = twin.step(t, a.astype(np.float32))
        np.testing.assert_allclose(t.obs, np.asarray(s.final_obs), atol=1e-5, err_msg=f"step {k}")
        np.testing.assert_allclose(t.reward, np.asarray(s.reward), atol=1e-5, err_msg=f"step {k}")
        for name in env.term_names:
            np.testing.assert_allclose(t.terms[name], np.asarray(s.terms[name]), atol=1e-5, err_msg=f"{name}, step {k}")
        assert t.collided.tolist() == np.asarray(s.collided).tolist()
        if t.terminated or t.truncated:
            break
    assert k == env.cfg.episode_length - 1 or t.terminated


@pytest.mark.long
def test_dynamic_step_agrees_with_kinematic_step_when_quasi_static():
    cfg = EnvConfig(physics="dynamic", dynamic_substeps=50, step_size=0.01)
    dyn = ReachEnv(cfg)
    kin = ReachEnv(dataclasses.replace(cfg, physics="kinematic"))
    key = jax.random.PRNGKey(0)
    sd, sk = jax.jit(dyn.reset)(key), jax.jit(kin.reset)(key)
    step_d, step_k = jax.jit(dyn.step), jax.jit(kin.step)
    a = jnp.array([[0.5, -0.5, 0.5, 0, 0, 0.3], [-0.5, 0.5, -0.5, 0, 0, -0.3]])
    for _ in range(20):
        sd, sk = step_d(sd, a), step_k(sk, a)
    tcp_d = np.asarray(sd.final_obs[:, 18:21])
    tcp_k = np.asarray(sk.final_obs[:, 18:21])
    moved = np.linalg.norm(np.asarray(kin.home_tcp) - (np.asarray(sk.task.targets) - tcp_k), axis=-1)
    assert (moved > 0.02).all()  # the arms really moved
    np.testing.assert_allclose(tcp_d, tcp_k, atol=5e-3)  # within 5 mm of the commanded pose


def test_bad_config_values_are_refused():
    from mjx_grasp.config import ConfigError

    with pytest.raises(ConfigError, match="p_primary"):
        EnvConfig(p_primary=1.5).validate()
    with pytest.raises(ConfigError, match="physics"):
        EnvConfig(physics="warp").validate()
    from mjx_grasp.config import TrainConfig

    for steps in (-1, 257):  # a training episode no longer than the evaluation's 256
        with pytest.raises(ConfigError, match="train_episode_length"):
            TrainConfig(train_episode_length=steps).validate()
