"""The moving belt in the reaching MDP: step time, targets and coal riding the belt in MJX and
the twin, targets carried out of reach, the observation layout and its exported file."""

import dataclasses
import json

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from mjx_grasp import export, kinematics, reach
from mjx_grasp.agents import MultiAgentTD3
from mjx_grasp.config import (
    AgentConfig,
    ConfigError,
    EnvConfig,
    RewardConfig,
    SceneConfig,
    SequenceConfig,
    TrainConfig,
    to_dict,
    to_json,
)
from mjx_grasp.env import ReachEnv
from mjx_grasp.modes import Mode
from mjx_grasp.observation import OBS_NAMES, obs_size
from mjx_grasp.policy import load_policy
from mjx_grasp.rundir import RunDir
from mjx_grasp.trainer import belt_cap, to_transition
from mjx_grasp.twin import ClassicReachEnv
from mjx_grasp.wrappers import AutoReset

SCENE = SceneConfig()
BELT = EnvConfig(belt_speed=(0.0, 0.3), observe_belt=True, reward=RewardConfig(missed_penalty=10.0))


@pytest.fixture(scope="module")
def belt_env() -> ReachEnv:
    return ReachEnv(BELT)


@pytest.fixture(scope="module")
def belt_fns(belt_env):
    return {"reset": jax.jit(belt_env.reset), "step": jax.jit(belt_env.step)}


def _expected_step_time(q0: np.ndarray, q1: np.ndarray) -> float:
    """The CR5's time for the joint move, from the angles alone: the largest move of joints 1-5
    from rest to rest at 8 rad/s^2, cruising at pi rad/s if it is long enough (a wrist-1 angle
    that the tool-down rule wraps by a turn is one)."""
    move = float(np.abs(np.asarray(q1) - np.asarray(q0))[:, :5].max())
    moving = move / np.pi + np.pi / 8 if move >= np.pi**2 / 8 else 2.0 * np.sqrt(move / 8.0)
    return max(BELT.min_step_time, moving)


def test_a_step_lasts_the_cr5s_point_to_point_move():
    # hand numbers: 0.1 rad accelerates for 0.112 s at 8 rad/s^2 and brakes as long; 3 rad
    # cruises at pi rad/s between a 0.393 s ramp up and one down
    np.testing.assert_allclose(kinematics.move_time(np.array([0.0, 0.1, 3.0])), [0.0, 0.22361, 1.34763], atol=1e-5)
    for length in (0.002, 0.1, 3.0):
        total = float(kinematics.move_time(length))
        t = np.linspace(0.0, total, 20_001)
        done, rate = kinematics.move_profile(t, length)
        assert done[0] == 0.0 and done[-1] == pytest.approx(1.0) and np.all(np.diff(done) >= 0)
        np.testing.assert_allclose(np.diff(done) / np.diff(t), (rate[1:] + rate[:-1]) / 2, atol=1e-3 / length)
        assert rate.max() * length <= np.pi + 1e-9  # the speed limit
        assert np.abs(np.diff(rate * length) / np.diff(t)).max() <= 8.0 + 1e-6  # the acceleration limit
    q0 = np.zeros((2, 6))
    q1 = q0.copy()
    q1[1, 2] = 0.1
    q1[0, 5] = 1.0  # wrist 3 only turns the gripper: it does not lengthen the step
    assert float(reach.step_time(q0, q1, BELT, np)) == pytest.approx(0.22361, abs=1e-5)


@pytest.mark.parametrize("mode", [Mode.SINGLE, Mode.DUAL])
def test_targets_and_coal_ride_the_belt_v_dt_per_step_in_mjx_and_the_twin(belt_env, belt_fns, mode):
    twin = ClassicReachEnv(BELT)
    speed = 0.15
    spec = reach.Spec(belt_speed=speed)
    key = jax.random.PRNGKey(20 + mode)
    s = belt_fns["reset"](key, mode, spec)
    t = twin.reset(key, mode, spec)
    np.testing.assert_allclose(np.asarray(s.belt), [0.0, speed, 0.0], atol=1e-7)
    np.testing.assert_allclose(t.belt, np.asarray(s.belt), atol=1e-7)
    rng = np.random.default_rng(mode)
    a = np.zeros((2, 6))
    rides = 0
    for k in range(60):
        a = np.clip(0.9 * a + 0.3 * rng.normal(size=(2, 6)), -1, 1)
        s1 = belt_fns["step"](s, jnp.asarray(a, jnp.float32))
        t = twin.step(t, a.astype(np.float32))
        commanded = reach.command(np.asarray(s.q, float), a, None, ~np.asarray(s.done), float(s.step_size), BELT, np)
        dt = _expected_step_time(s.q, commanded)
        shift = np.asarray(s1.task.targets) - np.asarray(s.task.targets)
        np.testing.assert_allclose(shift, np.tile([0.0, speed * dt, 0.0], (2, 1)), atol=2e-6, err_msg=f"step {k}")
        # conveyor tracking: each arm with a target rode the belt too, its TCP moved as far
        # (the closed-form forward kinematics against the homogeneous transforms' TCP)
        for arm in range(2):
            tracked = kinematics.forward_kinematics(np.asarray(s1.q[arm], float))[1][:3, 3]
            planned = kinematics.forward_kinematics(commanded[arm])[1][:3, 3]
            ride = np.array([0.0, speed * dt, 0.0])
            # the random walk may stretch an arm where the moved point is out of tool-down reach,
            # or make a step so long (a wrist-1 turn) that the tracked pose would jump
            q_ride, reachable = kinematics.tool_down_ik(planned + ride)  # both in the arm's base frame
            jump = np.abs(kinematics.wrap_angle(q_ride[:3] - commanded[arm, :3])).max()
            if bool(s.task.has_target[arm]) and bool(reachable) and jump < reach.TRACK_MAX_JUMP:
                rides += 1
            else:
                ride = np.zeros(3)
            np.testing.assert_allclose(tracked - planned, ride, atol=2e-5, err_msg=f"step {k}, arm {arm + 1}")
            assert abs(float(s1.q[arm, 5]) - commanded[arm, 5]) < 1e-5  # wrist 3 as commanded
        coal = np.asarray(s1.task.coal_pos) - np.asarray(s.task.coal_pos)
        np.testing.assert_allclose(coal, np.tile([0.0, speed * dt, 0.0], (len(coal), 1)), atol=2e-6)
        # the physics sees the moved coal
        np.testing.assert_allclose(np.asarray(s1.data.mocap_pos)[belt_env.index.coal_mocap], np.asarray(s1.task.coal_pos))
        # the twin agrees
        np.testing.assert_allclose(t.task.targets, np.asarray(s1.task.targets), atol=1e-5, err_msg=f"step {k}")
        np.testing.assert_allclose(t.obs, np.asarray(s1.obs), atol=1e-5, err_msg=f"step {k}")
        np.testing.assert_allclose(t.reward, np.asarray(s1.reward), atol=1e-5, err_msg=f"step {k}")
        assert t.done.tolist() == np.asarray(s1.done).tolist() and t.failed.tolist() == np.asarray(s1.failed).tolist()
        # the observation's last three floats are the target's velocity
        np.testing.assert_allclose(np.asarray(s1.obs)[:, 22:], np.tile([0.0, speed, 0.0], (2, 1)), atol=1e-7)
        s = s1
        if bool(s.terminated):
            break
    assert rides >= 20  # the tracking was exercised, not skipped


def test_the_reach_area_is_the_belt_and_the_tool_down_workspace():
    rng = np.random.default_rng(0)
    p = rng.uniform([0.2, -1.0, -0.2], [1.1, 1.0, 0.0], (4000, 3))
    bases = np.array(SCENE.arm_bases)
    for arm in range(2):
        targets = np.zeros((2, 3))
        inside = []
        for x in p:
            targets[arm] = x
            inside.append(bool(reach.in_reach_area(targets, SCENE, np)[arm]))
        _, ik_ok = kinematics.tool_down_ik(p - bases[arm])
        on_belt = ((p[:, 0] >= SCENE.belt_x[0]) & (p[:, 0] <= SCENE.belt_x[1])
                   & (p[:, 1] >= SCENE.belt_y[0]) & (p[:, 1] <= SCENE.belt_y[1]))
        near = np.linalg.norm(p - bases[arm], axis=1) <= SCENE.max_reach
        assert np.array_equal(np.array(inside), on_belt & ik_ok & near)
        assert 0.2 < np.mean(inside) < 0.8  # the box holds both kinds of points


def _in_area(p: np.ndarray, arm: int) -> bool:
    """Over the belt and in the arm's tool-down workspace, from the IK itself."""
    rel = p - np.array(SCENE.arm_bases[arm])
    return bool(SCENE.belt_x[0] <= p[0] <= SCENE.belt_x[1] and SCENE.belt_y[0] <= p[1] <= SCENE.belt_y[1]
                and kinematics.tool_down_ik(rel)[1] and np.linalg.norm(rel) <= SCENE.max_reach)


def test_a_target_comes_from_upstream_and_is_missed_once_carried_out_of_reach(belt_env):
    auto = AutoReset(belt_env)
    speed = 1.5
    task = belt_env.sample_task(jax.random.PRNGKey(5), Mode.SINGLE)
    arm = int(np.argmax(np.asarray(task.has_target)))
    state = belt_env.reset_to_task(task, jax.random.PRNGKey(3), spec=reach.Spec(belt_speed=speed))
    state = state.replace(metrics=auto.empty_metrics())
    # the episode starts belt_lead_time upstream, or where the target enters its arm's tracking
    # window if that is nearer: at 1.5 m/s the window (in the area, 1 cm further upstream out
    # of it, and in it all the way down to the drawn pose)
    start = np.asarray(state.task.targets)[arm]
    drawn = np.asarray(task.targets)[arm]
    assert drawn[1] - speed * BELT.belt_lead_time < start[1] < drawn[1]
    assert np.allclose(start[[0, 2]], drawn[[0, 2]], atol=1e-6)
    assert _in_area(start, arm) and not _in_area(start - np.array([0.0, 0.0101, 0.0]), arm)
    assert all(_in_area(np.array([drawn[0], y, drawn[2]]), arm) for y in np.linspace(start[1], drawn[1], 50))
    np.testing.assert_allclose(np.asarray(state.task.coal_pos) - np.asarray(task.coal_pos),
                               np.tile(start - drawn, (len(task.coal_pos), 1)), atol=1e-6)  # the coal came along
    entered = True
    assert bool(state.entered[arm])
    step = jax.jit(auto.step)
    zero = jnp.zeros((2, 6))  # the arm stays home while the belt carries its target past
    for k in range(belt_env.cfg.episode_length):
        moved = np.asarray(state.task.targets)[arm] + np.array([0.0, speed * BELT.min_step_time, 0.0])
        nxt = step(state, zero)
        inside = _in_area(moved, arm)
        if entered and not inside:
            assert bool(nxt.terminated) and not bool(nxt.truncated)
            assert float(nxt.terms["missed"][arm]) == -10.0 and float(nxt.terms["done"][arm]) == 0.0
            assert not bool(nxt.metrics["episode_success"]) and bool(nxt.metrics["episode_done"])
            assert float(nxt.metrics["episode_terms"]["missed"][arm]) == -10.0
            assert k > 5  # it was in reach for a while first
            # the replay records the miss as the end of that arm's task (the done flag is not
            # the last float of the belt's layout)
            assert bool(to_transition(state, zero, nxt).terminal[arm])
            break
        assert not bool(nxt.terminated) and float(nxt.terms["missed"][arm]) == 0.0
        entered |= inside
        assert bool(nxt.entered[arm]) == entered
        state = nxt
    else:
        pytest.fail("the target never left the reachable area")


def test_a_slow_belt_brings_its_task_from_lead_time_upstream(belt_env):
    task = belt_env.sample_task(jax.random.PRNGKey(5), Mode.DUAL)
    targets, has = np.asarray(task.targets, float), np.asarray(task.has_target)
    window = float(reach.window_entry(targets, has, SCENE, np))
    speed = 0.5 * window / BELT.belt_lead_time  # the lead stays inside the window
    lead = BELT.belt_lead_time
    assert float(reach.upstream_shift(targets, has, speed, lead, SCENE, np)) == pytest.approx(speed * lead)
    assert float(reach.upstream_shift(targets, has, 4 * speed, lead, SCENE, np)) == pytest.approx(window)
    assert float(reach.upstream_shift(targets, has, 0.0, lead, SCENE, np)) == 0.0  # a stopped belt: as drawn


def test_a_stopped_belt_keeps_the_papers_layout_and_steps():
    paper, still = ReachEnv(EnvConfig()), ReachEnv(dataclasses.replace(BELT, belt_speed=(0.0, 0.0)))
    key = jax.random.PRNGKey(9)
    a, b = jax.jit(paper.reset)(key, Mode.DUAL), jax.jit(still.reset)(key, Mode.DUAL)
    assert a.obs.shape == (2, 22) and b.obs.shape == (2, 25)
    action = jnp.full((2, 6), 0.3)
    for _ in range(5):
        a, b = jax.jit(paper.step)(a, action), jax.jit(still.step)(b, action)
    np.testing.assert_array_equal(np.asarray(a.obs), np.asarray(b.obs)[:, :22])
    np.testing.assert_array_equal(np.asarray(b.obs)[:, 22:], 0.0)
    np.testing.assert_array_equal(np.asarray(a.task.targets), np.asarray(b.task.targets))
    assert reach.belt_moves(BELT) and not reach.belt_moves(EnvConfig())
    assert obs_size(False) == 22 and obs_size(True) == 25


def test_belt_config_values_are_checked():
    with pytest.raises(ConfigError, match="observe_belt"):
        EnvConfig(belt_speed=(0.0, 0.1)).validate()
    with pytest.raises(ConfigError, match="belt_speed"):
        EnvConfig(belt_speed=(0.2, 0.1), observe_belt=True).validate()
    with pytest.raises(ConfigError, match="min_step_time"):
        EnvConfig(min_step_time=0.0).validate()
    with pytest.raises(ConfigError, match="missed_penalty"):
        RewardConfig(missed_penalty=-1.0).validate()


def _belt_policy_config() -> TrainConfig:
    return TrainConfig(env=BELT, agent=AgentConfig(actor_hidden=(32, 32), critic_hidden=(32, 32)))


def test_a_belt_policy_file_names_its_25_floats_and_runs_in_numpy_and_onnx(tmp_path):
    cfg = _belt_policy_config()
    agent = MultiAgentTD3(cfg.agent, obs_size=obs_size(True))
    actor = agent.init(jax.random.PRNGKey(0)).actor
    run = tmp_path / "run"
    run.mkdir()
    export.write_policy(RunDir(run).best_policy, actor, to_dict(cfg), {})
    (run / "config.json").write_text(to_json(cfg))
    npz = export.export_npz(run, tmp_path / "policy.npz")
    onnx_path = export.export_onnx(run, tmp_path / "policy.onnx")
    policy = load_policy(npz)
    names = policy.meta["observation"]["names"]
    assert policy.meta["observation"]["size"] == 25 and names[:22] == list(OBS_NAMES)
    assert names[22:] == ["target_vx", "target_vy", "target_vz"]
    obs = np.random.default_rng(1).normal(size=(64, 2, 25)).astype(np.float32)
    ref = np.asarray(agent.act(actor, jnp.asarray(obs)))
    a1, a2 = policy(obs[:, 0], obs[:, 1])
    np.testing.assert_allclose(np.stack([a1, a2], 1), ref, atol=1e-6)
    with pytest.raises(ValueError, match="expects 25"):
        policy.act(0, obs[0, 0, :22])
    import onnxruntime as ort

    sess = ort.InferenceSession(str(onnx_path), providers=["CPUExecutionProvider"])
    o1, o2 = sess.run(None, {"obs_arm1": obs[:, 0], "obs_arm2": obs[:, 1]})
    np.testing.assert_allclose(np.stack([o1, o2], 1), ref, atol=1e-6)


# ----------------------------------------------------------------------- the replay -----
def test_the_object_and_the_coal_ride_the_replay_belt_at_its_speed():
    import mujoco

    from mjx_grasp import pick_place

    speed = 0.15
    task, _ = pick_place.sample_pick_place_task(np.random.default_rng(2), "wood")
    world = pick_place.PickPlaceWorld(task, belt_speed=speed)
    m, d = world.model, world.data
    lump = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, "lump0")
    start, lump0 = d.xpos[world.object_body].copy(), d.xpos[lump].copy()
    t0 = d.time
    for _ in range(750):  # 1.5 s with the arms at home
        mujoco.mj_step(m, d)
    moved = d.xpos[world.object_body] - start
    assert moved[1] == pytest.approx(speed * (d.time - t0), rel=0.01)  # by friction alone
    assert abs(moved[0]) < 5e-3 and abs(moved[2]) < 5e-3
    np.testing.assert_allclose(d.xpos[lump] - lump0, [0.0, speed * (d.time - t0), 0.0], atol=2 * speed * m.opt.timestep)
    assert d.cvel[world.object_body][4] == pytest.approx(speed, rel=0.01)
    # a stopped belt is the static scene: no belt joint, nothing moves
    still = pick_place.PickPlaceWorld(task)
    assert still.model.nq == m.nq - 1 and still.belt_dof is None


def test_a_grasp_on_the_moving_belt_follows_the_object_and_lifts_it_clear():
    from mjx_grasp import pick_place

    speed = 0.05
    result = pick_place.run_episode(None, "gangue", np.random.default_rng(4), reach="ik", belt_speed=speed)
    assert result.outcome == "success", result.summary()
    log = result.log.arrays()
    grip = log["phase"] == pick_place.PHASES.index("grip")
    t, y = log["time"][grip], log["object_pos"][grip, 1]
    assert (y[-1] - y[0]) / (t[-1] - t[0]) == pytest.approx(speed, rel=0.2)  # the gripper rode along
    lift = log["phase"] == pick_place.PHASES.index("lift")
    assert log["object_pos"][lift][-1, 2] - log["object_pos"][grip][-1, 2] > 0.9 * SequenceConfig().lift_height


def test_a_grip_without_a_clear_carry_rides_the_belt_and_looks_again():
    from mjx_grasp import pick_place
    from mjx_grasp.pick_place import episode as episode_lib

    speed, misses = 0.05, []
    real = episode_lib.Episode._carry_plan

    def blocked_twice(self):  # the first two looks find no clear carry
        if len(misses) < 2:
            misses.append(self.world.data.time)
            return None
        return real(self)

    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(episode_lib.Episode, "_carry_plan", blocked_twice)
        result = pick_place.run_episode(None, "gangue", np.random.default_rng(4), reach="ik", belt_speed=speed)
    assert result.outcome == "success", result.summary()
    assert result.carry_search == pytest.approx(2 * SequenceConfig().ride_step)
    assert misses[1] - misses[0] == pytest.approx(SequenceConfig().ride_step, abs=0.01)
    log = result.log.arrays()
    grip = log["phase"] == pick_place.PHASES.index("grip")
    t, tcp = log["time"][grip], log["tcp"][grip]
    y = tcp[:, int(np.argmax(np.abs(tcp[-1, :, 1] - tcp[0, :, 1]))), 1]  # the gripping arm's
    ride = t > misses[0] - 1e-9
    # holding the object, the gripper rode on with the belt while it looked
    assert (y[ride][-1] - y[ride][0]) / (t[ride][-1] - t[ride][0]) == pytest.approx(speed, rel=0.2)
    # and never longer than the search allows: none found in time is a fence stop at the grip
    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(episode_lib.Episode, "_carry_plan", lambda self: None)
        result = pick_place.run_episode(None, "gangue", np.random.default_rng(4), reach="ik", belt_speed=speed)
    assert result.outcome == "fence" and "no safe, clear carry" in result.detail
    assert result.carry_search == pytest.approx(SequenceConfig().carry_search_time, abs=SequenceConfig().ride_step)


def test_the_grasp_is_planned_again_for_a_lump_that_turned_on_the_belt():
    import math

    import mujoco

    from mjx_grasp import kinematics, pick_place
    from mjx_grasp.pick_place.episode import Episode
    from mjx_grasp.pick_place.task import grip_centre

    task, _ = pick_place.sample_pick_place_task(np.random.default_rng(2), "gangue")
    yaw0, z0 = task.finger_yaw, task.grasp[task.arms[0], 2]
    world = pick_place.PickPlaceWorld(task, belt_speed=0.1)
    m, d = world.model, world.data
    turn = np.zeros(4)
    mujoco.mju_axisAngle2Quat(turn, np.array([0.0, 0.0, 1.0]), math.radians(30.0))
    q = d.qpos[world.object_qpos + 3: world.object_qpos + 7].copy()
    mujoco.mju_mulQuat(q, turn, q)  # the lump turned 30 degrees on the belt, and moved 4 cm along it
    d.qpos[world.object_qpos + 3: world.object_qpos + 7] = q
    d.qpos[world.object_qpos + 1] += 0.04
    mujoco.mj_forward(m, d)
    Episode(world, None)._grasp_as_settled()
    a = task.arms[0]
    assert kinematics.wrap_angle(2 * (task.finger_yaw - yaw0)) == pytest.approx(math.radians(60.0), abs=1e-6)  # axes
    np.testing.assert_allclose(task.grasp[a, :2], grip_centre(task.target), atol=1e-9)
    np.testing.assert_allclose(task.target.pos, d.xpos[world.object_body])
    assert task.grasp[a, 2] == pytest.approx(z0, abs=0.02) and task.pregrasp[a, 2] > task.grasp[a, 2]
    np.testing.assert_allclose(task.pregrasp[a, :2], task.grasp[a, :2])


def test_an_approach_only_plan_ends_with_the_grip_and_sweeps():
    from mjx_grasp import pick_place
    from mjx_grasp.pick_place.plan import make_plan
    from mjx_grasp.pick_place.sweep import plan_is_clear

    task, full = pick_place.sample_pick_place_task(np.random.default_rng(2), "wood")
    world = pick_place.PickPlaceWorld(task)
    plan = make_plan(world, world.home_q.copy(), SequenceConfig(), carry=False)
    assert plan.attached_from == plan.attached_until == len(plan.q)
    assert pick_place.PHASES[plan.phase[-1]] == "grip"
    np.testing.assert_allclose(plan.q, full.q[: len(plan.q)])  # the whole plan's first part
    assert plan_is_clear(world, plan)


def test_a_replay_task_starts_its_reach_and_approach_upstream_and_two_arms_lead_longer():
    from mjx_grasp import pick_place
    from mjx_grasp.pick_place.belt import belt_start

    def start(speed: float, seq: SequenceConfig) -> tuple:
        out = belt_start(task, speed, SCENE, env, seq)
        return out.shift, out.drift, out.meet

    env = EnvConfig()
    track, intercept = SequenceConfig(belt_reach="track"), SequenceConfig(belt_reach="intercept")
    approach = intercept.approach_lead_time
    for kind, reach_time in (("rod", intercept.dual_reach_time), ("gangue", env.belt_lead_time)):
        task, _ = pick_place.sample_pick_place_task(np.random.default_rng(6), kind)
        has = np.isin(np.arange(2), task.arms)
        entry = float(reach.window_entry(np.where(has[:, None], task.pregrasp, 0.0), has, SCENE, np))
        grasp_entry = float(reach.window_entry(np.where(has[:, None], task.grasp, 0.0), has, SCENE, np))
        lead = reach_time + approach
        assert entry > 0.1 and grasp_entry > 0.1  # it was drawn well inside its arms' window
        # tracked from the start: the object starts both leads upstream, unless the window clips it
        slow = 0.5 * entry / lead  # the whole lead fits in the window: gripped at the drawn pose
        assert start(slow, track)[:2] == pytest.approx((slow * lead, 0.0)) and start(slow, track)[2] is None
        fast = 2.0 * entry / lead  # the window clips the start: the grip comes that much later
        assert start(fast, track)[:2] == pytest.approx((entry, fast * lead - entry))
        # an intercept: the arms meet it an approach upstream of its drawn pose; it starts a
        # reach further up, which may lie outside the window (the reach does not follow it)
        inside = min(entry, grasp_entry)
        slow = 0.5 * inside / approach
        assert start(slow, intercept) == pytest.approx((slow * lead, 0.0, slow * approach))
        fast = 2.0 * inside / approach  # the meeting is clipped to where its points come into reach
        assert start(fast, intercept) == pytest.approx((fast * reach_time + inside, fast * approach - inside, inside))


def test_a_task_the_window_makes_late_is_drawn_only_if_its_pick_exists_where_it_will_be_gripped():
    from mjx_grasp import pick_place
    from mjx_grasp.pick_place.sampling import pickable_downstream

    seq, env = SequenceConfig(), EnvConfig()
    task, _ = pick_place.sample_pick_place_task(np.random.default_rng(6), "rod")
    before = (task.target.pos.copy(), task.grasp.copy(), [c.pos.copy() for c in task.coal])
    assert pickable_downstream(task, 0.0, SCENE, env, seq)  # where it was drawn: planned and swept
    assert not pickable_downstream(task, 1.5, SCENE, env, seq)  # 1.5 m on: past its arms
    # the check moves a copy: the drawn task is left where it was
    assert np.array_equal(task.target.pos, before[0]) and np.array_equal(task.grasp, before[1])
    assert all(np.array_equal(c.pos, p) for c, p in zip(task.coal, before[2]))
    late, _ = pick_place.sample_pick_place_task(np.random.default_rng(6), "rod", drift=lambda t: 0.25)
    assert pickable_downstream(late, 0.25, SCENE, env, seq)
    # the redraw is the sampler's: with too late a grip no pose is accepted
    with pytest.raises(RuntimeError, match="no feasible rod pose"):
        pick_place.sample_pick_place_task(np.random.default_rng(6), "rod", seq=dataclasses.replace(seq, plan_tries=3),
                                      drift=lambda t: 1.5)


class _StillPolicy:
    """A policy that never moves an arm: what moves is the controller's conveyor tracking."""

    step_size = 0.1

    def act(self, agent: int, obs: np.ndarray) -> np.ndarray:
        assert obs.shape == (25,)
        return np.zeros(6, np.float32)


def test_the_replay_controller_tracks_the_belt_with_the_arm_that_has_a_target():
    from mjx_grasp import pick_place

    speed, env = 0.1, dataclasses.replace(BELT, episode_length=30)
    result = pick_place.run_episode(_StillPolicy(), "gangue", np.random.default_rng(4), SequenceConfig(belt_reach="track"),
                                    env=env, belt_speed=speed)
    assert result.outcome == "reach_timeout"
    log = result.log.arrays()
    reach_steps = log["phase"] == pick_place.PHASES.index("reach")
    t, tcp = log["time"][reach_steps], log["tcp"][reach_steps]
    moved = tcp[-1] - tcp[0]
    arm = int(np.argmax(np.abs(moved[:, 1])))
    # the TCP rode the belt at its speed (servo lag and settling within 5 %), straight along it
    assert moved[arm, 1] / (t[-1] - t[0]) == pytest.approx(speed, rel=0.05)
    assert np.abs(moved[arm, [0, 2]]).max() < 2e-3
    assert np.abs(moved[1 - arm]).max() < 1e-3  # the idle arm stays where it is


def test_an_intercept_waits_still_where_the_object_will_be_and_picks_it_as_it_arrives():
    """The ceiling's controller reaches the meeting point and holds it; the arm then waits,
    still, while the belt brings the object, and the pick that follows succeeds."""
    from mjx_grasp import pick_place

    speed = 0.1
    result = pick_place.run_episode(_StillPolicy(), "gangue", np.random.default_rng(4), env=BELT, belt_speed=speed,
                                    reach="oracle")
    assert result.outcome == "success", result.summary()
    assert result.reach_end == "held" and result.meet_wait > 0.3
    log = result.log.arrays()
    reach_steps = np.flatnonzero(log["phase"] == pick_place.PHASES.index("reach"))
    t_end = log["time"][reach_steps[-1]]
    waiting = reach_steps[log["time"][reach_steps] > t_end - result.meet_wait + 1e-6]
    assert len(waiting) >= 3
    tcp, obj, t = log["tcp"][waiting], log["object_pos"][waiting], log["time"][waiting]
    assert np.abs(tcp - tcp[0]).max() < 2e-3  # the arms stood still
    assert (obj[-1, 1] - obj[0, 1]) / (t[-1] - t[0]) == pytest.approx(speed, rel=0.05)  # while the belt brought it


def test_an_object_that_arrives_before_the_arms_hold_is_tracked_from_then_on():
    from mjx_grasp import pick_place

    speed, env = 0.1, dataclasses.replace(BELT, episode_length=1500)
    result = pick_place.run_episode(_StillPolicy(), "gangue", np.random.default_rng(4), env=env, belt_speed=speed)
    assert result.reach_end == "tracked" and result.outcome in ("missed", "reach_timeout")
    log = result.log.arrays()
    reach_steps = log["phase"] == pick_place.PHASES.index("reach")
    t, tcp = log["time"][reach_steps], log["tcp"][reach_steps]
    arm = int(np.argmax(np.abs(tcp[-1, :, 1] - tcp[0, :, 1])))
    moving = np.flatnonzero(np.abs(tcp[:, arm, 1] - tcp[0, arm, 1]) > 1e-3)
    switch = moving[0]
    # still until the object reached the meeting point, a reach's lead after the start ...
    assert t[switch] > 0.9 * BELT.belt_lead_time
    # ... then riding the belt with it
    late = slice(switch + 5, None)
    assert (tcp[late][-1, arm, 1] - tcp[late][0, arm, 1]) / (t[late][-1] - t[late][0]) == pytest.approx(speed, rel=0.05)


def test_the_belt_curriculum_raises_the_drawn_speeds_over_its_ramp(belt_env):
    cfg = TrainConfig(total_env_steps=1000, belt_ramp=(0.2, 0.6), env=BELT)
    caps = [float(belt_cap(cfg, n)) for n in (0, 200, 400, 600, 1000)]
    np.testing.assert_allclose(caps, [0.0, 0.0, 0.5, 1.0, 1.0], atol=1e-6)
    assert float(belt_cap(dataclasses.replace(cfg, belt_ramp=(0.0, 0.0)), 0)) == 1.0  # off: the whole range
    with pytest.raises(ConfigError, match="belt_ramp"):
        dataclasses.replace(cfg, belt_ramp=(0.6, 0.2)).validate()
    # new episodes, the first and those AutoReset starts, draw from the first cap of the range
    wrapped = AutoReset(belt_env)
    keys = jax.random.split(jax.random.PRNGKey(3), 256)
    first = jax.jit(jax.vmap(lambda k: wrapped.reset(k, belt_cap=0.25)))(keys)
    top = 0.25 * BELT.belt_speed[1]
    speeds = np.asarray(first.belt[:, 1])
    assert speeds.max() <= top + 1e-6 and speeds.max() > 0.9 * top and np.all(first.belt_cap == 0.25)
    ending = first.replace(step_count=jnp.full_like(first.step_count, BELT.episode_length - 1))
    fresh = jax.jit(jax.vmap(wrapped.step))(ending, jnp.zeros((256, 2, 6)))
    assert bool(jnp.all(fresh.step_count == 0))  # every episode ended and a new one began
    again = np.asarray(fresh.belt[:, 1])
    assert again.max() <= top + 1e-6 and again.max() > 0.9 * top and not np.allclose(again, speeds)


def test_the_belt_sweep_writes_its_table_and_plot_and_keeps_what_is_there(tmp_path, capsys):
    import eval as eval_cli

    cfg = _belt_policy_config()
    actor = MultiAgentTD3(cfg.agent, obs_size=obs_size(True)).init(jax.random.PRNGKey(0)).actor
    belt_file = export.write_policy(tmp_path / "belt.npz", actor, to_dict(cfg), {"score": 0.0})
    static_cfg = dataclasses.replace(cfg, env=EnvConfig())
    static_actor = MultiAgentTD3(static_cfg.agent).init(jax.random.PRNGKey(0)).actor
    static_file = export.write_policy(tmp_path / "static.npz", static_actor, to_dict(static_cfg), {"score": 0.0})
    out = tmp_path / "sweep"
    assert eval_cli.main(["belt", str(static_file), "--out", str(out), "--episodes", "1"]) == 2
    assert "stopped belt" in capsys.readouterr().err and not out.exists()
    argv = ["belt", str(belt_file), "--speeds", "0.1", "--objects", "gangue", "--episodes", "1", "--out", str(out), "--json"]
    assert eval_cli.main(argv) == 0
    result = json.loads(capsys.readouterr().out)
    (cell,) = result["cells"]
    # an untrained arm cannot catch a target that the belt carries through its area at 0.1 m/s
    assert cell["kind"] == "gangue" and cell["successes"] == 0 and cell["failures"] == {"missed": 1}
    assert result["first_speed_below_50pct"] == 0.1
    rows = (out / "belt_sweep.csv").read_text().splitlines()
    assert rows[0].startswith("belt_speed,kind") and rows[1].startswith("0.1,gangue,1,0,0.0")
    assert "| 0.1 | 0 % [0, 79] |" in (out / "belt_sweep.md").read_text()
    assert (out / "belt_sweep.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    before = (out / "belt_sweep.json").read_bytes()
    assert eval_cli.main(argv) == 2  # a second sweep into the same folder is refused
    assert "--overwrite" in capsys.readouterr().err and (out / "belt_sweep.json").read_bytes() == before


def test_an_object_that_arrives_before_the_arms_hold_may_be_met_again_further_on(monkeypatch):
    """Where the episode's hook says so (the conveyor cell's rule), arms that do not hold the
    meeting points when the object comes are given still points further along the belt
    instead of its moving ones: they do not ride the belt, and each time the object reaches the
    new points they move on again."""
    from mjx_grasp import pick_place

    speed, env = 0.1, dataclasses.replace(BELT, episode_length=400)
    times = []

    def again(self) -> float:
        times.append(float(self.world.data.time))
        return 0.05

    monkeypatch.setattr(pick_place.Episode, "_meet_again", again)
    result = pick_place.run_episode(_StillPolicy(), "gangue", np.random.default_rng(4), env=env, belt_speed=speed)
    assert result.reach_end == "" and result.outcome == "reach_timeout"  # never held, never tracked
    assert len(times) >= 3 and times[0] > 0.9 * BELT.belt_lead_time
    np.testing.assert_allclose(np.diff(times), 0.05 / speed, atol=0.05)  # each time the belt brought it there
    log = result.log.arrays()
    tcp = log["tcp"][log["phase"] == pick_place.PHASES.index("reach")]
    assert np.abs(tcp - tcp[0]).max() < 2e-3  # still all along


def test_arms_inside_the_arrival_radius_when_the_object_comes_start_the_approach(monkeypatch):
    """The approach is planned from the reached pose: where the episode's hook widens the
    radius (the conveyor cell's ``arrival_radius``), arms that have not held their points yet
    but are that near them when the object comes start it there, neither tracked nor met again."""
    from mjx_grasp import pick_place

    speed, env = 0.1, dataclasses.replace(BELT, episode_length=400)
    monkeypatch.setattr(pick_place.Episode, "_arrival_radius", lambda self: 5.0)  # the still arms are near enough
    monkeypatch.setattr(pick_place.Episode, "_meet_again", lambda self: pytest.fail("met again"))
    result = pick_place.run_episode(_StillPolicy(), "gangue", np.random.default_rng(4), env=env, belt_speed=speed)
    assert result.reach_end == "arrived"
    log = result.log.arrays()
    reach_time = log["time"][log["phase"] == pick_place.PHASES.index("reach")]
    assert 0.9 * BELT.belt_lead_time < reach_time[-1] < 1.2 * BELT.belt_lead_time  # ended as the object came
