"""Conveyor operation: the stream's arrivals, the camera's detections against the truth on
rendered frames, the dispatcher's choices on hand-made queues, and short runs of the cell."""

import dataclasses
import json
import math
import os
import pathlib

import numpy as np
import pytest
from _rendering import require_rendering
from scipy import stats

import eval as eval_cli
from mjx_grasp import objects
from mjx_grasp.cell import dispatch
from mjx_grasp.cell.camera import back_project, box_of_points, min_area_rectangle, true_box
from mjx_grasp.cell.stream import Arrival, Stream, arrival_times, draw_kinds, draw_stream
from mjx_grasp.config import CameraConfig, CellConfig, ConfigError, EnvConfig, SceneConfig
from mjx_grasp.modes import Mode
from mjx_grasp.pick_place.task import lay_on_belt
from mjx_grasp.policy import load_policy
from mjx_grasp.rundir import load_trained

SCENE = SceneConfig()
CONVEYOR_POLICY = pathlib.Path(__file__).resolve().parent / "fixtures" / "conveyor_policy.npz"  # a trained conveyor policy
STEP = CellConfig().window_step


# ----------------------------------------------------------------------------- arrivals -----
def test_arrivals_are_a_poisson_stream_at_the_rate():
    rng = np.random.default_rng(0)
    rate, minutes = 6.0, 2000.0
    times = arrival_times(rng, rate, minutes)
    assert np.all(np.diff(times) > 0) and times[-1] < 60 * minutes
    # the count: Poisson with mean rate * minutes (12,000; sd 110)
    assert abs(len(times) - rate * minutes) < 4 * math.sqrt(rate * minutes)
    gaps = np.diff(np.r_[0.0, times])
    assert gaps.mean() == pytest.approx(60 / rate, rel=0.03)
    assert gaps.std() / gaps.mean() == pytest.approx(1.0, abs=0.04)  # exponential: the CV is 1
    assert stats.kstest(gaps, "expon", args=(0, 60 / rate)).pvalue > 0.01
    # counts per minute: Poisson, so variance = mean
    per_minute = np.bincount((times // 60).astype(int), minlength=int(minutes))
    assert per_minute.var() / per_minute.mean() == pytest.approx(1.0, abs=0.08)


def test_kinds_follow_the_mix():
    rng = np.random.default_rng(1)
    mix = (("gangue", 3.0), ("rod", 1.0), ("wood", 0.0))
    kinds = draw_kinds(rng, 20_000, mix)
    counts = [kinds.count(k) for k in ("gangue", "rod", "wood")]
    assert counts[2] == 0
    assert stats.chisquare(counts[:2], [15_000, 5_000]).pvalue > 0.01


def test_a_stream_lands_its_objects_on_the_belt_clear_of_each_other_and_of_the_coal():
    cell = CellConfig(rate=20.0, minutes=2.0)
    stream = draw_stream(np.random.default_rng(2), cell, SCENE, EnvConfig())
    assert len(stream.arrivals) > 20
    v = cell.belt_speed
    boxes = []
    for a in stream.arrivals:
        lo, hi = a.placed.aabb()
        assert a.placed.pos[1] == pytest.approx(cell.feed_y)  # at the feed line when it lands
        assert lo[0] >= SCENE.belt_x[0] and hi[0] <= SCENE.belt_x[1]
        assert lo[2] == pytest.approx(SCENE.belt_top, abs=1e-9)  # lying on the belt
        boxes.append((lo - [0, v * a.time, 0], hi - [0, v * a.time, 0]))  # in the slab's frame
    for i, (lo, hi) in enumerate(boxes):  # no two overlap where they lie on the slab
        for lo2, hi2 in boxes[i + 1: i + 5]:
            assert not (np.all(lo[:2] <= hi2[:2]) and np.all(hi[:2] >= lo2[:2]))
        for lump in stream.coal:
            clo, chi = lump.placed.aabb()
            assert not (np.all(clo[:2] <= hi[:2] + cell.coal_clearance - 1e-9)
                        and np.all(chi[:2] >= lo[:2] - cell.coal_clearance + 1e-9))
    assert stream.horizon >= 60 * cell.minutes + (cell.exit_y - cell.feed_y) / v


def test_cell_config_refuses_bad_values():
    for bad, message in [(dict(belt_speed=0.0), "belt_speed"), (dict(rate=-1.0), "rate"),
                         (dict(mix=(("coal", 1.0),)), "unknown kind"), (dict(mix=(("rod", 1.0), ("rod", 2.0))), "twice"),
                         (dict(camera=CameraConfig(fps=0.0)), "fps"), (dict(dispatch_period=0.0), "dispatch_period"),
                         (dict(plan_jobs=0), "plan_jobs"), (dict(return_steps=0), "return_steps"),
                         (dict(fell_below=-0.01), "fell_below"),
                         (dict(camera=CameraConfig(top_percentile=101.0)), "top_percentile"),
                         (dict(streamed_reach_s=(0.8,)), "streamed_reach_s"), (dict(blend_belt_speed=-0.1), "blend_belt")]:
        with pytest.raises(ConfigError, match=message):
            CellConfig(**bad).validate()


def test_carries_into_the_bins_are_blended_only_on_a_slow_belt():
    assert CellConfig().blends and CellConfig(belt_speed=0.1).blends
    assert not CellConfig(belt_speed=0.3).blends and not CellConfig(blend_carry=False).blends
    assert CellConfig(belt_speed=0.3, blend_belt_speed=0.3).blends


# ------------------------------------------------------------------------------- camera -----
def test_the_minimum_area_rectangle_of_a_turned_rectangle_is_itself():
    rng = np.random.default_rng(3)
    yaw, centre, size = 0.6, np.array([0.7, -0.2]), (0.3, 0.08)
    u, w = np.array([math.cos(yaw), math.sin(yaw)]), np.array([-math.sin(yaw), math.cos(yaw)])
    corners = np.array([centre + s * size[0] / 2 * u + t * size[1] / 2 * w for s in (-1, 1) for t in (-1, 1)])
    inside = centre + rng.uniform(-0.5, 0.5, (200, 1)) * size[0] * u + rng.uniform(-0.5, 0.5, (200, 1)) * size[1] * w
    c, long_side, short_side, found = min_area_rectangle(np.r_[corners, inside])
    np.testing.assert_allclose(c, centre, atol=1e-9)
    assert (long_side, short_side) == pytest.approx(size, abs=1e-9)
    assert found == pytest.approx(yaw, abs=1e-9)


def test_back_projection_inverts_the_pinhole_camera():
    cfg = CameraConfig()
    cam_pos = np.array(cfg.pos)
    cam_mat = np.array([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])  # xyaxes (0,1,0), (-1,0,0)
    world = np.array([[0.5, -0.3, -0.22], [0.8, 0.9, -0.1]])
    local = (world - cam_pos) @ cam_mat  # into the camera's frame
    depth = -local[:, 2]
    f = 0.5 * cfg.height / math.tan(math.radians(cfg.fovy) / 2)
    cols = local[:, 0] / depth * f + cfg.width / 2 - 0.5
    rows = -local[:, 1] / depth * f + cfg.height / 2 - 0.5
    np.testing.assert_allclose(back_project(rows, cols, depth, cam_pos, cam_mat, cfg), world, atol=1e-12)


@pytest.fixture(scope="module")
def still_scene():
    """Three objects lying still on a stopped stretch of the cell's belt, the arms at home
    (clear of the grippers, which hang over the belt at x = 0.65 m)."""
    require_rendering()
    from mjx_grasp.cell.camera import Camera
    from mjx_grasp.cell.cell_world import CellWorld

    rng = np.random.default_rng(5)
    placed = [lay_on_belt(objects.make_gangue(rng), np.array([0.55, -0.9]), 0.3, SCENE.belt_top),
              lay_on_belt(objects.make_wood(rng), np.array([0.5, -0.3]), -1.0, SCENE.belt_top),
              lay_on_belt(objects.make_rod(rng), np.array([0.82, 0.0]), math.pi / 2 + 0.1, SCENE.belt_top)]
    stream = Stream(arrivals=[Arrival(index=i, time=0.0, placed=p) for i, p in enumerate(placed)], coal_meshes=[],
                    coal=[], horizon=1.0)
    world = CellWorld(stream, CellConfig(), SCENE, EnvConfig())
    for i in range(len(placed)):
        world.feed(i)
    world.data.qvel[:] = 0.0  # held still: the belt's drive is not stepped here
    import mujoco

    mujoco.mj_forward(world.model, world.data)
    camera = Camera(world.model, CameraConfig(depth_noise=0.0), SCENE, world.geoms, world.arm_geoms,
                    np.random.default_rng(0))
    yield world, camera, placed
    camera.close()


def test_the_camera_sees_the_belt_at_its_height(still_scene):
    world, camera, _ = still_scene
    depth, ids = camera.render(world.data)
    belt = np.isin(ids, [g for g in range(world.model.ngeom) if world.model.geom(g).name.startswith("belt")])
    rows, cols = np.nonzero(belt)
    cam = camera.cam
    points = back_project(rows, cols, depth[rows, cols], world.data.cam_xpos[cam], world.data.cam_xmat[cam].reshape(3, 3),
                          camera.cfg)
    assert len(points) > 10_000
    np.testing.assert_allclose(points[:, 2], SCENE.belt_top, atol=2e-3)  # the slab's top, back-projected
    assert points[:, 0].min() >= SCENE.belt_x[0] - 5e-3 and points[:, 0].max() <= SCENE.belt_x[1] + 5e-3


def test_one_render_gives_the_depth_and_segmentation_of_mujocos_two(still_scene):
    """The camera reads depth and segmentation off one pass; MuJoCo's Renderer draws each in
    its own pass (both in segmentation mode). The images must be the same, pixel for pixel."""
    import mujoco

    world, camera, _ = still_scene
    depth, ids = camera.render(world.data)
    reference = mujoco.Renderer(world.model, camera.cfg.height, camera.cfg.width)
    try:
        reference.enable_depth_rendering()
        reference.update_scene(world.data, camera=camera.cam)
        depth_ref = reference.render().astype(float)
        reference.enable_segmentation_rendering()
        reference.update_scene(world.data, camera=camera.cam)
        seg = reference.render()
    finally:
        reference.close()
    ids_ref = np.where(seg[..., 1] == int(mujoco.mjtObj.mjOBJ_GEOM), seg[..., 0], -1)
    assert len(np.unique(ids_ref)) > 5  # the belt, the objects, the platform, the grippers
    np.testing.assert_array_equal(ids, ids_ref)
    np.testing.assert_array_equal(depth, depth_ref)


def test_detections_match_the_true_boxes_and_classes(still_scene):
    world, camera, placed = still_scene
    found = {world.geoms.tolist().index(d.geom): d for d in camera.detect(world.data)}
    assert sorted(found) == [0, 1, 2] and all(d.complete for d in found.values())
    for i, p in enumerate(placed):
        d = found[i]
        centre, yaw, extents = true_box(p.obj, p.pos, p.rot, SCENE.belt_top, camera.cfg.top_percentile)
        assert np.linalg.norm(d.centre[:2] - centre[:2]) < 6e-3  # a few pixels of 4 mm
        assert abs(2 * (d.centre[2] - SCENE.belt_top) - 2 * (centre[2] - SCENE.belt_top)) < 6e-3
        assert d.mode == p.obj.grasp
    rod = found[2]
    assert rod.mode == Mode.DUAL and rod.shape == objects.Shape.ROD
    assert abs(((rod.yaw - (math.pi / 2 + 0.1)) + math.pi / 2) % math.pi - math.pi / 2) < math.radians(1.0)
    assert found[0].mode == Mode.SINGLE


def test_an_object_under_an_arm_is_not_a_complete_view(still_scene):
    world, camera, placed = still_scene
    import mujoco

    d = world.data
    saved = d.qpos.copy()
    try:  # arm 1's gripper on the line of sight from the gangue to the camera, 25 cm up
        from mjx_grasp import kinematics

        ray = np.array(camera.cfg.pos) - placed[0].pos
        q, ok = kinematics.tool_down_ik(placed[0].pos + ray * 0.25 / ray[2] - np.array(SCENE.arm_bases[0]))
        assert ok
        d.qpos[world.index.arm_qpos[0]] = q
        mujoco.mj_forward(world.model, d)
        seen = {world.geoms.tolist().index(x.geom): x for x in camera.detect(d)}
        assert 0 not in seen or not seen[0].complete
        assert seen[1].complete and seen[2].complete
    finally:
        d.qpos[:] = saved
        mujoco.mj_forward(world.model, d)


def test_box_of_points_stands_on_the_belt():
    pts = np.array([[0, 0, -0.12], [0.2, 0, -0.12], [0.2, 0.05, -0.12], [0, 0.05, -0.12]], float)
    centre, yaw, extents = box_of_points(pts, -0.22, CameraConfig().top_percentile)
    np.testing.assert_allclose(centre, [0.1, 0.025, -0.17], atol=1e-12)
    np.testing.assert_allclose(extents, [0.2, 0.1, 0.05], atol=1e-12)
    assert yaw == pytest.approx(0.0)


@pytest.mark.parametrize("height", [0.045, 0.065, 0.09])  # under, between and over the footprint's sides
def test_the_planned_box_stands_as_the_camera_saw_it(height):
    """A lump seen 80 x 60 mm across at 30 degrees of yaw, ``height`` tall: the planner's box
    keeps that footprint along that yaw and that top, whichever of its extents the height is
    (laid on its largest face, a box taller than 60 mm would be planned lower than seen)."""
    from mjx_grasp.cell.camera import Detection
    from mjx_grasp.cell.perception import detected_placed

    yaw, top = 0.5236, SCENE.belt_top
    det = Detection(geom=0, time=0.0, centre=np.array([0.6, -0.4, top + height / 2]), yaw=yaw,
                    extents=np.sort([0.08, 0.06, height])[::-1], pixels=300, complete=True)
    placed = detected_placed(det, top)
    v = objects.posed(placed.obj.mesh.vertices, placed.rot, placed.pos)
    assert v[:, 2].min() == pytest.approx(top) and v[:, 2].max() == pytest.approx(top + height)
    along = v[:, :2] @ np.array([math.cos(yaw), math.sin(yaw)])
    across = v[:, :2] @ np.array([-math.sin(yaw), math.cos(yaw)])
    assert np.ptp(along) == pytest.approx(0.08) and np.ptp(across) == pytest.approx(0.06)
    np.testing.assert_allclose(v.mean(axis=0)[:2], [0.6, -0.4], atol=1e-12)
    assert placed.obj.grasp == det.mode and placed.yaw == yaw
    np.testing.assert_allclose(placed.obj.mbb.extents, det.extents)


# --------------------------------------------------------------------------- dispatcher -----
CELL = CellConfig(reach_lead=2.0, rod_reach_lead=4.0, placement="table", block_busy=11.0, rod_busy=14.0)


def _c(key: int, arms: tuple[int, ...], opens: float, closes: float) -> dispatch.Candidate:
    return dispatch.Candidate(key=key, arms=arms, window=dispatch.Window(opens, closes))


def test_an_object_about_to_leave_goes_first():
    queue = [_c(1, (0,), 0.0, 12.0), _c(2, (0,), 0.0, 5.0), _c(3, (0,), 0.0, 8.0)]
    assert dispatch.choose(queue, (0,), now=1.0, cell=CELL) == [(2, (0,))]


def test_a_block_whose_window_has_too_little_left_is_not_started():
    queue = [_c(1, (0,), 0.0, 2.5), _c(2, (0,), 4.0, 9.0)]  # 1.5 s left < reach_lead; the other not open yet
    assert dispatch.choose(queue, (0,), now=1.0, cell=CELL) == []


def test_a_job_starts_only_with_room_for_one_late_meeting():
    """An object that comes before its arms hold its meeting points is met again
    ``meet_again`` later: a job starts only while its grip, a lead after the start, and one
    such late meeting still fit its window."""
    job = _c(1, (0,), 0.0, 3.4)  # started now (1.0): the grip by 3.0, a late meeting's by 3.5
    assert dispatch.last_start(job, CELL) == pytest.approx(3.4 - CELL.reach_lead - CELL.meet_again)
    assert dispatch.choose([job], (0,), now=1.0, cell=CELL) == []
    assert dispatch.choose([job], (0,), now=1.0, cell=dataclasses.replace(CELL, meet_again=None)) == [(1, (0,))]
    # on a belt too fast to meet an object again (it would travel past meet_again_reach) the arms track it: no room kept
    assert CELL.late_meeting_s == CELL.meet_again and dataclasses.replace(CELL, belt_speed=0.3).late_meeting_s is None
    assert dispatch.last_start(job, dataclasses.replace(CELL, belt_speed=0.3)) == pytest.approx(3.4 - CELL.reach_lead)


def test_the_dispatcher_expects_an_arm_back_when_its_planned_motion_says():
    """With a predicted carry and way home (``Candidate.work``) an arm is expected back that
    long after its grip: a lead after the start, or the window's earliest grip where the arm
    would wait for the object at the meeting point, never earlier for a later start; without
    a prediction, or with constants asked for, the constant busy time holds; and the schedule
    starts the arm's next job when its expected return comes."""
    cell = CellConfig(placement="chute", reach_lead=2.0)
    job = dispatch.Candidate(key=1, arms=(0,), window=dispatch.Window(0.0, 20.0, meets=3.0), work=2.5, grips_from=4.4)
    assert dispatch.free_at(job, 1.0, cell) == pytest.approx(4.4 + 2.5)  # it waits for the object
    assert dispatch.free_at(job, 5.0, cell) == pytest.approx(5.0 + 2.0 + 2.5)
    assert np.all(np.diff([dispatch.free_at(job, t, cell) for t in np.linspace(0.0, 15.0, 61)]) >= 0)
    assert dispatch.free_at(_c(1, (0,), 0.0, 20.0), 1.0, cell) == pytest.approx(1.0 + cell.block_busy_s)
    assert dispatch.free_at(job, 1.0, cell.with_busy(6.0, 7.0)) == pytest.approx(7.0)
    taken = dispatch.schedule([1, 2], {1: [job], 2: [_c(2, (0,), 0.0, 30.0)]}, {0: 1.0, 1: 1.0}, cell)
    assert taken == [(1, (0,), 1.0), (2, (0,), pytest.approx(6.9))]


def test_an_arm_left_over_its_bin_sets_off_from_there_or_after_its_way_home():
    """A block's pick with a predicted carry and way home (``Candidate.home``) frees its arm at
    the release over the bin (``chain_picks``): its next job starts from there if it can start
    within a dispatch period, else only once the arm is home; a rod's pick, or constants asked
    for, or ``chain_picks`` off, frees it at home. The capacity search follows the same rule
    and stays exact against brute force."""
    from mjx_grasp.cell import capacity

    cell = CellConfig(placement="chute", reach_lead=2.0, rod_reach_lead=3.0)
    job = dispatch.Candidate(key=1, arms=(0,), window=dispatch.Window(0.0, 20.0), work=2.0, home=0.7)
    rod = dataclasses.replace(job, arms=(0, 1))
    assert dispatch.ends_at_bin(job, cell) and not dispatch.ends_at_bin(rod, cell)
    assert dispatch.free_at(job, 1.0, cell) == pytest.approx(1.0 + 2.0 + 2.0)  # free at the release
    assert dispatch.free_at(rod, 1.0, cell) == pytest.approx(1.0 + 3.0 + 2.0 + 0.7)
    off = dataclasses.replace(cell, chain_picks=False)
    assert not dispatch.ends_at_bin(job, off) and dispatch.free_at(job, 1.0, off) == pytest.approx(5.7)
    assert not dispatch.ends_at_bin(job, cell.with_busy(6.0, 7.0))
    ready, at_bin = {0: 5.0, 1: 0.0}, {0: 0.7}
    soon = dispatch.Candidate(key=2, arms=(0,), window=dispatch.Window(5.05, 20.0))
    later = dispatch.Candidate(key=3, arms=(0,), window=dispatch.Window(5.3, 20.0))
    assert dispatch.earliest_start(soon, ready, at_bin, cell) == pytest.approx(5.05)  # from over the bin
    assert dispatch.earliest_start(later, ready, at_bin, cell) == pytest.approx(5.7)  # home first
    assert dispatch.earliest_start(later, ready, {}, cell) == pytest.approx(5.3)
    both = dispatch.Candidate(key=4, arms=(0, 1), window=dispatch.Window(0.0, 20.0))
    assert dispatch.earliest_start(both, {0: 5.0, 1: 5.3}, at_bin, cell) == pytest.approx(5.7)  # waits for arm 2
    # in the schedule: the second block right at the first's release, the third after the way home
    second = dispatch.Candidate(key=2, arms=(0,), window=dispatch.Window(5.0, 30.0), work=2.0, home=0.7)
    third = dispatch.Candidate(key=3, arms=(0,), window=dispatch.Window(9.5, 30.0))
    taken = dispatch.schedule([1, 2, 3], {1: [job], 2: [second], 3: [third]}, {0: 1.0, 1: 1.0}, cell)
    assert taken == [(1, (0,), 1.0), (2, (0,), pytest.approx(5.0)), (3, (0,), pytest.approx(9.7))]
    rng = np.random.default_rng(11)
    for _ in range(25):
        windows = {}
        for key in range(5):
            opens = float(rng.uniform(0.0, 20.0))
            arms = (0, 1) if rng.random() < 0.3 else (int(rng.integers(2)),)
            windows[key] = [dispatch.Candidate(key=key, arms=arms,
                                               window=dispatch.Window(opens, opens + float(rng.uniform(4.0, 10.0))),
                                               work=float(rng.uniform(1.0, 3.0)), home=float(rng.uniform(0.3, 1.5)))]
        assert capacity.best_schedule(windows, cell).most == _most_by_brute_force(windows, cell)


def test_a_rod_takes_both_arms_and_blocks_wait_for_it():
    rod = _c(7, (0, 1), 0.0, 9.0)
    later_block = _c(1, (0,), 0.0, 15.0)
    assert dispatch.choose([later_block, rod], (0, 1), now=1.0, cell=CELL) == [(7, (0, 1))]
    # the other arm home in a second: the rod waits for it, and a block that would keep this
    # arm busy through the rod's window must not start
    soon = {1: 2.0}
    assert dispatch.choose([later_block, rod], (0,), now=1.0, cell=CELL, busy_until=soon) == []
    # the other arm busy past the rod's window: the rod is lost anyway, so the block goes
    assert dispatch.choose([later_block, rod], (0,), now=1.0, cell=CELL, busy_until={1: 20.0}) == [(1, (0,))]
    # a rod still far upstream (both arms are free again before its window) reserves nothing
    far_rod = _c(7, (0, 1), 20.0, 26.0)
    assert dispatch.choose([later_block, far_rod], (0,), now=1.0, cell=CELL, busy_until=soon) == [(1, (0,))]
    # a block more urgent than the rod goes first
    urgent = _c(2, (0,), 0.0, 6.0)
    assert dispatch.choose([urgent, rod], (0,), now=1.0, cell=CELL, busy_until=soon) == [(2, (0,))]
    # a rod's pick takes longer to its grip than a block's: a window a block could still use is too short for it
    assert dispatch.choose([_c(8, (0, 1), 0.0, 4.5)], (0, 1), now=1.0, cell=CELL) == []
    assert dispatch.choose([_c(8, (0,), 0.0, 4.5)], (0, 1), now=1.0, cell=CELL) == [(8, (0,))]


def test_a_block_is_left_to_the_arm_that_can_still_take_it_after_a_rod():
    """A block in arm 1's area now and in arm 2's later, a rod coming into both: taking the
    block with arm 1 now would keep it busy through the rod's window (a greedy rule's choice);
    the plan starts the rod as it opens and leaves the block to arm 2 after it."""
    block = [_c(1, (0,), 0.0, 10.0), _c(1, (1,), 5.0, 25.0)]
    rod = _c(2, (0, 1), 2.0, 14.0)
    assert dispatch.choose([*block, rod], (0, 1), now=1.0, cell=CELL) == []  # nothing now: the rod opens at 2 s
    assert dispatch.choose([*block, rod], (0, 1), now=2.0, cell=CELL) == [(2, (0, 1))]
    taken = dispatch.schedule([2, 1], {1: block, 2: [rod]}, {0: 2.0, 1: 2.0}, CELL)
    assert taken == [(2, (0, 1), 2.0), (1, (1,), 2.0 + CELL.rod_busy)]
    # without the rod the block goes at once to the arm whose window it is in
    assert dispatch.choose(block, (0, 1), now=1.0, cell=CELL) == [(1, (0,))]


def test_free_arms_get_the_most_urgent_blocks_each():
    queue = [_c(1, (0,), 0.0, 10.0), _c(1, (1,), 8.0, 16.0), _c(2, (0,), 0.0, 6.0), _c(3, (1,), 0.0, 7.0)]
    assert sorted(dispatch.choose(queue, (0, 1), now=1.0, cell=CELL)) == [(2, (0,)), (3, (1,))]
    # one object never goes to two arms at once, even if both could take it now
    twice = [_c(4, (0,), 0.0, 10.0), _c(4, (1,), 0.0, 12.0)]
    assert len(dispatch.choose(twice, (0, 1), now=1.0, cell=CELL)) == 1
    # both could start it now: it goes to the arm whose window it has longer left (deeper in its area)
    assert dispatch.choose(twice, (0, 1), now=1.0, cell=CELL) == [(4, (1,))]
    assert dispatch.choose(twice[::-1], (0, 1), now=1.0, cell=CELL) == [(4, (1,))]
    # an arm that can start it sooner still goes first
    assert dispatch.choose(twice, (0,), now=1.0, cell=CELL, busy_until={1: 3.0}) == [(4, (0,))]


def test_clashing_blocks_are_not_worked_by_both_arms_at_once():
    """Two blocks side by side, one in each arm's window: if their arms would meet, the second
    starts only once the first's belt phase (its start to belt_clear after its grip) is over;
    blocks that do not clash go at once, and a clash with a pick already under way counts too."""
    queue = [_c(1, (0,), 0.0, 12.0), _c(2, (1,), 0.0, 20.0)]
    both = sorted(dispatch.choose(queue, (0, 1), now=1.0, cell=CELL))
    assert both == [(1, (0,)), (2, (1,))]  # no clash rule: both at once

    def clash(i: int, a: int, k: int, b: int) -> bool:
        return {i, k} == {1, 2}

    assert dispatch.choose(queue, (0, 1), now=1.0, cell=CELL, clash=clash) == [(1, (0,))]
    taken = dispatch.schedule([1, 2], {1: [queue[0]], 2: [queue[1]]}, {0: 1.0, 1: 1.0}, CELL, clash=clash)
    assert taken == [(1, (0,), 1.0), (2, (1,), 1.0 + CELL.reach_lead + CELL.belt_clear)]
    # arm 1 already on block 1 since t = 0.5: block 2 waits for it, an unrelated block does not
    running = ((1, (0,), 0.5),)
    assert dispatch.choose([queue[1]], (1,), now=1.0, cell=CELL, busy_until={0: 12.0}, running=running,
                           clash=clash) == []
    other = _c(3, (1,), 0.0, 20.0)
    assert dispatch.choose([other], (1,), now=1.0, cell=CELL, busy_until={0: 12.0}, running=running,
                           clash=clash) == [(3, (1,))]
    # a clashing block whose window would close before the first is off the belt is dropped
    short = _c(2, (1,), 0.0, 1.0 + CELL.reach_lead + 2.0)
    assert dispatch.schedule([1, 2], {1: [queue[0]], 2: [short]}, {0: 1.0, 1: 1.0}, CELL, clash=clash) == \
        [(1, (0,), 1.0)]


def _most_by_brute_force(windows: dict[int, list[dispatch.Candidate]], cell: CellConfig) -> int:
    """Every subset in every order, each job on every arm option, as early as it can start (an
    arm over its bin within a dispatch period of its release or after its way home)."""
    import itertools

    keys = list(windows)
    best = 0
    for n in range(1, len(keys) + 1):
        for subset in itertools.combinations(keys, n):
            for order in itertools.permutations(subset):
                for choice in itertools.product(*(windows[k] for k in order)):
                    ready, home, ok = [-math.inf, -math.inf], [None, None], True
                    for c in choice:
                        start = max([c.window.opens, *(ready[a] for a in c.arms)])
                        for _ in range(2):  # an arm over its bin: within a dispatch period, or once home
                            for a in c.arms:
                                if home[a] is not None and start > ready[a] + cell.dispatch_period + 1e-9:
                                    start = max(start, ready[a] + home[a])
                        if start > dispatch.last_start(c, cell):
                            ok = False
                            break
                        for a in c.arms:
                            ready[a] = dispatch.free_at(c, start, cell)
                            home[a] = c.home if dispatch.ends_at_bin(c, cell) else None
                    if ok:
                        best = max(best, n)
                        break
    return best


def test_the_capacity_bound_is_the_most_any_schedule_takes():
    """Against brute force over every subset, order and arm on random queues; and by hand: two
    rods a second apart, each holding both arms for rod_busy, can never both be taken."""
    from mjx_grasp.cell import capacity

    rng = np.random.default_rng(5)
    for _ in range(25):
        windows = {}
        for key in range(5):
            opens = float(rng.uniform(0.0, 30.0))
            if rng.random() < 0.4:
                windows[key] = [_c(key, (0, 1), opens, opens + float(rng.uniform(5.0, 14.0)))]
            else:
                windows[key] = [_c(key, (a,), opens + 6.0 * a, opens + 6.0 * a + float(rng.uniform(4.0, 12.0)))
                                for a in (0, 1) if rng.random() < 0.8] or [_c(key, (0,), opens, opens + 9.0)]
        bound = capacity.best_schedule(windows, CELL)
        assert bound.most == _most_by_brute_force(windows, CELL)
    rods = {1: [_c(1, (0, 1), 0.0, 12.0)], 2: [_c(2, (0, 1), 1.0, 13.0)]}
    assert capacity.best_schedule(rods, CELL).most == 1
    late = {1: [_c(1, (0, 1), 0.0, 12.0)], 2: [_c(2, (0, 1), 1.0, 6.5 + CELL.rod_busy + CELL.rod_reach_lead)]}
    assert capacity.best_schedule(late, CELL).most == 2  # the second rod's window outlasts the first pick
    blocks = {1: [_c(1, (0,), 0.0, 9.0)], 2: [_c(2, (1,), 0.0, 9.0)], 3: [_c(3, (0,), 0.0, 4.5)]}
    assert capacity.best_schedule(blocks, CELL) == capacity.Bound(jobs=3, most=2)


def test_a_window_is_when_the_belt_carries_the_point_through_the_arms_area():
    from mjx_grasp import reach

    v = 0.1
    point = np.array([[0.65, -1.0, SCENE.belt_top + 0.15], [0.0, 0.0, 0.0]])
    win = dispatch.window(point, (0,), at=2.0, speed=v, scene=SCENE, step=STEP)
    # independent check on a fine grid of times: inside exactly within [opens, closes]
    for t in np.arange(2.0, 25.0, 0.05):
        moved = point + np.array([0.0, v * (t - 2.0), 0.0])
        inside = bool(reach.in_reach_area(moved, SCENE, np)[0])
        if win.opens + 0.11 < t < win.closes - 0.11:
            assert inside
        elif t < win.opens - 0.11 or t > win.closes + 0.11:
            assert not inside
    assert win.opens == pytest.approx(2.0 + (SCENE.belt_y[0] + 1.0) / v, abs=0.11)  # enters at the belt's end
    # arm 1's tool-down workspace reaches over the belt's middle: the window closes past y = 0
    assert win.closes > 2.0 + 1.0 / v


def test_an_intercept_may_set_off_a_reach_before_its_points_come_into_reach():
    v, reach_s, approach = 0.1, 2.6, 1.4
    pregrasp = np.array([[0.65, -1.0, SCENE.belt_top + 0.15], [0.0, 0.0, 0.0]])
    grasp = pregrasp - np.array([0.0, 0.0, 0.12])
    each = [dispatch.window(p, (0,), at=2.0, speed=v, scene=SCENE, step=STEP) for p in (pregrasp, grasp)]
    win = dispatch.meeting_window((pregrasp, grasp), (0,), 2.0, v, SCENE, STEP, reach_s, approach)
    # the arms meet it once both points are in reach, and grip it before either leaves
    assert win.meets == max(w.opens for w in each) and win.closes == min(w.closes for w in each)
    assert win.opens == pytest.approx(win.meets - reach_s)  # a reach before the meeting, not before
    # set off at the window's start: they meet it as it comes into reach; later, a reach after setting off
    assert win.meeting_time(win.opens, reach_s) == pytest.approx(win.meets)
    assert win.meeting_time(win.opens - 1.0, reach_s) == pytest.approx(win.meets)  # (they would wait)
    assert win.meeting_time(win.meets + 1.0, reach_s) == pytest.approx(win.meets + 1.0 + reach_s)
    # the dispatcher's start rule: from the window's start until the grip would fall past its close
    lead = reach_s + approach
    assert win.startable(win.opens, lead) and not win.startable(win.opens - 0.05, lead)
    assert win.startable(win.closes - lead, lead) and not win.startable(win.closes - lead + 0.05, lead)
    # points never in reach together for an approach: no window
    far = grasp + np.array([0.6, 0.0, 0.0])  # off the belt's far side
    assert dispatch.meeting_window((pregrasp, far), (0,), 2.0, v, SCENE, STEP, reach_s, approach) is None


# ------------------------------------------------------------------------------ the cell -----
@pytest.fixture(scope="module")
def conveyor_policy():
    return load_policy(CONVEYOR_POLICY), load_trained(CONVEYOR_POLICY)[1]


@pytest.mark.long
def test_a_short_run_removes_well_spaced_blocks_and_a_rod(conveyor_policy):
    """Two blocks and a rod, far enough apart for the arms, come past: all three are removed,
    the rod by both arms, with no arm-arm contact."""
    require_rendering()
    from mjx_grasp.cell import Cell
    from mjx_grasp.cell.report import summarize

    policy, trained = conveyor_policy
    rng = np.random.default_rng(11)
    cell_cfg = CellConfig(minutes=0.5, coal_per_metre=2.0, placement="table", reach_hold_steps=None)  # the paper's
    kinds = [(objects.make_gangue, 0.62, 0.4), (objects.make_rod, 0.65, math.pi / 2), (objects.make_wood, 0.7, -0.5)]
    arrivals = []
    for i, (make, x, yaw) in enumerate(kinds):
        placed = lay_on_belt(make(rng), np.array([x, cell_cfg.feed_y]), yaw, SCENE.belt_top)
        arrivals.append(Arrival(index=i, time=1.0 + 16.0 * i, placed=placed))
    stream = draw_stream(np.random.default_rng(12), cell_cfg, SCENE, trained.env)
    stream = Stream(arrivals=arrivals, coal_meshes=stream.coal_meshes, coal=[c for c in stream.coal
                    if abs(c.placed.pos[1] - cell_cfg.feed_y) > 4.0], horizon=1.0 + 16.0 * 2 + 26.0)
    cell = Cell(policy, cell_cfg, seed=3, env=trained.env, stream=stream)
    records = cell.run()
    summary = summarize(cell)
    assert [r.outcome for r in records] == ["removed"] * 3, [r.line() for r in records]
    assert records[1].attempts[-1].arms == (0, 1)  # the rod by both arms
    assert records[0].detected_mode == "single" and records[1].detected_mode == "dual"
    assert summary["arm_arm_contacts"] == 0 and summary["removal_rate"] == 1.0
    assert summary["localisation_error_mm"]["max"] < 15.0
    assert 0 < summary["arm_utilisation"]["arm1"] < 1 and summary["picks_per_minute"] > 0
    # the windows the camera's views gave are the ones a perfect view at the feed gives, about
    truth = Cell(policy, cell_cfg, seed=3, env=trained.env, stream=stream)
    try:
        ideal = {i: {c.arms: c.window for c in cands} for i, cands in truth.true_windows().items()}
    finally:
        truth.camera.close()
    assert ideal.keys() == cell.windows.keys() == {0, 1, 2}
    for i, seen in cell.windows.items():
        assert seen.keys() == ideal[i].keys()
        for arms, c in seen.items():
            assert c.window.opens == pytest.approx(ideal[i][arms].opens, abs=0.5)
            assert c.window.closes == pytest.approx(ideal[i][arms].closes, abs=0.5)
    assert summary["capacity"]["most_removable"] == 3 and summary["capacity"]["removed_of_most"] == 1.0
    # a pick's time runs from its start until its arms are free again: the cycle (reach to
    # release) and the way home, less the wait at the meeting point
    times = summary["pick_time_s"]
    assert times["single"]["n"] == 2 and times["dual"]["n"] == 1
    rod = times["dual"]
    assert rod["median"] > summary["cycle_time_s"]["dual"]["median"] - rod["meeting_wait_median"] + 0.5
    assert rod["phases_median"]["home"] > 0.5 and rod["phases_median"]["grip"] > 0
    assert sum(rod["phases_median"].values()) == pytest.approx(rod["median"], abs=0.05)  # one pick: its phases add up
    # frames are rendered only while an object waits for a view: here a few around each arrival
    assert 3 <= summary["camera_frames"] < 0.2 * (summary["camera_frames"] + summary["camera_frames_skipped"])


def test_a_streamed_reach_takes_the_same_block_in_a_quarter_less_time_at_least(conveyor_policy):
    """One block, picked by a reach whose policy steps stream into each other and by one that
    stops at every step (the pick and place's): both remove it with no contact, the stream has
    come to rest before the approach, and the streamed reach (the wait at the meeting point
    apart) takes at most three quarters of the stopping one's time (the test policy's reach
    with the 5-step hold is short: 1 s; the conveyor policy's halves, docs/conveyor_cell.md)."""
    require_rendering()
    from mjx_grasp.cell import Cell
    from mjx_grasp.cell.report import summarize

    policy, trained = conveyor_policy
    placed = lay_on_belt(objects.make_gangue(np.random.default_rng(4)), np.array([0.62, CellConfig().feed_y]), 0.4,
                         SCENE.belt_top)
    stream = Stream(arrivals=[Arrival(index=0, time=1.0, placed=placed)], coal_meshes=[], coal=[], horizon=22.0)
    reach = {}
    for streamed in (True, False):
        cfg = CellConfig(minutes=0.3, stream_reach=streamed)
        cell = Cell(policy, cfg, seed=3, env=trained.env, stream=stream)
        records = cell.run()
        summary = summarize(cell)
        assert [r.outcome for r in records] == ["removed"], [r.line() for r in records]
        assert summary["arm_arm_contacts"] == 0
        (pick,) = cell.finished_jobs
        assert not pick.collisions and pick._stream is None  # the stream came to rest before the approach
        reach[streamed] = pick.result.phase_time["reach"] - pick.result.meet_wait
    assert reach[True] < 0.75 * reach[False]


@pytest.mark.long
def test_an_arm_takes_its_next_block_from_over_its_chute_without_going_home(conveyor_policy):
    """Three blocks 2 s apart on the belt: an arm that has let one go over its chute sets off on
    the next from there, by one joint move to where the policy's reach from home ends (never
    home between), within a dispatch period of its release; all three are removed with no
    arm-arm contact, and only once nothing is left to start does an arm go home."""
    require_rendering()
    from mjx_grasp.cell import Cell
    from mjx_grasp.cell.pick import Return
    from mjx_grasp.cell.report import summarize

    policy, trained = conveyor_policy
    rng = np.random.default_rng(4)
    cfg = CellConfig(minutes=0.3)
    kinds = [(objects.make_gangue, 0.62, 0.4), (objects.make_wood, 0.66, -0.5), (objects.make_gangue, 0.6, 1.0)]
    arrivals = [Arrival(index=i, time=1.0 + 2.0 * i, placed=lay_on_belt(make(rng), np.array([x, cfg.feed_y]), yaw,
                                                                          SCENE.belt_top))
                for i, (make, x, yaw) in enumerate(kinds)]
    cell = Cell(policy, cfg, seed=3, env=trained.env, stream=Stream(arrivals=arrivals, coal_meshes=[], coal=[],
                                                                      horizon=30.0))
    records = cell.run()
    summary = summarize(cell)
    assert [r.outcome for r in records] == ["removed"] * 3, [r.line() for r in records]
    assert summary["arm_arm_contacts"] == 0
    picks = sorted(cell.finished_jobs, key=lambda p: p.started)
    assert all(p.at_bin and p.return_time == 0.0 for p in picks)  # each ended over its chute
    chained = [p for p in picks if p.from_bin]
    assert chained and all(p.transit == "direct" and not p.collisions for p in chained)
    for p in chained:  # set off as soon as the arm's last pick let go
        last = max((q for q in picks if q.arms == p.arms and q.finished <= p.started), key=lambda q: q.finished)
        assert p.started - last.finished <= cfg.dispatch_period + 1e-9
    returns = [h for h in cell.homings if isinstance(h, Return)]
    assert returns and all(h.started >= max(p.finished for p in picks if p.arms == h.arms) for h in returns)
    assert summary["pick_time_s"]["single"]["from_bin"] == len(chained)


def test_the_rehearsed_reach_ends_where_the_streamed_reach_from_home_ends(conveyor_policy, monkeypatch):
    """The reach an arm over its chute goes to (``CellPick._rehearse``: the policy run from home
    in the kinematics alone) is the reach it would have made from home: for a block's pick and a
    rod's, rehearsed at the start and then run in the physics, the last commands agree to 1e-6
    rad, and rehearsing takes no simulated time and leaves the pick's state as it was."""
    require_rendering()
    from mjx_grasp.cell import Cell
    from mjx_grasp.cell.pick import CellPick
    from mjx_grasp.pick_place.reach_phase import ReachPhase

    policy, trained = conveyor_policy
    compared = []

    def reach(self, oracle=False):
        t0, q0 = float(self.world.data.time), self.q_cmd.copy()
        goal = self._rehearse(oracle)
        assert float(self.world.data.time) == t0 and np.array_equal(self.q_cmd, q0) and self.meet_wait == 0.0
        reached = ReachPhase.reach(self, oracle)
        if goal is not None and reached[0]:
            compared.append((self.arms, float(np.abs(goal[list(self.arms)] - self.q_cmd[list(self.arms)]).max())))
        return reached

    monkeypatch.setattr(CellPick, "reach", reach)
    rng = np.random.default_rng(4)
    cfg = CellConfig(minutes=0.3)
    kinds = [(objects.make_gangue, 0.62, 0.4), (objects.make_rod, 0.65, math.pi / 2)]
    arrivals = [Arrival(index=i, time=1.0 + 9.0 * i, placed=lay_on_belt(make(rng), np.array([x, cfg.feed_y]), yaw,
                                                                          SCENE.belt_top))
                for i, (make, x, yaw) in enumerate(kinds)]
    cell = Cell(policy, cfg, seed=3, env=trained.env, stream=Stream(arrivals=arrivals, coal_meshes=[], coal=[],
                                                                      horizon=30.0))
    cell.run()
    assert sorted(len(arms) for arms, _ in compared) == [1, 2], compared
    assert all(gap < 1e-6 for _, gap in compared), compared


@pytest.mark.long
def test_blocks_go_into_the_chutes_beside_the_belt_and_a_rod_into_the_trough(conveyor_policy):
    """With chutes, each block is let go over its arm's chute, a short swing from the belt
    (the table is half a turn away), and lands inside it; a rod is let go into the trough in
    front of the platform by a short move of both arms."""
    require_rendering()
    from mjx_grasp.cell import Cell
    from mjx_grasp.cell.report import summarize

    policy, trained = conveyor_policy
    rng = np.random.default_rng(11)
    cell_cfg = CellConfig(minutes=0.5, coal_per_metre=2.0)  # the defaults: chutes, a 5-step hold
    # the stream of the table's short run (test_a_short_run_removes_well_spaced_blocks_and_a_rod)
    kinds = [(objects.make_gangue, 0.62, 0.4), (objects.make_rod, 0.65, math.pi / 2), (objects.make_wood, 0.7, -0.5)]
    arrivals = [Arrival(index=i, time=1.0 + 16.0 * i, placed=lay_on_belt(make(rng), np.array([x, cell_cfg.feed_y]), yaw,
                                                                           SCENE.belt_top))
                for i, (make, x, yaw) in enumerate(kinds)]
    coal = draw_stream(np.random.default_rng(12), cell_cfg, SCENE, trained.env)
    stream = Stream(arrivals=arrivals, coal_meshes=coal.coal_meshes, horizon=1.0 + 16.0 * 2 + 26.0,
                    coal=[c for c in coal.coal if abs(c.placed.pos[1] - cell_cfg.feed_y) > 4.0])
    cell = Cell(policy, cell_cfg, seed=3, env=trained.env, stream=stream)
    records = cell.run()
    summary = summarize(cell)
    assert [r.outcome for r in records] == ["removed"] * 3, [r.line() for r in records]
    assert summary["arm_arm_contacts"] == 0
    blocks = [records[0].attempts[-1], records[2].attempts[-1]]
    assert all(len(a.arms) == 1 for a in blocks) and records[1].attempts[-1].arms == (0, 1)
    for a in blocks:  # a swing of about 70 degrees: well under the 2 s of the half turn to the table
        assert a.phase_time["transfer"] < 1.5, a.phase_time
    assert records[1].attempts[-1].phase_time["transfer"] < 1.2  # towards the bases, not past them to the table
    # each block's arm stays over its chute until it is plain that no job starts from there, then
    # goes home: a short joint move (the way from the table is half a turn)
    assert "home" not in summary["pick_time_s"]["single"]["phases_median"]
    assert summary["pick_time_s"]["single"]["ended_at_bin"] == 2 and summary["returns_from_bin_s"]["n"] == 2
    assert summary["returns_from_bin_s"]["max"] < 1.1
    assert summary["pick_time_s"]["dual"]["phases_median"]["home"] < 1.5  # from the table: back along the carry, ~1.8 s
    assert summary["placement"] == "chute" and summary["reach_hold_steps"] == 5
    # the dispatcher expected each arm home when its planned motion said: within a second of it
    for pick in cell.finished_jobs:
        assert math.isfinite(pick.free_at) and abs(pick.finished - pick.free_at) < 1.0, (pick.arms, pick.free_at,
                                                                                          pick.finished)


def test_a_block_let_go_over_its_arms_chute_comes_to_rest_inside_it():
    """The chutes are real bins: a block let go over arm 1's chute falls onto its floor (sunk
    below the belt top) inside its walls, and the placement judge says so; the same block on
    the belt is inside no placement, nor in a rod's bin (the trough)."""
    import copy

    import mujoco

    from mjx_grasp.cell.cell_world import CellWorld
    from mjx_grasp.config import SequenceConfig
    from mjx_grasp.pick_place.outcome import placement_outcome
    from mjx_grasp.pick_place.task import grasp_task

    cfg = CellConfig(placement="chute", minutes=0.1)
    rng = np.random.default_rng(4)
    placed = lay_on_belt(objects.make_wood(rng), np.array([0.6, -0.5]), 0.3, SCENE.belt_top)
    stream = Stream(arrivals=[Arrival(index=0, time=0.0, placed=placed)], coal_meshes=[], coal=[], horizon=1.0)
    world = CellWorld(stream, cfg, SCENE, EnvConfig())
    assert mujoco.mj_name2id(world.model, mujoco.mjtObj.mjOBJ_GEOM, "chute2_wall_far") >= 0
    task = grasp_task(placed, (0,), SCENE, EnvConfig(), SequenceConfig(), check_reach=False)
    view = world.view(0, task, (0,))
    world.feed(0)
    mujoco.mj_forward(world.model, world.data)
    assert not view.inside_placement(world.data)  # on the belt
    (x0, y0), (x1, y1) = world.chute_of(0)
    q = world.qpos_adr[0]
    world.data.qpos[q: q + 3] = [(x0 + x1) / 2, (y0 + y1) / 2, SCENE.belt_top + 0.05]
    world.data.qvel[world.dof_adr[0]: world.dof_adr[0] + 6] = 0.0
    for _ in range(1000):  # 2 s: it falls 0.1 m past the walls and settles
        mujoco.mj_step(world.model, world.data)
    assert view.inside_placement(world.data, margin=0.01)
    assert placement_outcome(view, SequenceConfig()) == ("success", "")
    rod_view = copy.copy(view)
    rod_view.task = copy.copy(task)
    rod_view.task.arms = (0, 1)
    assert rod_view.task.dual and not rod_view.inside_placement(world.data)  # not in the trough


def _one_object_world(placed, cfg: CellConfig):
    from mjx_grasp.cell.cell_world import CellWorld

    stream = Stream(arrivals=[Arrival(index=0, time=0.0, placed=placed)], coal_meshes=[], coal=[], horizon=1.0)
    return CellWorld(stream, cfg, SCENE, EnvConfig())


def _posed_at(placed, arms: tuple[int, ...], cfg: CellConfig, seq, points: str):
    """A one-object world for ``placed``, its task for ``arms`` and the planner's view of it, with
    those arms posed tool-down at the task's ``points`` ("grasp" or "pregrasp"; the others home)."""
    from mjx_grasp import kinematics
    from mjx_grasp.pick_place.task import grasp_task

    world = _one_object_world(placed, cfg)
    task = grasp_task(placed, arms, SCENE, EnvConfig(), seq, check_reach=False)
    view = world.view(0, task, arms)
    q = world.home_q.copy()
    for a in arms:
        q[a], ok = kinematics.ik_near(getattr(task, points)[a] - world.bases[a], world.home_q[a])
        assert ok
    return world, task, view, q


def test_a_rod_let_go_over_the_trough_comes_to_rest_on_its_floor():
    """The trough between the platform and the belt is a real bin: a rod let go along it,
    just above the belt top, falls onto its floor inside its walls and the judge says so; the
    same rod over the belt is inside no placement."""
    import mujoco

    from mjx_grasp.cell.cell_world import trough_inside
    from mjx_grasp.config import SequenceConfig
    from mjx_grasp.pick_place.outcome import placement_outcome
    from mjx_grasp.pick_place.task import grasp_task

    cfg = CellConfig(placement="chute", minutes=0.1)
    placed = lay_on_belt(objects.make_rod(np.random.default_rng(6)), np.array([0.6, 0.0]), math.pi / 2, SCENE.belt_top)
    world = _one_object_world(placed, cfg)
    view = world.view(0, grasp_task(placed, (0, 1), SCENE, EnvConfig(), SequenceConfig(), check_reach=False), (0, 1))
    world.feed(0)
    mujoco.mj_forward(world.model, world.data)
    assert not view.inside_placement(world.data)  # on the belt
    (x0, _), (x1, _) = trough_inside(cfg, SCENE)
    q = world.qpos_adr[0]
    world.data.qpos[q: q + 3] = [(x0 + x1) / 2, 0.0, SCENE.belt_top + cfg.drop_height + 0.02]
    world.data.qvel[world.dof_adr[0]: world.dof_adr[0] + 6] = 0.0
    for _ in range(1000):  # 2 s: it falls past the rim onto the floor and settles
        mujoco.mj_step(world.model, world.data)
    assert view.placement_floor() == pytest.approx(SCENE.belt_top - cfg.chute_depth)
    assert view.inside_placement(world.data, margin=0.01)
    assert placement_outcome(view, SequenceConfig()) == ("success", "")


def test_a_rod_hanging_over_the_belts_edge_rides_past_a_chute():
    """Nothing of the bins stands above the belt top: a rod that a failed pick left askew on
    the belt, hanging over its near edge above arm 2's chute, rides past the chute at the
    belt's speed (a chute wall at the belt's side would catch it, and the jammed rod would
    brake the belt)."""
    import mujoco

    cfg = CellConfig(placement="chute", minutes=0.1)
    rod = objects.make_rod(np.random.default_rng(7))
    half = float(rod.mbb.extents[0]) / 2
    overhang = 0.1  # m past the belt's near edge, over the chute's inside
    centre_x = SCENE.belt_x[0] - overhang + half * math.sin(0.45)
    placed = lay_on_belt(rod, np.array([centre_x, 0.55]), math.pi / 2 - 0.45, SCENE.belt_top)
    world = _one_object_world(placed, cfg)
    world.feed(0)
    y0 = float(world.pose(0)[0][1])
    seconds = 6.0
    for _ in range(int(seconds / world.model.opt.timestep)):
        mujoco.mj_step(world.model, world.data)
    p, _ = world.pose(0)
    assert p[1] - y0 == pytest.approx(cfg.belt_speed * seconds, rel=0.05)  # past the chute (y 0.82-1.12)
    assert p[2] > SCENE.belt_top  # still on the belt
    assert world.data.qvel[world.belt_dof] == pytest.approx(cfg.belt_speed, rel=0.01)


def test_objects_waiting_off_the_scene_sleep_until_the_feeder_lays_them_on_the_belt():
    """The stream's objects wait in the model from the start: at rest there they sleep
    (MuJoCo leaves them out of a step), the one laid on the belt wakes and rides it, and one
    taken out falls asleep again; what is awake moves as it would with nothing asleep."""
    import mujoco

    from mjx_grasp.cell.cell_world import CellWorld

    cfg = CellConfig(placement="chute", minutes=0.1)
    rng = np.random.default_rng(8)
    arrivals = [Arrival(index=i, time=0.0, placed=lay_on_belt(objects.make_gangue(rng), np.array([0.6, y]), 0.3,
                                                               SCENE.belt_top))
                for i, y in enumerate((-0.6, 0.0, 0.6))]
    stream = Stream(arrivals=arrivals, coal_meshes=[], coal=[], horizon=1.0)
    world, awake = CellWorld(stream, cfg, SCENE, EnvConfig()), CellWorld(stream, cfg, SCENE, EnvConfig())
    awake.model.opt.enableflags &= ~int(mujoco.mjtEnableBit.mjENBL_SLEEP)  # the same cell, nothing sleeps
    m, d = world.model, world.data
    trees = m.body_treeid[world.bodies]

    def step(n: int) -> None:
        for w in (world, awake):
            for _ in range(n):
                mujoco.mj_step(w.model, w.data)

    step(50)
    assert np.all(d.tree_asleep[trees] >= 0)  # all three asleep off the scene
    assert np.all(awake.data.tree_asleep[trees] < 0)
    world.feed(1)
    awake.feed(1)
    y0 = float(world.pose(1)[0][1])
    step(1000)  # 2 s on the belt
    assert d.tree_asleep[trees[1]] < 0 and np.all(d.tree_asleep[trees[[0, 2]]] >= 0)
    assert world.pose(1)[0][1] - y0 == pytest.approx(cfg.belt_speed * 2.0, rel=0.05)
    np.testing.assert_allclose(world.pose(1)[0], awake.pose(1)[0], atol=1e-9)  # as if nothing slept
    world.remove(1)
    step(50)
    assert d.tree_asleep[trees[1]] >= 0


def test_a_carrys_sweep_sees_the_coal_move_on_with_the_belt():
    """Once the object is off the belt the coal rides on under it: a block held 3 cm above the
    belt for 4 s, a coal lump 0.25 m upstream, is clear of the lump in a still sweep and
    meets it in the cell's sweep, which moves the belt's slab (and the coal on it) by the
    belt's travel at each step; what rides the belt is the slab and the objects lying on it."""
    from mjx_grasp import kinematics
    from mjx_grasp.cell.cell_world import CellWorld
    from mjx_grasp.cell.stream import CoalLump
    from mjx_grasp.config import SequenceConfig
    from mjx_grasp.pick_place import Plan, plan_is_clear
    from mjx_grasp.pick_place.task import grasp_task

    cfg, seq = CellConfig(placement="chute", minutes=0.1), SequenceConfig()
    rng = np.random.default_rng(8)
    block = lay_on_belt(objects.make_gangue(rng), np.array([0.65, 0.0]), 0.0, SCENE.belt_top)
    neighbour = lay_on_belt(objects.make_wood(rng), np.array([0.65, 0.5]), 0.0, SCENE.belt_top)
    lump = objects.make_coal(rng)
    stream = Stream(arrivals=[Arrival(index=0, time=0.0, placed=block), Arrival(index=1, time=0.0, placed=neighbour)],
                    coal_meshes=[lump], coal=[CoalLump(mesh=0, placed=lay_on_belt(lump, np.array([0.65, -0.25]), 0.0,
                                                                                    SCENE.belt_top))], horizon=1.0)
    world = CellWorld(stream, cfg, SCENE, EnvConfig())
    world.feed(0)
    world.feed(1)
    task = grasp_task(block, (0,), SCENE, EnvConfig(), seq, check_reach=False)
    view = world.view(0, task, (0,))
    riders = view.belt_riders(world.data)
    assert set(riders.tolist()) == {world.belt_qpos, world.qpos_adr[1] + 1}  # the slab and the neighbour, not its own
    q = world.home_q.copy()
    steps = []
    for up in (0.0, 0.03):
        q[0], ok = kinematics.ik_near(task.grasp[0] + np.array([0.0, 0.0, up]) - world.bases[0], world.home_q[0])
        assert ok
        steps.append(q.copy())
    k = 40
    path = np.stack([steps[0]] + [steps[1]] * (k - 1))
    held = np.full((k, 2), 0.07)
    hover = Plan(q=path, fingers=held, phase=np.full(k, 5), tcp=np.zeros((k, 2, 3)), attached_from=0,
                 attached_until=k + 1, duration=np.full(k, 0.1))  # no landing within the plan
    assert plan_is_clear(view, hover, fence_margin=seq.fence_margin)
    assert not plan_is_clear(view, hover, fence_margin=seq.fence_margin, belt_speed=cfg.belt_speed)
    assert world.data.qpos[world.belt_qpos] == 0.0  # the sweep works on a scratch copy


def test_the_cells_approach_turns_the_fingers_on_the_way_down_and_grips_where_the_papers_does():
    """The turning descent (the cell's approach): no align move, the fingers at the grasp yaw by
    the descent's upper 40 %, the grip pose the one the paper's align then descend reaches, in
    less time; the TCP goes straight down from the reached point."""
    from mjx_grasp import kinematics
    from mjx_grasp.config import SequenceConfig
    from mjx_grasp.pick_place import PHASES, make_plan
    from mjx_grasp.pick_place.plan import TURN_DESCENDING_SHARE

    seq = SequenceConfig()
    placed = lay_on_belt(objects.make_wood(np.random.default_rng(9)), np.array([0.6, -0.45]), 0.9, SCENE.belt_top)
    world, task, view, q = _posed_at(placed, (0,), CellConfig(minutes=0.1), seq, "pregrasp")
    paper = make_plan(view, q, seq, carry=False)
    turning = make_plan(view, q, seq, carry=False, turn_descending=True)
    phases = [PHASES[i] for i in turning.phase]
    assert "align" not in phases and "align" in [PHASES[i] for i in paper.phase]
    down = turning.phase == PHASES.index("descend")
    grip = int(np.flatnonzero(turning.phase == PHASES.index("grip"))[0])
    assert np.allclose(turning.q[grip - 1, 0], paper.q[int(np.flatnonzero(paper.phase == PHASES.index("grip"))[0]) - 1, 0],
                       atol=1e-6)
    tcp = turning.tcp[down, 0]
    assert np.allclose(tcp[:, :2], task.pregrasp[0, :2], atol=2e-3) and np.all(np.diff(tcp[:, 2]) < 0)
    yaws = np.array([kinematics.finger_yaw(qk) for qk in turning.q[down, 0]])
    turned = int(np.ceil(TURN_DESCENDING_SHARE * down.sum())) - 1
    off = np.abs((yaws - task.finger_yaw + math.pi / 2) % math.pi - math.pi / 2)
    assert off[0] > 0.2  # the reached pose's fingers lie otherwise: there is a turn to make
    assert off[turned:].max() < 1e-6  # at the grasp yaw (either way round) from 40 % down on
    paper_approach = paper.duration[np.isin(paper.phase, [PHASES.index("align"), PHASES.index("descend")])].sum()
    assert turning.duration[down].sum() < paper_approach


def test_two_arms_turn_a_rod_along_the_trough_and_let_it_go_without_crossing_the_bases_line():
    """A rod lying askew far across the belt: the carry into the trough turns it along the
    trough and moves it towards the bases, its TCPs never over the platform (let alone across
    the bases' line, as the carry to the table does); where it lets go the rod's believed box
    lies inside the trough, a drop height above its rim, and the carry takes much less time
    than the one to the table."""
    from mjx_grasp.cell.cell_world import trough_inside
    from mjx_grasp.config import SequenceConfig
    from mjx_grasp.pick_place import PHASES, make_carry_plan

    seq, cfg = SequenceConfig(), CellConfig(placement="chute", minutes=0.1)
    placed = lay_on_belt(objects.make_rod(np.random.default_rng(5)), np.array([0.75, 0.0]), math.pi / 2 + 0.3,
                         SCENE.belt_top)
    world, task, view, q = _posed_at(placed, (0, 1), cfg, seq, "grasp")
    grasp = world.tcp_points(q)
    drop = view.drop_point(grasp)
    lift = cfg.drop_lifts[0]
    plan = make_carry_plan(view, q, seq, lift=lift, drop=drop)
    table = make_carry_plan(view, q, seq)
    assert plan is not None and table is not None
    assert plan.tcp[:, :, 0].min() > SCENE.platform_half[0]  # never over the platform
    assert table.tcp[:, :, 0].min() < 0.0  # the table's carry crosses the bases' line
    # the rod as the grippers carry it, rigidly: from the grasp TCPs to the release TCPs
    release = int(np.flatnonzero(plan.phase == PHASES.index("release"))[0])
    end = plan.tcp[release]
    axis0, axis1 = grasp[1] - grasp[0], end[1] - end[0]
    assert abs(axis1[0]) < 1e-6 and np.linalg.norm(axis1) == pytest.approx(np.linalg.norm(axis0))
    turn = math.atan2(axis1[1], axis1[0]) - math.atan2(axis0[1], axis0[0])
    rot = np.array([[math.cos(turn), -math.sin(turn), 0.0], [math.sin(turn), math.cos(turn), 0.0], [0.0, 0.0, 1.0]])
    box = objects.posed(placed.obj.mesh.vertices, placed.rot, placed.pos)
    carried = (box - grasp.mean(0)) @ rot.T + end.mean(0)
    (x0, y0), (x1, y1) = trough_inside(cfg, SCENE)
    assert x0 < carried[:, 0].min() and carried[:, 0].max() < x1 and y0 < carried[:, 1].min() and carried[:, 1].max() < y1
    assert carried[:, 2].min() == pytest.approx(SCENE.belt_top + cfg.drop_height, abs=2e-3)
    assert plan.duration.sum() < 0.5 * table.duration.sum()


@pytest.mark.parametrize("kind", ["gangue", "rod"])
def test_a_blended_carry_climbs_while_it_swings_and_ends_where_the_stopping_one_does(kind):
    """The cell's carry into a bin as one move (``blend``): it leaves the grasp straight up (its
    first step climbs ten times more than it swings) and climbs all along (no step lower than the
    one before) to the lift height by ``BLEND_CLIMB_SHARE`` of its steps, never turns sharply
    (the stopping carry turns a right angle at the top of its lift) nor accelerates the object
    harder than that one does, lets go where it does, and takes less time."""
    from mjx_grasp.config import SequenceConfig
    from mjx_grasp.pick_place import PHASES, make_carry_plan
    from mjx_grasp.pick_place.plan import BLEND_CLIMB_SHARE

    seq, cfg = SequenceConfig(), CellConfig(placement="chute", minutes=0.1)
    make, arms, xy, yaw = {"gangue": (objects.make_gangue, (0,), (0.6, -0.45), 0.9),
                           "rod": (objects.make_rod, (0, 1), (0.75, 0.0), math.pi / 2 + 0.3)}[kind]
    placed = lay_on_belt(make(np.random.default_rng(5)), np.array(xy), yaw, SCENE.belt_top)
    world, task, view, q = _posed_at(placed, arms, cfg, seq, "grasp")
    grasp = world.tcp_points(q)
    drop = view.drop_point(grasp)
    lift = cfg.drop_lifts[0]
    stopping = make_carry_plan(view, q, seq, lift=lift, drop=drop)
    blended = make_carry_plan(view, q, seq, lift=lift, drop=drop, blend=True)
    assert stopping is not None and blended is not None
    assert PHASES.index("lift") not in blended.phase
    swing = blended.phase == PHASES.index("transfer")
    release = [int(np.flatnonzero(p.phase == PHASES.index("release"))[0]) for p in (stopping, blended)]
    assert np.allclose(blended.tcp[release[1]], stopping.tcp[release[0]], atol=1e-6)
    for a in arms:
        path = np.concatenate([grasp[a][None], blended.tcp[swing, a]])
        height = path[:, 2] - grasp[a, 2]
        assert np.all(np.diff(height) > -1e-9)
        first = path[1] - path[0]
        assert first[2] > 10.0 * np.linalg.norm(first[:2])
        top = int(np.ceil(BLEND_CLIMB_SHARE * swing.sum()))
        assert np.allclose(height[top:], lift, atol=1e-9) and np.all(height[1:top] < lift)
        steps = np.diff(path, axis=0)
        cos = np.sum(steps[1:] * steps[:-1], 1) / np.linalg.norm(steps[1:], axis=1) / np.linalg.norm(steps[:-1], axis=1)
        assert np.degrees(np.arccos(np.clip(cos.min(), -1.0, 1.0))) < 10.0
    carried = [float(p.duration[p.phase >= PHASES.index("lift")].sum()) for p in (stopping, blended)]
    assert carried[1] < carried[0] - 0.1
    hardest = [_hardest_push(p, grasp[arms[0]], arms[0]) for p in (stopping, blended)]
    assert hardest[1] <= 1.15 * hardest[0]


def _hardest_push(plan, start: np.ndarray, arm: int, dt: float = 0.005) -> float:
    """The largest acceleration (m/s^2, averaged over 20 ms) of ``arm``'s TCP from ``start``
    along the plan's carry (lift to place), at the plan's step durations."""
    from mjx_grasp.pick_place import PHASES

    carry = (plan.phase >= PHASES.index("lift")) & (plan.phase <= PHASES.index("place"))
    t = np.r_[0.0, np.cumsum(plan.duration[carry])]
    x = np.concatenate([start[None], plan.tcp[carry, arm]])
    ts = np.arange(0.0, t[-1], dt)
    xs = np.stack([np.interp(ts, t, x[:, i]) for i in range(3)], 1)
    acc = np.gradient(np.gradient(xs, dt, axis=0), dt, axis=0)
    smooth = np.stack([np.convolve(acc[:, i], np.ones(4) / 4, "same") for i in range(3)], 1)
    return float(np.linalg.norm(smooth, axis=1)[5:-5].max())


def test_fingers_closing_on_the_way_down_leave_the_grip_only_the_gap_to_close():
    """``pre_close``: the descent starts fully open and reaches the grasp with the fingers the
    release's gap beyond the detected box (``finger_openings``); the grip then closes from
    there, its closing time shorter by what the descent closed; the pose is the same."""
    from mjx_grasp.config import SequenceConfig
    from mjx_grasp.pick_place import PHASES, finger_openings, make_plan

    seq = SequenceConfig()
    placed = lay_on_belt(objects.make_rod(np.random.default_rng(5)), np.array([0.75, 0.0]), math.pi / 2 + 0.3,
                         SCENE.belt_top)
    world, task, view, q = _posed_at(placed, (0, 1), CellConfig(minutes=0.1), seq, "pregrasp")
    open_, closing = (make_plan(view, q, seq, carry=False, turn_descending=True, pre_close=pc) for pc in (False, True))
    around = finger_openings(task, seq)[1]
    assert around < 0.07 - 0.02  # a rod: most of the stroke is closed on the way down
    down, open_down = (p.phase == PHASES.index("descend") for p in (closing, open_))
    assert closing.fingers[down][0].min() > around and np.allclose(closing.fingers[down][-1], around)
    assert np.allclose(open_.fingers[open_down], 0.07)
    assert np.allclose(closing.q[down], open_.q[open_down])  # the same way down, to the same grasp pose
    closes = [np.flatnonzero(p.fingers[:, 0] == 0.0)[0] for p in (open_, closing)]  # the fingers' last step to shut
    first_grip = [int(np.flatnonzero(p.phase == PHASES.index("grip"))[0]) for p in (open_, closing)]
    times = [float(p.duration[g:c + 1].sum()) for p, g, c in zip((open_, closing), first_grip, closes)]
    assert times[1] == pytest.approx(times[0] * around / 0.07, rel=0.05)


def test_a_shorter_hold_and_a_streamed_reach_shorten_the_dispatchers_leads():
    """The leads (start to grip) are for the pick and place's reach (the policy's own hold, at
    rest every step); a cell hold of fewer steps takes ``held_step_s`` a step off each, a
    longer one adds it, a streamed reach takes ``streamed_reach_s`` off; never below the approach."""
    from mjx_grasp.cell.cell import cell_leads
    from mjx_grasp.config import SequenceConfig

    seq = SequenceConfig()
    base = CellConfig(stream_reach=False)
    short = cell_leads(dataclasses.replace(base, reach_hold_steps=5), 50, seq)
    assert short.reach_lead == pytest.approx(base.reach_lead - 45 * base.held_step_s[0])
    assert short.rod_reach_lead == pytest.approx(base.rod_reach_lead - 45 * base.held_step_s[1])
    assert cell_leads(dataclasses.replace(base, reach_hold_steps=50), 50, seq).reach_lead == base.reach_lead
    assert cell_leads(dataclasses.replace(base, reach_hold_steps=None), 50, seq).reach_lead == base.reach_lead
    assert cell_leads(dataclasses.replace(base, reach_hold_steps=80), 50, seq).rod_reach_lead > base.rod_reach_lead
    assert cell_leads(dataclasses.replace(base, reach_hold_steps=1, held_step_s=(1.0, 1.0)), 50,
                      seq).reach_lead == seq.approach_lead_time
    streamed = cell_leads(CellConfig(reach_hold_steps=5), 50, seq)
    block, rod = CellConfig().streamed_reach_s
    assert streamed.reach_lead == pytest.approx(short.reach_lead - block)
    assert streamed.rod_reach_lead == pytest.approx(short.rod_reach_lead - rod)
    assert streamed.reach_lead >= seq.approach_lead_time


def test_a_miss_says_whether_its_arms_were_busy_or_out_of_service():
    from mjx_grasp.cell.records import ObjectRecord, why_missed

    rec = ObjectRecord(index=0, kind="rod", true_mode="dual", true_shape="rod", arrival=0.0, first_seen=0.2,
                       detected_mode="dual", had_window=True)
    assert why_missed(rec, "passed") == "passed: its arms were out of service through its window"
    rec.had_window_in_service = True
    assert why_missed(rec, "passed") == "passed: the arms were busy through its window"
    rec.had_window = rec.had_window_in_service = False
    assert why_missed(rec, "passed") == "passed: no pick window (no feasible sequence while in reach)"


def test_a_frame_is_rendered_only_while_an_object_waits_for_a_view():
    """The camera's frame can change the cell only for an object on the belt that no pick
    holds and that has no complete view yet (a pick is planned from the first one; an object
    a failed pick let go needs a new one, its track was dropped when the pick started)."""
    import types

    from mjx_grasp.cell.cell import Cell

    def cell(on_belt, tracks, picked):
        return types.SimpleNamespace(on_belt=set(on_belt), tracks=dict.fromkeys(tracks), picked=lambda: set(picked))

    assert not Cell.needs_a_view(cell([], [], []))  # nothing on the belt
    assert Cell.needs_a_view(cell([4], [], []))  # just arrived
    assert not Cell.needs_a_view(cell([4], [4], []))  # seen whole: its pick is planned from that view
    assert not Cell.needs_a_view(cell([4], [], [4]))  # being picked
    assert Cell.needs_a_view(cell([4, 5], [4], [])) and Cell.needs_a_view(cell([4, 5], [], [4]))


@pytest.mark.long
def test_the_conveyor_sweep_runs_its_rates_in_worker_processes(tmp_path):
    """Two workers, as users run it: each a fresh process (a worker forked from a parent that
    has rendered and imported JAX hangs without running a step)."""
    import subprocess
    import sys

    require_rendering()
    root = pathlib.Path(__file__).resolve().parents[1]
    out = tmp_path / "sweep"
    done = subprocess.run([sys.executable, str(root / "eval.py"), "conveyor-sweep", str(CONVEYOR_POLICY), "--rates", "2",
                           "6", "--minutes", "0.3", "--seed", "5", "--out", str(out), "--workers", "2", "--json"],
                          cwd=tmp_path, capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr[-500:]
    result = json.loads(done.stdout.strip().splitlines()[-1])
    assert [r["rate_per_minute"] for r in result["runs"]] == [2.0, 6.0] and result["belt_reach"] == "intercept"
    assert sorted(p.name for p in out.iterdir()) == ["conveyor_sweep.json", "conveyor_sweep.md", "conveyor_sweep.png"]


def test_the_conveyor_command_refuses_a_stopped_belt_policy_and_bad_input(tmp_path, capsys):
    stopped = tmp_path / "stopped.npz"
    import jax

    from mjx_grasp import export
    from mjx_grasp.agents import MultiAgentTD3
    from mjx_grasp.config import TrainConfig, to_dict

    cfg = TrainConfig()
    export.write_policy(stopped, MultiAgentTD3(cfg.agent).init(jax.random.PRNGKey(0)).actor, to_dict(cfg), {"score": 0.0})
    assert eval_cli.main(["conveyor", str(stopped), "--minutes", "0.1"]) == 2
    assert "stopped belt" in capsys.readouterr().err
    assert eval_cli.main(["conveyor", str(tmp_path / "missing.npz")]) == 2
    capsys.readouterr()
    with pytest.raises(SystemExit):
        eval_cli.main(["conveyor", str(CONVEYOR_POLICY), "--mix", "coal=1"])
    assert "unknown kind" in capsys.readouterr().err
    plots = tmp_path / "plots"
    plots.mkdir()
    (plots / "conveyor_timeline.png").write_bytes(b"mine")
    assert eval_cli.main(["conveyor", str(CONVEYOR_POLICY), "--minutes", "0.1", "--plots", str(plots)]) == 2
    assert "--overwrite" in capsys.readouterr().err
    assert (plots / "conveyor_timeline.png").read_bytes() == b"mine"  # nothing of the user's is lost


@pytest.mark.long
def test_the_conveyor_command_writes_its_lines_summary_and_plots(tmp_path, capsys):
    require_rendering()
    plots, video = tmp_path / "plots", tmp_path / "cell.mp4"
    args = ["conveyor", str(CONVEYOR_POLICY), "--minutes", "0.4", "--rate", "6", "--seed", "9", "--json",
            "--mix", "gangue", "wood=2", "--plots", str(plots), "--video", str(video)]
    assert eval_cli.main(args) == 0
    out, err = capsys.readouterr()
    lines = [json.loads(x) for x in out.strip().splitlines()]  # stdout: JSON alone
    assert "sim s" in err  # the progress bar, on stderr with --json too
    summary, objects_ = lines[-1], lines[:-1]
    assert summary["objects"] == len(objects_) >= 1
    assert {o["kind"] for o in objects_} <= {"gangue", "wood"}
    assert summary["removed"] == sum(o["outcome"] == "removed" for o in objects_)
    assert sum(summary["missed"].values()) == summary["objects"] - summary["removed"]
    assert summary["wall_s_per_simulated_minute"] > 0 and summary["camera_frames"] > 0
    # frames are rendered only while an object waits for a view to plan from
    assert summary["camera_frames"] + summary["camera_frames_skipped"] >= 0.4 * 60 * CameraConfig().fps
    assert sorted(p.name for p in plots.iterdir()) == ["conveyor_throughput.png", "conveyor_timeline.png"]
    assert summary["arm_arm_contacts"] == 0
    assert video.stat().st_size > 10_000 and str(video) in summary["written"]
    assert not [p for p in tmp_path.iterdir() if ".tmp-" in p.name]  # no partial file left


def _tool_down(w, arm: int, y: float) -> np.ndarray:
    """Arm ``arm``'s joint angles with the TCP tool-down at (0.6, y), 20 cm over the belt."""
    from mjx_grasp import kinematics

    point = np.array([0.6, y, SCENE.belt_top + 0.2]) - np.array(SCENE.arm_bases[arm])
    q, ok = kinematics.ik_near(point, w.home_q[arm])
    assert ok
    return q


def _arms_closing_in(w, within: float) -> tuple[np.ndarray, float]:
    """Both arms' joint angles (2, 6): arm 1 over the belt's middle, arm 2 brought toward it
    (1 mm steps) until their links are less than ``within`` apart; and the y arm 2 stopped at."""
    q = w.home_q.copy()
    q[0] = _tool_down(w, 0, -0.05)
    for y in np.arange(0.3, -0.05, -0.001):
        q[1] = _tool_down(w, 1, y)
        if w.arm_distance(q, 0.1) < within:
            return q, float(y)
    raise AssertionError("the arms never came that close")


def test_the_fence_lets_an_arm_move_away_from_the_other_but_not_closer(conveyor_policy):
    """Two arms within the fence's margin: a command that widens their distance passes at once
    (else two waiting arms would never part); one that narrows it waits for the other arm."""
    require_rendering()
    from mjx_grasp.cell import Cell
    from mjx_grasp.cell.pick import CellPick
    from mjx_grasp.config import SequenceConfig

    policy, trained = conveyor_policy
    seq = SequenceConfig()
    cell = Cell(policy, CellConfig(rate=30.0, minutes=0.2), seed=1, env=trained.env)
    w = cell.world
    q, y = _arms_closing_in(w, seq.fence_margin - 0.005)
    dist = w.arm_distance(q, seq.fence_margin)
    assert 0.0 < dist < seq.fence_margin
    pick = CellPick(cell, w.view(0, None, (1,)), 0, (1,), 0.0, policy, seq, np.random.default_rng(0))
    cell.set_joints((0, 1), q)
    pick.q_cmd = q.copy()

    class Waited(Exception):
        """The fence asked the arm to wait."""

    def wait(seconds: float) -> None:
        raise Waited

    pick._hold = wait
    apart, closer = q.copy(), q.copy()
    apart[1], closer[1] = _tool_down(w, 1, y + 0.002), _tool_down(w, 1, y - 0.004)
    assert dist < w.arm_distance(apart, seq.fence_margin) < seq.fence_margin  # apart, but still inside the margin
    assert w.arm_distance(closer, seq.fence_margin) < dist
    pick.fence(apart)  # passes without waiting
    with pytest.raises(Waited):
        pick.fence(closer)


def test_the_way_home_is_judged_at_waypoints_close_enough_for_the_fence():
    """The fence and the sweep judge waypoints: a joint move home comes in steps of at most
    return_step_rad (coarser waypoints over a half turn let two arms pass through each other
    between checks), and short moves keep return_steps."""
    from mjx_grasp.cell import pick

    cfg = CellConfig()
    q0, q1 = np.zeros((2, 6)), np.zeros((2, 6))
    q1[0, 0], q1[1, 2] = math.pi, -0.3
    path = pick.joint_move(q0, q1, cfg)
    assert np.allclose(path[-1], q1) and not np.allclose(path[0], q0)
    steps = np.abs(np.diff(np.concatenate([q0[None], path]), axis=0)).max(axis=(1, 2))
    assert steps.max() <= cfg.return_step_rad + 1e-12 and len(path) > cfg.return_steps
    assert len(pick.joint_move(q0, q1 * 0.01, cfg)) == cfg.return_steps


def test_the_fence_counts_where_the_other_arm_is_as_well_as_where_it_is_commanded(conveyor_policy):
    """A servo lags its command: the other arm commanded far away but still physically close
    keeps this arm's command waiting (judged by the other's command alone, the arms could touch)."""
    require_rendering()
    import mujoco

    from mjx_grasp.cell import Cell
    from mjx_grasp.cell.pick import CellPick
    from mjx_grasp.config import SequenceConfig

    policy, trained = conveyor_policy
    seq = SequenceConfig()
    cell = Cell(policy, CellConfig(rate=30.0, minutes=0.2), seed=1, env=trained.env)
    w = cell.world
    near, target = w.home_q.copy(), w.home_q.copy()
    near[0] = _tool_down(w, 0, 0.0)  # arm 1 still here, over the middle of the belt ...
    target[1] = _tool_down(w, 1, 0.12)  # ... where arm 2's command would bring it within the margin
    target[0] = near[0]
    assert w.arm_distance(target, seq.fence_margin) < seq.fence_margin
    far = w.home_q.copy()
    far[1] = target[1]
    assert w.arm_distance(far, seq.fence_margin) >= seq.fence_margin  # arm 1 at home: no conflict
    cell.set_joints((0, 1), w.home_q)  # arm 1 commanded home ...
    w.data.qpos[w.index.arm_qpos[0]] = near[0]  # ... but its joints not there yet
    mujoco.mj_kinematics(w.model, w.data)
    pick = CellPick(cell, w.view(0, None, (1,)), 0, (1,), 0.0, policy, seq, np.random.default_rng(0))
    pick.q_cmd = w.home_q.copy()

    class Waited(Exception):
        """The fence asked the arm to wait."""

    def wait(seconds: float) -> None:
        raise Waited

    pick._hold = wait
    with pytest.raises(Waited):
        pick.fence(target)
    w.data.qpos[w.index.arm_qpos[0]] = w.home_q[0]  # arm 1 home at last: the command passes
    pick.fence(target)


def test_an_arm_that_could_not_get_home_is_brought_back_into_service(conveyor_policy):
    """An arm left out of service (its way home was stopped by the fence) is sent home again
    once the other arm is idle, and the run's log says when it was out and when it came back."""
    require_rendering()
    import mujoco

    from mjx_grasp import kinematics
    from mjx_grasp.cell import Cell
    from mjx_grasp.cell.pick import Homing
    from mjx_grasp.cell.report import summarize

    policy, trained = conveyor_policy
    cell = Cell(policy, CellConfig(rate=30.0, minutes=0.1), seed=2, env=trained.env)
    w = cell.world
    stopped, ok = kinematics.ik_near(np.array([0.6, -0.3, SCENE.belt_top + 0.05]) - np.array(SCENE.arm_bases[0]),
                                     w.home_q[0])
    assert ok
    cell.set_joints((0,), stopped[None])
    w.data.qpos[w.index.arm_qpos[0]] = stopped
    mujoco.mj_forward(w.model, w.data)
    cell.out_of_service[0] = "return home: test"
    cell.service_log.append([0, 0.0, None, "return home: test"])
    cell._stuck_views[0] = w.view(0, None, (0,))
    cell._send_home()  # arm 2 is idle: arm 1 goes home at once
    assert isinstance(cell.jobs[0], Homing) and 1 not in cell.jobs
    assert cell.running() == ()  # no object of it for the dispatcher's clash rule to judge
    cell.run(until=4.0)
    assert cell.out_of_service == {}
    assert cell.service_log[0][2] is not None and 0.0 < cell.service_log[0][2] < 4.0
    assert np.abs(w.data.qpos[w.index.arm_qpos[0]] - w.home_q[0]).max() < 0.01  # home
    assert len(cell.homings) == 1 and not cell.finished_jobs  # a homing is not a pick
    summary = summarize(cell)
    assert summary["arms_out_of_service"] == {}
    assert summary["out_of_service"][0]["until_s"] == pytest.approx(cell.service_log[0][2], abs=0.01)


def test_two_arms_stuck_within_the_fence_margin_are_parted_and_sent_home(conveyor_policy):
    """Both arms stopped on their ways home inside the fence's margin of each other (each was
    waiting for the other): with neither at work the cell sends both home in one move, which
    the fence lets through because it parts them; a two-arm pick's own fence would stop it."""
    require_rendering()

    from mjx_grasp.cell import Cell
    from mjx_grasp.config import SequenceConfig

    policy, trained = conveyor_policy
    seq = SequenceConfig()
    cell = Cell(policy, CellConfig(rate=30.0, minutes=0.1), seed=2, env=trained.env)
    w = cell.world
    q, _ = _arms_closing_in(w, 0.01)  # 1 cm apart, deep inside the margin
    assert 0.0 < w.arm_distance(q, seq.fence_margin) < 0.01
    _both_arms_stuck_at(cell, q)
    cell.run(until=5.0)
    _assert_both_back_home(cell)
    assert len(cell.homings) == 1 and cell.homings[0].arms == (0, 1) and not cell.arm_contacts


def _both_arms_stuck_at(cell, q: np.ndarray) -> None:
    """Both arms stopped at joint angles ``q`` (2, 6) and out of service, as after two ways home the fence stopped."""
    import mujoco

    w = cell.world
    cell.set_joints((0, 1), q)
    w.data.qpos[w.index.arm_qpos.ravel()] = q.ravel()
    mujoco.mj_forward(w.model, w.data)
    for a in range(2):
        cell.out_of_service[a] = "return home: test"
        cell.service_log.append([a, 0.0, None, "return home: test"])
        cell._stuck_views[a] = w.view(0, None, (a,))


def _assert_both_back_home(cell) -> None:
    w = cell.world
    assert cell.out_of_service == {} and all(e[2] is not None for e in cell.service_log)
    assert np.abs(w.data.qpos[w.index.arm_qpos.ravel()] - w.home_q.ravel()).max() < 0.01


# both arms behind their bases, stopped where every joint move home passes within the fence's
# margin of the other arm (a 4-a-minute run, seed 9191, ended with both arms out of service here)
STUCK_BEHIND = [[-2.918791, -1.124549, -1.103012, 0.656764, 1.570796, -0.886810],
                [-1.638810, -0.865519, -1.288949, 0.583672, 1.570796, 0.290631]]


def test_two_arms_stuck_behind_the_bases_go_home_folded(conveyor_policy):
    """Where the straight joint moves home (both at once, or either arm first) all pass within
    the fence's margin, an arm folded first (every joint but its base at home, then its base
    turned) sweeps past the other: the cell brings both back into service without a contact."""
    require_rendering()
    from mjx_grasp.cell import Cell
    from mjx_grasp.cell.pick import joint_move
    from mjx_grasp.config import SequenceConfig

    policy, trained = conveyor_policy
    margin = SequenceConfig().fence_margin
    cell = Cell(policy, CellConfig(rate=30.0, minutes=0.1), seed=2, env=trained.env)
    w = cell.world
    q = np.array(STUCK_BEHIND)
    assert w.arm_distance(q, margin) >= margin  # apart now ...
    straight = joint_move(q, w.home_q, CellConfig())  # ... but not on the joint move home
    assert min(w.arm_distance(p, margin) for p in straight) < margin
    _both_arms_stuck_at(cell, q)
    cell.run(until=8.0)
    _assert_both_back_home(cell)
    assert not cell.arm_contacts


@pytest.mark.long
def test_eval_renders_headless_when_mujoco_gl_is_not_set(tmp_path):
    """eval.py picks Mesa's EGL itself for the commands that render (mujoco reads MUJOCO_GL when
    it is first imported, which the command line's error types do before any command runs)."""
    require_rendering()
    import subprocess
    import sys

    env = {k: v for k, v in os.environ.items() if k != "MUJOCO_GL"}
    root = pathlib.Path(__file__).resolve().parents[1]
    video = tmp_path / "replay.mp4"
    runs = [["replay", "--reach", "ik", "--object", "wood", "--episodes", "1", "--video", str(video),
             "--video-size", "96", "64", "--json"],
            ["conveyor", str(CONVEYOR_POLICY), "--minutes", "0.05", "--rate", "60", "--seed", "3", "--json"]]
    for args in runs:
        done = subprocess.run([sys.executable, str(root / "eval.py"), *args], env=env, cwd=tmp_path,
                              capture_output=True, text=True, timeout=600)
        assert done.returncode == 0, done.stderr[-500:]
    assert video.stat().st_size > 1000
