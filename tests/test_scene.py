"""The scene: kinematics against an independent reference, loading, contacts, grasping."""

import mujoco
import numpy as np
import pytest

from mjx_grasp import kinematics, objects, scene
from mjx_grasp.config import SceneConfig
from mjx_grasp.modes import Mode


@pytest.fixture(scope="module")
def model() -> mujoco.MjModel:
    return scene.load_model()


@pytest.fixture(scope="module")
def index(model) -> scene.SceneIndex:
    return scene.SceneIndex.of(model)


def _base(arm: int) -> np.ndarray:
    t = np.eye(4)
    t[:3, 3] = SceneConfig().arm_bases[arm]
    return t


def test_forward_kinematics_matches_homogeneous_transforms(model, index):
    rng = np.random.default_rng(0)
    d = mujoco.MjData(model)
    lo, hi = kinematics.JOINT_LIMITS.T
    for _ in range(200):
        q = rng.uniform(lo, hi, size=(2, 6))
        d.qpos[index.arm_qpos.ravel()] = q.ravel()
        mujoco.mj_kinematics(model, d)
        for arm in range(2):
            anchors, tcp = kinematics.forward_kinematics(q[arm], _base(arm))
            np.testing.assert_allclose(d.xanchor[index.arm_joint_ids[arm]], anchors, atol=1e-9, rtol=0)
            np.testing.assert_allclose(d.site_xpos[index.tcp_site[arm]], tcp[:3, 3], atol=1e-9, rtol=0)
            np.testing.assert_allclose(d.site_xmat[index.tcp_site[arm]].reshape(3, 3), tcp[:3, :3], atol=1e-9)


def test_model_numbers_trace_to_the_urdf(model):
    # the limits and names the rest of the code relies on
    for p in scene.ARM_PREFIXES:
        for k in range(6):
            j = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_JOINT, f"{p}joint{k + 1}")
            assert j >= 0
            np.testing.assert_allclose(model.jnt_range[j], kinematics.JOINT_LIMITS[k], atol=1e-12)
    for body in ("belt", "platform", "placement"):
        assert mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, body) >= 0
    arm_mass = sum(model.body_mass[b] for b in range(model.nbody)
                   if (mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_BODY, b) or "").startswith("arm1_"))
    assert 23.0 < arm_mass < 28.0


def test_tool_down_ik_round_trip():
    rng = np.random.default_rng(1)
    p = np.stack([rng.uniform(0.3, 0.85, 2000), rng.uniform(-0.3, 0.5, 2000), rng.uniform(-0.2, 0.1, 2000)], -1)
    q, ok = kinematics.tool_down_ik(p, wrist3=rng.uniform(-3, 3, 2000))
    assert ok.mean() > 0.8
    for qi, pi in zip(q[ok][:300], p[ok][:300]):
        _, tcp = kinematics.forward_kinematics(qi)
        np.testing.assert_allclose(tcp[:3, 3], pi, atol=1e-9)
        np.testing.assert_allclose(tcp[:3, 2], [0, 0, -1], atol=1e-9)


def test_reach_model_has_the_same_geometry_as_the_full_scene(model, index):
    reach = scene.load_reach_model()
    assert reach.nbody < model.nbody and reach.njnt == model.njnt - 4  # fingers frozen, statics fused
    r_index = scene.SceneIndex.of(reach)
    d_full, d_reach = mujoco.MjData(model), mujoco.MjData(reach)
    mujoco.mj_resetDataKeyframe(model, d_full, 0)
    mujoco.mj_resetDataKeyframe(reach, d_reach, 0)
    rng = np.random.default_rng(5)
    for _ in range(5):
        q = rng.uniform(kinematics.JOINT_LIMITS[:, 0] / 2, kinematics.JOINT_LIMITS[:, 1] / 2, (2, 6))
        d_full.qpos[index.arm_qpos.ravel()] = q.ravel()
        d_reach.qpos[r_index.arm_qpos.ravel()] = q.ravel()
        mujoco.mj_kinematics(model, d_full)
        mujoco.mj_kinematics(reach, d_reach)
        for g in range(model.ngeom):
            name = mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_GEOM, g)
            h = mujoco.mj_name2id(reach, mujoco.mjtObj.mjOBJ_GEOM, name)
            assert h >= 0, name
            np.testing.assert_allclose(d_reach.geom_xpos[h], d_full.geom_xpos[g], atol=1e-12, err_msg=name)
            np.testing.assert_allclose(d_reach.geom_xmat[h], d_full.geom_xmat[g], atol=1e-12, err_msg=name)
        np.testing.assert_allclose(d_reach.site_xpos[r_index.tcp_site], d_full.site_xpos[index.tcp_site], atol=1e-12)
        np.testing.assert_allclose(d_reach.xanchor[r_index.arm_joint_ids], d_full.xanchor[index.arm_joint_ids], atol=1e-12)
    # MJX checks the same geom pairs (its pair list, private but the one it uses; fusing
    # bodies into the world could otherwise lift MuJoCo's parent-child filter)
    from mujoco.mjx._src.collision_driver import geom_pairs

    def candidate_pairs(m):
        gname = lambda g: mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_GEOM, int(g))
        return sorted(tuple(sorted((gname(a), gname(b)))) for a, b, _ in geom_pairs(m))
    assert len(candidate_pairs(model)) > 50 and candidate_pairs(reach) == candidate_pairs(model)


def _penetrating_pairs(geoms, dists, depth: float) -> set[tuple[int, int]]:
    """The geom pairs in contact deeper than ``depth`` (sorted ids)."""
    return {tuple(sorted((int(a), int(b)))) for (a, b), d in zip(geoms, dists) if d < -depth}


def test_mjx_kinematics_and_collisions_match_classic_mujoco():
    """The model the MJX environment runs, posed at home, in hand-made collisions (the arms
    meeting, an arm pushed into the belt) and at random joint angles: MJX (float32) and classic
    MuJoCo (float64) give the same poses and the same penetrating geom pairs."""
    import jax
    from mujoco import mjx

    from mjx_grasp.config import SceneConfig

    m = scene.load_reach_model()
    idx = scene.SceneIndex.of(m)
    mx = mjx.put_model(m)
    forward = jax.jit(lambda d: mjx.collision(mx, mjx.kinematics(mx, d)))
    d = mujoco.MjData(m)
    mujoco.mj_resetDataKeyframe(m, d, 0)
    sc = SceneConfig()
    home = d.qpos[idx.arm_qpos].copy()
    meet, into_belt = home.copy(), home.copy()
    for arm in range(2):  # both TCPs to one point between the arms
        meet[arm], ok = kinematics.tool_down_ik(np.array([0.6, 0.0, sc.belt_top + 0.15]) - np.array(sc.arm_bases[arm]))
        assert ok
    into_belt[0], ok = kinematics.tool_down_ik(np.array([0.6, -0.5, sc.belt_top - 0.05]) - np.array(sc.arm_bases[0]))
    assert ok
    rng = np.random.default_rng(0)
    lo, hi = kinematics.JOINT_LIMITS.T
    poses = [home, meet, into_belt, *rng.uniform(lo, hi, (12, 2, 6))]
    collided = []
    for q in poses:
        d.qpos[idx.arm_qpos.ravel()] = q.ravel()
        mujoco.mj_kinematics(m, d)
        mujoco.mj_collision(m, d)
        dx = forward(mjx.put_data(m, d))
        # float32 carries a relative error of 1.2e-7 per operation; a geom's pose composes about
        # ten rigid transforms of links under 1 m, so its error stays below ~1e-6; 1e-5 keeps
        # a 10x margin and still catches a wrong axis, offset or joint order (errors of mm or more)
        for field in ("xpos", "xmat", "xanchor", "site_xpos", "geom_xpos", "geom_xmat"):
            want = getattr(d, field)
            np.testing.assert_allclose(np.asarray(getattr(dx, field)).reshape(want.shape), want, atol=1e-5, err_msg=field)
        # the environment reads only whether a pair penetrates; a pair within 0.1 mm of touching
        # may fall either way between float32 and float64 (and between the two collision codes)
        contact = dx._impl.contact
        classic = [(c.geom1, c.geom2) for c in d.contact[: d.ncon]], d.contact.dist[: d.ncon]
        assert _penetrating_pairs(*classic, 1e-4) <= _penetrating_pairs(contact.geom, np.asarray(contact.dist), 0.0)
        assert _penetrating_pairs(contact.geom, np.asarray(contact.dist), 1e-4) <= _penetrating_pairs(*classic, 0.0)
        collided.append(d.ncon > 0)
    assert collided[:3] == [False, True, True]  # home is free, the hand-made collisions collide
    assert 0 < sum(collided[3:]) < len(poses) - 3  # random poses of both kinds


def test_no_contact_at_home(model):
    d = mujoco.MjData(model)
    mujoco.mj_resetDataKeyframe(model, d, 0)
    mujoco.mj_forward(model, d)
    assert d.ncon == 0


def test_adjacent_links_are_filtered(model):
    from mujoco.mjx._src import collision_driver

    pairs = {tuple(sorted((model.geom_bodyid[a], model.geom_bodyid[b]))) for a, b, *_ in collision_driver.geom_pairs(model)}
    for a, b in pairs:
        assert model.body_parentid[a] != b and model.body_parentid[b] != a


def test_regenerating_the_scene_gives_the_same_model(model):
    regenerated = mujoco.MjModel.from_xml_string(scene.scene_xml())
    committed = scene.SCENE_XML.read_text()
    assert scene.scene_xml() == committed
    for field in ("body_pos", "body_quat", "geom_size", "geom_contype", "geom_conaffinity", "jnt_range", "body_mass"):
        np.testing.assert_array_equal(getattr(regenerated, field), getattr(model, field))


def test_belt_height_is_the_best_on_the_grid():
    best = SceneConfig().belt_top
    here = scene.reachable_fraction()
    for dh in (-0.02, 0.02):
        assert scene.reachable_fraction(SceneConfig(belt_top=best + dh)) <= here
    assert here > 0.9


def test_gripper_closes_on_a_50mm_box_and_holds_it_while_lifting():
    spec = scene.build_spec()
    cfg = SceneConfig()
    base = np.array(cfg.arm_bases[0])
    grasp_xy = np.array([0.6, -0.45])
    half = 0.025
    top = cfg.belt_top
    q_pre, ok1 = kinematics.tool_down_ik(np.r_[grasp_xy, top + 0.15] - base)
    q_grasp, ok2 = kinematics.tool_down_ik(np.r_[grasp_xy, top + half] - base)
    q_lift, ok3 = kinematics.tool_down_ik(np.r_[grasp_xy, top + 0.2] - base)
    assert ok1 and ok2 and ok3
    _, tcp = kinematics.forward_kinematics(q_grasp, np.eye(4))
    yaw = np.arctan2(tcp[1, 1], tcp[0, 1])  # finger axis (tool y) in the world
    body = spec.worldbody.add_body(name="cube", pos=[*grasp_xy, top + half], quat=[np.cos(yaw / 2), 0, 0, np.sin(yaw / 2)])
    body.add_freejoint(name="cube")
    g = body.add_geom(name="cube", type=mujoco.mjtGeom.mjGEOM_BOX, size=[half] * 3, density=2500, friction=[1.0, 0.02, 0.001])
    g.contype, g.conaffinity = scene.OBJECT_BIT, scene.OBJECT_BIT | scene.CARRIER_BIT | scene.FINGER_BITS[0]
    m = spec.compile()
    d = mujoco.MjData(m)
    idx = scene.SceneIndex.of(m)
    mujoco.mj_resetDataKeyframe(m, d, 0)
    cube = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, "cube")
    d.qpos[idx.arm_qpos[0]] = q_pre
    d.ctrl[idx.arm_act[0]] = q_pre
    d.qpos[m.jnt_qposadr[mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, "cube")]:][:3] = [*grasp_xy, top + half]

    def drive(q_from, q_to, fingers, steps):
        for k in range(steps):
            d.ctrl[idx.arm_act[0]] = q_from + (q_to - q_from) * min(1.0, (k + 1) / (0.7 * steps))
            d.ctrl[idx.finger_act[0]] = fingers
            mujoco.mj_step(m, d)

    drive(q_pre, q_pre, 0.07, 200)
    drive(q_pre, q_grasp, 0.07, 1000)
    drive(q_grasp, q_grasp, 0.0, 500)
    finger_geoms = {mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, f"arm1_finger_{s}") for s in ("left", "right")}
    touching = {c.geom1 for c in d.contact[: d.ncon]} | {c.geom2 for c in d.contact[: d.ncon]}
    assert finger_geoms <= touching
    z0 = d.xpos[cube, 2]
    drive(q_grasp, q_lift, 0.0, 1500)
    lifted = d.xpos[cube, 2] - z0
    tcp_now = d.site_xpos[idx.tcp_site[0]]
    assert lifted > 0.15
    assert np.linalg.norm(d.xpos[cube] - tcp_now) < 0.02


@pytest.mark.parametrize("kind,grasp", [("gangue", "single"), ("wood", "single"), ("long_wood", "dual"),
                                        ("rod", "dual"), ("coal", "single")])
def test_object_classification(kind, grasp):
    rng = np.random.default_rng(7)
    for _ in range(40):
        obj = objects.make_object(kind, rng)
        assert obj.grasp.label == grasp, (kind, obj.mbb.extents)
        assert obj.mesh.is_convex and len(obj.mesh.vertices) <= objects.MJX_MAX_HULL_VERTICES
        e = obj.mbb.extents
        assert e[0] >= e[1] >= e[2] > 0
        if kind == "rod":
            assert 0.018 - 1e-4 <= e[2] <= 0.022 + 1e-4 and obj.shape.value == "rod"
        if kind == "gangue":
            assert 0.04 <= e[0] <= 0.2 and obj.shape.value == "block"


def test_classification_rule_on_hand_built_boxes():
    assert objects.classify(np.array([0.1, 0.09, 0.08])) == (objects.Shape.BLOCK, Mode.SINGLE)
    assert objects.classify(np.array([0.8, 0.02, 0.02])) == (objects.Shape.ROD, Mode.DUAL)
    assert objects.classify(np.array([0.2, 0.08, 0.03]))[1] == Mode.SINGLE  # flat plank, fits
    assert objects.classify(np.array([0.5, 0.3, 0.05]))[1] == Mode.DUAL  # wide board


def test_minimum_bounding_box_of_a_rotated_box():
    box = objects.trimesh.creation.box((0.3, 0.1, 0.05))
    box.apply_transform(objects.trimesh.transformations.random_rotation_matrix(np.random.default_rng(3).random(3)))
    mbb = objects.minimum_bounding_box(box)
    np.testing.assert_allclose(mbb.extents, [0.3, 0.1, 0.05], atol=1e-6)


def test_objects_become_mjcf_meshes_that_mjx_accepts():
    from mujoco import mjx

    spec = mujoco.MjSpec()
    rng = np.random.default_rng(0)
    for i, kind in enumerate(objects.MAKERS):
        objects.add_to_spec(spec, objects.make_object(kind, rng), f"obj{i}", (i, 0, 0.1), (1, 0, 0, 0))
    m = spec.compile()
    assert m.nmesh == len(objects.MAKERS)
    mjx.put_model(m)
