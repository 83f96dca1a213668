"""The classic-MuJoCo pick and place: IK, planning, the physical sequence and its failure reports.

Episodes here reach the pre-grasp points by IK (``reach="ik"``) so they test the scripted
sequence without a trained policy; the policy-driven numbers are measured by
``python eval.py replay`` (README).
"""

import dataclasses
import json
import math

import jax
import numpy as np
import pytest

import eval as eval_cli
from mjx_grasp import kinematics, pick_place
from mjx_grasp.config import FOREIGN_KINDS, EnvConfig, EstimatorConfig, SceneConfig, SequenceConfig, TrainConfig
from mjx_grasp.modes import Mode

SCENE, ENV, SEQ = SceneConfig(), EnvConfig(), SequenceConfig()


PLANS: dict[pick_place.PickPlaceWorld, pick_place.Plan] = {}  # the plan each episode ran


def _episode(kind: str, seed: int, plan_hook=None) -> tuple[pick_place.EpisodeResult, pick_place.PickPlaceWorld]:
    task, _ = pick_place.sample_pick_place_task(np.random.default_rng(seed), kind)
    world = pick_place.PickPlaceWorld(task)

    def hook(plan):
        PLANS[world] = plan if plan_hook is None else plan_hook(plan)
        return PLANS[world]

    return pick_place.Episode(world, None, SEQ).run(reach="ik", plan_hook=hook), world


@pytest.fixture(scope="module")
def wood_run():
    return _episode("wood", 3)


@pytest.fixture(scope="module")
def rod_run():
    return _episode("rod", 3)


def _phase(log, name):
    return log["phase"] == pick_place.PHASES.index(name)


# ------------------------------------------------------------------------------- IK -----
def test_ik_round_trip_with_the_tool_down():
    rng = np.random.default_rng(0)
    base = np.eye(4)
    checked = 0
    for _ in range(3000):
        p = rng.uniform([-0.9, -0.9, -0.25], [0.9, 0.9, 0.35])
        wrist3 = rng.uniform(-3, 3)
        q, ok = kinematics.tool_down_ik(p, wrist3)
        if not ok:
            continue
        _, tcp = kinematics.forward_kinematics(q, base)
        assert np.linalg.norm(tcp[:3, 3] - p) < 1e-6
        assert np.allclose(tcp[:3, 2], [0, 0, -1], atol=1e-6)
        yaw = math.atan2(tcp[1, 1], tcp[0, 1])
        assert abs(kinematics.wrap_angle(yaw - kinematics.finger_yaw(q))) < 1e-9
        checked += 1
    assert checked > 1000  # the box covers most of the workspace


def test_wrist3_for_yaw_turns_the_fingers_to_the_asked_direction():
    rng = np.random.default_rng(1)
    for _ in range(200):
        q, ok = kinematics.tool_down_ik(np.array([rng.uniform(0.4, 0.8), rng.uniform(-0.3, 0.3), -0.1]))
        yaw = rng.uniform(-math.pi, math.pi)
        q[5] = kinematics.wrist3_for_yaw(q[0], yaw, near=rng.uniform(-5, 5))
        # the gripper is symmetric: yaw and yaw + pi close the same way
        assert abs(math.sin(kinematics.finger_yaw(q) - yaw)) < 1e-9


# ---------------------------------------------------------------------------- tasks -----
@pytest.mark.parametrize("kind", FOREIGN_KINDS)
def test_sampled_tasks_fit_the_object_and_the_scene(kind):
    rng = np.random.default_rng(11)
    for _ in range(6):
        task, plan = pick_place.sample_pick_place_task(rng, kind)
        assert task.dual == (task.target.obj.grasp == Mode.DUAL)
        assert task.dual == (kind in ("long_wood", "rod"))
        for a in task.arms:
            for lump in task.coal:  # pre-grasp points clear of every lump's grown box
                lo, hi = lump.aabb()
                p = task.pregrasp[a]
                assert not (np.all(p[:2] >= lo[:2] - ENV.coal_margin) and np.all(p[:2] <= hi[:2] + ENV.coal_margin))
        if task.dual:
            assert task.grasp[0, 1] < task.grasp[1, 1]  # arm 1 takes the point at lower y
            ends = task.target.obj.mbb.extents[0] / 2 - SEQ.rod_end_margin
            for p in task.grasp:  # both points on the rod, inside its ends
                assert np.linalg.norm(p[:2] - task.target.pos[:2]) <= ends + 1e-9
        assert all(kinematics.within_limits(q) for q in plan.q.reshape(-1, 6))


# ------------------------------------------------------------------------- sequence -----
def test_a_block_is_picked_and_placed_by_one_arm(wood_run):
    result, world = wood_run
    assert result.outcome == "success", result.summary()
    assert world.inside_placement(world.data)


def test_the_phases_account_for_the_simulated_time(wood_run, rod_run):
    for result, world in (wood_run, rod_run):
        assert set(result.phase_time) == set(pick_place.PHASES)  # a successful pick goes through every phase
        assert sum(result.phase_time.values()) == pytest.approx(world.data.time, abs=1e-9)
        assert sum(result.phase_time.values()) == pytest.approx(result.sim_time, abs=1e-9)
        after = sum(result.phase_time[p] for p in ("retreat", "settle"))
        assert result.cycle_time == pytest.approx(result.sim_time - after)  # reach to release
        assert result.summary()["cycle_time_s"] == pytest.approx(result.cycle_time, abs=0.005)


def test_the_lift_keeps_x_and_y_fixed(wood_run):
    result, world = wood_run
    log = result.log.arrays()
    a = world.task.arms[0]
    lift = log["tcp"][_phase(log, "lift"), a]
    assert len(lift) == SEQ.interp_steps
    assert lift[-1, 2] - lift[0, 2] > 0.9 * SEQ.lift_height
    assert np.abs(lift[:, :2] - world.task.grasp[a, :2]).max() < 1e-3  # measured TCP, under load


def test_a_rod_is_carried_by_both_arms_at_a_constant_grasp_distance(rod_run):
    result, world = rod_run
    assert result.outcome == "success", result.summary()
    log = result.log.arrays()
    carried = _phase(log, "lift") | _phase(log, "transfer") | _phase(log, "place")
    gap = np.linalg.norm(log["tcp"][carried, 0] - log["tcp"][carried, 1], axis=-1)
    transfer = log["tcp"][_phase(log, "transfer")]
    assert transfer[0, :, 0].min() > 0 > transfer[-1, :, 0].max()  # belt (x > 0) to placement (x < 0)
    assert np.abs(gap - gap[0]).max() < 2e-3


def test_opening_the_gripper_mid_lift_is_reported_as_a_drop():
    def let_go(plan):
        lift = np.flatnonzero(plan.phase == pick_place.PHASES.index("lift"))
        plan.fingers[lift[20]:, :] = pick_place.FINGERS_OPEN
        return plan

    result, _ = _episode("wood", 3, plan_hook=let_go)
    assert result.outcome == "dropped", result.summary()


def _replace_lift(arm: int, target: np.ndarray, world: pick_place.PickPlaceWorld):
    """A plan hook that sends ``arm`` to ``target`` instead of lifting."""
    def hook(plan):
        lift = np.flatnonzero(plan.phase == pick_place.PHASES.index("lift"))
        start = plan.q[lift[0] - 1, arm]
        q, ok = kinematics.ik_near(target - world.bases[arm], start)
        assert ok
        q[5] = start[5]
        plan.q[lift, arm] = pick_place.lerp(start, q, len(lift))
        return plan
    return hook


def test_driving_the_fingers_into_the_belt_is_a_collision():
    task, _ = pick_place.sample_pick_place_task(np.random.default_rng(3), "wood")
    a = task.arms[0]
    # reach for a point 1 cm above the belt near its front edge, away from the object: the
    # fingertips go 1 cm into the belt
    assert task.target.pos[0] > 0.6
    task.pregrasp[a] = [0.45, task.target.pos[1], SCENE.belt_top + 0.01]
    for lump in task.coal:
        lo, hi = lump.aabb()
        assert not (np.all(task.pregrasp[a, :2] >= lo[:2] - 0.05) and np.all(task.pregrasp[a, :2] <= hi[:2] + 0.05))
    world = pick_place.PickPlaceWorld(task)
    result = pick_place.Episode(world, None, SEQ).run(reach="ik")
    assert result.outcome == "collision", result.summary()
    assert "finger" in result.detail and "cell_floor" in result.detail


def test_the_fence_stops_an_arm_heading_into_the_other():
    task, _ = pick_place.sample_pick_place_task(np.random.default_rng(9), "wood")  # an object near the middle
    world = pick_place.PickPlaceWorld(task)
    ep = pick_place.Episode(world, None, SEQ)
    worker = task.arms[0]
    idle = 1 - worker
    # while the worker lifts, the idle arm heads for a point 6 cm beside the worker's gripper
    side = 1.0 if idle == 1 else -1.0
    target = task.grasp[worker] + np.array([0.0, 0.06 * side, 0.1])
    assert kinematics.tool_down_ik(target - world.bases[idle])[1]
    result = ep.run(reach="ik", plan_hook=_replace_lift(idle, target, world))
    assert result.outcome == "fence", result.summary()
    assert "within" in result.detail
    assert not ep.collisions  # stopped before the links touched
    q = ep.q_cmd.copy()
    q[0, 2] = 3.0  # the elbow's limit is 2.79
    with pytest.raises(pick_place.FenceStop, match="joint limits"):
        ep.fence(q)


def test_the_arms_distance_skips_only_pairs_too_far_apart_to_matter():
    """``link_distance`` asks MuJoCo only for the pairs of links whose bounding spheres come
    within the limit; over poses from far apart to touching it must give what the distance
    of every pair gives."""
    import mujoco

    task, _ = pick_place.sample_pick_place_task(np.random.default_rng(9), "wood")
    world = pick_place.PickPlaceWorld(task)
    m, d = world.model, world.scratch
    rng = np.random.default_rng(0)
    limits, seen = [0.03, 0.3, 3.0], set()
    for _ in range(300):
        q = world.home_q + rng.uniform(-1.2, 1.2, world.home_q.shape)
        q[:, 0] = rng.uniform(-np.pi, np.pi, 2)  # some poses turn the arms into each other
        d.qpos[:] = world.data.qpos
        d.qpos[world.index.arm_qpos.ravel()] = q.ravel()
        mujoco.mj_kinematics(m, d)
        for limit in limits:
            full = limit
            for g1 in world.arm_collision_geoms[0]:
                for g2 in world.arm_collision_geoms[1]:
                    full = min(full, mujoco.mj_geomDistance(m, d, int(g1), int(g2), full, None))
            assert world.link_distance(d, limit) == full
            seen.add("touching" if full <= 0 else "within" if full < limit else "beyond")
    assert seen == {"touching", "within", "beyond"}  # the poses covered every case


# ------------------------------------------------------------------------------ CLI -----
@pytest.fixture(scope="module")
def untrained_policy(tmp_path_factory):
    from mjx_grasp import export
    from mjx_grasp.agents import MultiAgentTD3
    from mjx_grasp.config import to_dict

    cfg = TrainConfig()
    actor = MultiAgentTD3(cfg.agent).init(jax.random.PRNGKey(0)).actor
    run = tmp_path_factory.mktemp("run")
    return export.write_policy(run / "best_policy.npz", actor, to_dict(cfg), {"score": 0.0})


def test_pick_place_command_line_writes_results_plots_and_video(untrained_policy, tmp_path, capsys, rendering):
    video = tmp_path / "replay.mp4"
    plots = tmp_path / "plots"
    has_gl = rendering
    base = ["pick-place", str(untrained_policy), "--object", "wood", "--episodes", "2", "--seed", "4", "--json"]
    media = ["--plots", str(plots)] + (["--video", str(video), "--video-size", "96", "64"] if has_gl else [])
    assert eval_cli.main(base + media) == 0
    lines = [json.loads(x) for x in capsys.readouterr().out.strip().splitlines()]
    summary = lines[-1]
    assert [x["episode"] for x in lines[:-1]] == [0, 1]
    assert summary["episodes"] == 2 and set(summary["by_class"]) == {"wood"}
    assert summary["success_rate"] == 0.0  # random actors never hold the pre-grasp point
    assert summary["failures"] == {"reach_timeout": 2}
    assert sorted(p.name for p in plots.iterdir()) == ["wood_episode0_joints.png", "wood_episode0_tcp.png"]
    if has_gl:
        assert video.stat().st_size > 1000
    # the same seed gives the same episodes
    assert eval_cli.main(base) == 0
    again = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert again == summary


def test_video_frames_show_the_arms_links_and_fingers(tmp_path, needs_rendering):
    import mujoco

    from mjx_grasp import scene
    from mjx_grasp.media import VideoRecorder

    m = scene.load_model()
    d = mujoco.MjData(m)
    mujoco.mj_resetDataKeyframe(m, d, 0)
    mujoco.mj_forward(m, d)
    rec = VideoRecorder(tmp_path / "v.mp4", width=160, height=120)
    rec(m, d)
    with mujoco.Renderer(m, 120, 160) as plain:  # the default groups: visual cylinders only
        plain.update_scene(d, camera="overview")
        without_links = plain.render()
    changed = np.any(rec.frames[0] != without_links, axis=-1).mean()
    assert changed > 0.01, changed  # the capsule links and finger boxes cover part of the view
    assert rec.close() == tmp_path / "v.mp4"


def test_replay_refuses_a_bad_policy(tmp_path, capsys):
    bad = tmp_path / "policy.npz"
    bad.write_bytes(b"not a policy")
    assert eval_cli.main(["replay", str(bad), "--episodes", "1"]) == 2
    assert "error:" in capsys.readouterr().err
    assert eval_cli.main(["replay", "--episodes", "1"]) == 2


class _Recorder:
    """A policy that holds still and keeps what it was shown."""

    step_size = 0.1

    def __init__(self) -> None:
        self.seen: list[tuple[int, np.ndarray]] = []

    def act(self, agent: int, obs: np.ndarray) -> np.ndarray:
        self.seen.append((agent, np.array(obs)))
        return np.zeros(6, np.float32)


def test_the_replay_reach_observes_the_target_through_the_camera_error():
    """Raw, each frame carries the camera's error; through the controller's camera filter the
    policy sees the running mean of the same frames."""
    task, _ = pick_place.sample_pick_place_task(np.random.default_rng(5), "wood")
    errors = {}
    for filtered in (False, True):
        env = dataclasses.replace(ENV, estimator=EstimatorConfig(filter_camera=filtered, predict_latency=False))
        world = pick_place.PickPlaceWorld(task, env=env)
        tcp = world.data.site_xpos[world.index.tcp_site].copy()  # the arms hold their home pose throughout
        policy = _Recorder()
        reached, _ = pick_place.Episode(world, policy, SEQ, rng=np.random.default_rng(1), obs_noise=0.01).reach()
        assert not reached
        arm = task.arms[0]
        errors[filtered] = np.array([o[18:21] for a, o in policy.seen if a == arm]) - (task.pregrasp[arm] - tcp[arm])
    err = errors[False]
    assert len(err) == ENV.episode_length
    assert abs(err.std() - 0.01) < 0.001 and np.abs(err.mean(0)).max() < 0.002
    frames = np.arange(1, len(err) + 1)[:, None]
    # (to the servos' micrometres of sway about the held pose, which the errors are taken against)
    np.testing.assert_allclose(errors[True], np.cumsum(err, axis=0) / frames, atol=1e-5)


def test_the_replay_oracle_reaches_and_holds_without_the_policy():
    """``--reach oracle``: the ceiling's controller through the replay's reach step holds both
    of a rod's grasp points as soon as it is there (50 steps plus the move), and is never asked
    the policy (which would record what it was shown)."""
    task, _ = pick_place.sample_pick_place_task(np.random.default_rng(8), "rod")
    policy = _Recorder()
    reached, steps = pick_place.Episode(pick_place.PickPlaceWorld(task), policy, SEQ,
                                        rng=np.random.default_rng(2)).reach(oracle=True)
    assert reached and ENV.reward.done_hold_steps < steps < ENV.reward.done_hold_steps + 25
    assert policy.seen == []


def test_the_replay_reach_judges_by_the_configured_completion_rule():
    """Under noise 0.1 the same reach (same random numbers: the runs agree until one ends)
    completes under ``count`` (Eq. 19) no later than under ``hold``, which it may never meet."""
    task, _ = pick_place.sample_pick_place_task(np.random.default_rng(5), "wood")
    out = {}
    for rule in ("hold", "count"):
        env = dataclasses.replace(ENV, reward=dataclasses.replace(ENV.reward, completion_rule=rule))
        out[rule] = pick_place.Episode(pick_place.PickPlaceWorld(task, env=env), _Recorder(), SEQ, noise=0.1,
                                       rng=np.random.default_rng(4)).reach(oracle=True)
    (held, hold_steps), (counted, count_steps) = out["hold"], out["count"]
    assert counted and count_steps >= ENV.reward.done_hold_steps
    assert not held or count_steps <= hold_steps  # 50 steps in a row, at noise 0.1, come later if at all


# ----------------------------------------------------------------------- cycle time -----
def test_the_time_law_is_the_trapezoid_and_keeps_its_limits():
    speed, accel = math.pi, 8.0
    for length in (2.0, 0.1):  # long enough to cruise; too short (triangular)
        s = np.linspace(0.0, length, 4001)
        t = pick_place.time_law(s, speed, accel)
        cruise = length >= speed**2 / accel
        total = length / speed + speed / accel if cruise else 2 * math.sqrt(length / accel)
        assert t[0] == 0.0 and t[-1] == pytest.approx(total, rel=1e-9)
        assert np.interp(total / 2, t, s) == pytest.approx(length / 2, rel=1e-6)  # symmetric
        v = np.diff(s) / np.diff(t)  # the mean speed of each interval, at its midpoint in time
        assert v.max() <= speed * (1 + 1e-6)
        mid = (t[1:] + t[:-1]) / 2
        assert np.abs(np.diff(v) / np.diff(mid)).max() <= accel * (1 + 1e-3)
    assert pick_place.time_law(np.zeros(3), speed, accel).tolist() == [0.0, 0.0, 0.0]


@pytest.mark.parametrize("kind", ["gangue", "rod"])
def test_scripted_steps_keep_the_joint_carry_and_finger_limits(kind):
    task, plan = pick_place.sample_pick_place_task(np.random.default_rng(4), kind)
    q = np.concatenate([pick_place.PickPlaceWorld(task).home_q[None], plan.q])
    joint_speed = np.abs(np.diff(q, axis=0)).max(axis=(1, 2)) / plan.duration
    assert joint_speed.max() <= SEQ.script_joint_speed * (1 + 1e-9)
    assert plan.duration.min() >= SEQ.script_min_step
    carried = np.isin(plan.phase, [pick_place.PHASES.index(p) for p in pick_place.CARRY_PHASES])
    tcp_speed = np.linalg.norm(np.diff(plan.tcp[:, list(task.arms)], axis=0), axis=-1).max(axis=1) / plan.duration[1:]
    assert tcp_speed[carried[1:]].max() <= SEQ.carry_speed * (1 + 1e-9)
    assert tcp_speed[carried[1:]].max() > 0.5 * SEQ.carry_speed  # the carry limit is what binds the transfer
    f = np.concatenate([np.full((1, 2), pick_place.FINGERS_OPEN), plan.fingers])
    start = f[:-1].copy()  # where the fingers stand at each step's start: at the release, on the object
    start[np.flatnonzero(plan.phase == pick_place.PHASES.index("release"))[0], list(task.arms)] = \
        pick_place.plan.finger_openings(task, SEQ)[0]
    assert (np.abs(f[1:] - start).max(axis=1) / plan.duration).max() <= SEQ.finger_speed * (1 + 1e-9)


def test_the_release_opens_the_fingers_only_a_little_off_the_object(wood_run, rod_run):
    for result, world in (wood_run, rod_run):
        task, plan = world.task, PLANS[world]
        arms = list(task.arms)
        held, around = pick_place.plan.finger_openings(task, SEQ)
        extents = np.sort(task.target.obj.mbb.extents)
        if task.dual:  # across a rod: its thickness
            assert extents[0] - 2e-3 <= 2 * held <= extents[1] + 2e-3
        assert around == pytest.approx(min(pick_place.FINGERS_OPEN, held + SEQ.finger_gap))
        descend = plan.fingers[plan.phase == pick_place.PHASES.index("descend")][:, arms]
        assert np.all(descend == pick_place.FINGERS_OPEN)  # wide open on the way down
        release = plan.fingers[plan.phase == pick_place.PHASES.index("release")][:, arms]
        assert release[-1] == pytest.approx(around) and release[0].min() > held
        # measured at the end: the fingers stand open by the gap off the object (they opened
        # from where they held it), and the object is down and out of them
        assert result.success, result.summary()
        opened = world.data.qpos[world.index.finger_qpos[arms]]
        assert np.abs(opened - around).max() < 2e-3
        assert not world.holding(world.data, task.arms)


def test_a_carry_planned_at_the_grip_is_tried_at_every_landing_and_turn_then_higher(wood_run):
    _, world = wood_run
    plan = PLANS[world]
    q_grip = plan.q[plan.attached_from - 1]
    grasp = np.array([world.tcp_of(a, q_grip[a]) for a in range(2)])
    options = list(pick_place.carry_options(world, grasp, SEQ))
    turns = pick_place.transfer_turns(world, grasp)
    assert len(options) == 2 * len(SEQ.landing_offsets) * len(turns)
    assert options[0] == (SEQ.lift_height, 0.0, turns[0])  # the usual carry first
    assert {o[0] for o in options[len(options) // 2:]} == {SEQ.high_lift_height}  # the high lift last
    for lift in (SEQ.lift_height, SEQ.high_lift_height):
        carry = pick_place.plan.make_carry_plan(world, q_grip.copy(), SEQ, lift=lift)
        top = carry.tcp[carry.phase == pick_place.PHASES.index("lift")][-1, world.task.arms[0], 2]
        assert top - grasp[world.task.arms[0], 2] == pytest.approx(lift, abs=1e-6)


@pytest.mark.parametrize("seed, separation, crossing_y", [(5, 0.5, -0.1), (4, 0.6, 0.0)])
def test_a_rod_gripped_off_the_middle_crosses_as_near_its_side_as_both_arms_reach(seed, separation, crossing_y):
    from mjx_grasp.pick_place.task import shift_task

    task, _ = pick_place.sample_pick_place_task(np.random.default_rng(seed), "rod")
    assert np.linalg.norm(task.grasp[1, :2] - task.grasp[0, :2]) == pytest.approx(separation)
    shift_task(task, np.array([0.0, -0.115 - task.grasp[:, 1].mean(), 0.0]))  # gripped 0.115 m toward arm 1
    world = pick_place.PickPlaceWorld(task)
    q = world.home_q.copy()
    for a in (0, 1):
        q[a], ok = kinematics.ik_near(task.grasp[a] - world.bases[a], world.home_q[a])
        assert ok
    carry = pick_place.plan.make_carry_plan(world, q, SEQ)
    transfer = carry.tcp[carry.phase == pick_place.PHASES.index("transfer")]
    over_bases = np.argmin(np.abs(transfer[:, :, 0].mean(axis=1)))  # where the rod passes the bases' line
    # moved only to the sampler's range (0.1 m off the middle) where both TCPs keep a tool-down
    # pose there; a wider grip would pass arm 1's TCP too near its base: through the middle
    assert transfer[over_bases, :, 1].mean() == pytest.approx(crossing_y, abs=1e-3)
    assert np.ptp(np.linalg.norm(transfer[:, 1] - transfer[:, 0], axis=-1)) < 1e-6  # lock step throughout


def test_a_one_arm_transfer_turns_the_shorter_way_unless_that_way_is_not_clear():
    rng = np.random.default_rng(21)
    seen = set()
    for _ in range(40):
        task, plan = pick_place.sample_pick_place_task(rng, "gangue")
        world = pick_place.PickPlaceWorld(task)
        a = task.arms[0]
        tcp = plan.tcp[plan.phase == pick_place.PHASES.index("transfer"), a] - world.bases[a]
        azimuth = np.unwrap(np.arctan2(tcp[:, 1], tcp[:, 0]))
        swing = azimuth[-1] - azimuth[0]  # the transfer's base turn, from the planned TCP path
        shorter = pick_place.make_plan(world, world.home_q.copy(), SEQ, turn="shorter")
        if task.transfer_turn == "shorter":
            assert abs(swing) <= math.pi
        else:  # the shorter way was planned and swept first, and would touch something
            assert shorter is None or not pick_place.plan_is_clear(world, shorter)
            assert swing * (1 if a == 1 else -1) > 0  # away from the other arm: arm 1 clockwise
        seen.add(task.transfer_turn)
        if seen == set(pick_place.TURNS):
            break
    assert seen == set(pick_place.TURNS)


def test_the_scripted_phases_take_their_planned_time_and_stay_near_the_speed_limit(wood_run):
    result, world = wood_run
    log = result.log.arrays()
    scripted = log["phase"] > pick_place.PHASES.index("reach")
    dt = np.diff(log["time"])[scripted[1:]]
    measured = np.abs(np.diff(log["q"], axis=0)).max(axis=(1, 2))[scripted[1:]] / dt
    assert measured.max() <= 1.1 * SEQ.script_joint_speed  # the servos follow the set-points closely
    # each scripted step lasts what the plan's time law gave it (to the physics step)
    plan = PLANS[world]
    ran = np.diff(log["time"])[scripted[1:]]
    gripped = int(np.sum(log["phase"][scripted] <= pick_place.PHASES.index("grip")))  # the grip ends once it holds
    planned = np.r_[plan.duration[:gripped], plan.duration[plan.attached_from:]]
    assert len(ran) == len(planned)
    assert np.abs(ran - planned).max() <= world.model.opt.timestep / 2 + 1e-9


class _SpinWrist:
    """A policy that asks only for wrist 3 at full speed (a command the controller ignores)."""

    step_size = 0.1

    def act(self, agent: int, obs: np.ndarray) -> np.ndarray:
        return np.array([0, 0, 0, 0, 0, 1.0], np.float32)


def test_the_reach_turns_wrist3_toward_the_grasp_yaw_not_as_the_policy_asks():
    task, _ = pick_place.sample_pick_place_task(np.random.default_rng(5), "wood")
    world = pick_place.PickPlaceWorld(task)
    home = world.home_q.copy()
    goal = pick_place.plan.grasp_wrist3_options(world, home)
    episode = pick_place.Episode(world, _SpinWrist(), SEQ)
    reached, _ = episode.reach()
    assert not reached  # the arms never move toward the target
    arm, idle = task.arms[0], 1 - task.arms[0]
    wrist = np.array(episode.log.q)[:, :, 5]
    step = np.abs(np.diff(np.r_[home[arm, 5], wrist[:, arm]]))
    assert step.max() <= SEQ.script_joint_speed * SEQ.script_min_step + 2e-3  # within each shortest step's time
    assert wrist[-1, arm] == pytest.approx(goal[arm][0], abs=2e-3)
    assert np.abs(wrist[:, idle] - home[idle, 5]).max() < 2e-3


def test_the_place_stops_lowering_once_the_object_touches_the_table():
    # a plan that would press the object 2 cm into the table: the guarded place releases it on touch
    deep = dataclasses.replace(SEQ, place_clearance=-0.02)
    task, _ = pick_place.sample_pick_place_task(np.random.default_rng(3), "wood")
    world = pick_place.PickPlaceWorld(task)
    plans = []
    result = pick_place.Episode(world, None, deep).run(reach="ik", plan_hook=lambda p: plans.append(p) or p)
    assert result.outcome == "success", result.summary()
    log = result.log.arrays()
    placed = np.flatnonzero(log["phase"] == pick_place.PHASES.index("place"))
    planned = np.sum(plans[0].phase == pick_place.PHASES.index("place"))
    assert len(placed) < planned  # the release came before the plan's lowest point
    assert result.max_slip < 0.02


def test_streamed_reach_steps_run_on_at_speed_within_the_cr5s_limits_and_stop_on_the_last_command():
    """``servo.Streamed``: a run of small commands (as a reach's policy steps) passed one after
    the other without stopping: the set-points go on from where the last step left them, at
    speed, never faster than the speed limit nor changing speed faster than the acceleration
    limit between physics steps; each step hands over once it must brake; the stop comes to
    rest exactly on the last command. It takes well under half the time of the same commands
    run at rest each step (``Setpoints``, the pick and place's reach). The other arm holds."""
    from mjx_grasp.pick_place.servo import Setpoints, Streamed

    dt, env = 0.002, EnvConfig()
    q0 = np.zeros((2, 6))
    direction = np.array([1.0, -0.6, 0.4, 0.2, 0.0, 0.3])
    commands = [q0.copy()]
    for k in range(1, 13):  # 0.08 rad steps of the first arm that shorten towards the end, as a reach's
        q = commands[-1].copy()
        q[0] += direction * 0.08 * min(1.0, (13 - k) / 4)
        commands.append(q)
    start, velocity = q0, np.zeros_like(q0)
    points, feeds, handed_over = [], [], []
    for q in commands[1:]:
        move = Streamed(start, velocity, q, [0], SEQ, dt, env.min_step_time)
        for n in range(1, move.substeps + 1):
            p, f = move.at(n)
            points.append(p.copy())
            feeds.append(f.reshape(2, 6).copy())
        handed_over.append(np.abs(move.end[1]).max())
        start, velocity = move.end
    stop = Streamed(start, velocity, commands[-1], [0], SEQ, dt, env.min_step_time, stop=True)
    for n in range(1, stop.ramp + 1):
        p, f = stop.at(n)
        points.append(p.copy())
        feeds.append(f.reshape(2, 6).copy())
    points, feeds = np.array(points), np.array(feeds)
    assert np.allclose(points[-1], commands[-1], atol=1e-9) and np.abs(feeds[-1]).max() < 1e-9
    assert np.allclose(points[:, 1], 0.0) and np.allclose(feeds[:, 1], 0.0)  # the other arm holds its command
    assert np.abs(feeds).max() <= SEQ.script_joint_speed + 1e-9
    assert np.abs(np.diff(feeds, axis=0)).max() <= SEQ.script_joint_accel * dt + 1e-9
    assert np.allclose(np.diff(points, axis=0)[:, 0], feeds[1:, 0] * dt, atol=1e-12)  # one path, no jumps
    assert min(handed_over[:8]) > 0.5  # in the middle of the run every step hands over at speed
    streamed = len(points) * dt
    at_rest = sum(Setpoints(a, b, env, SEQ, dt, 0.0, False).ramp for a, b in zip(commands, commands[1:])) * dt
    assert streamed < 0.5 * at_rest
