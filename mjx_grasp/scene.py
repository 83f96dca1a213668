"""The two-arm conveyor cell as MJCF: generated from ``models/cr5.xml`` with ``mujoco.MjSpec``.

``python -m mjx_grasp.scene`` rewrites ``models/scene.xml``; the committed file is the
contract, and a test checks that regenerating it gives the same model.

Collision filtering (what keeps MJX collision affordable: MJX has no broadphase, so every
candidate pair costs every step). Bits of contype / conaffinity:
  1 platform and placement table     2 the cell floor (belt top plane)     512 coal lumps
  64 free objects (pick-and-place scene)    1024 the belt and placement boxes that carry objects
  4 / 8    arm1 / arm2 distal links (forearm, wrists, palm)
  16 / 32  arm1 / arm2 proximal links (shoulder, upper arm)
  128 / 256 arm1 / arm2 fingers
Pairs that can happen: distal-distal across arms, distal-proximal across arms, distal and
upper arm against platform / belt, distal against coal, fingers against belt and objects, plus
explicit self-collision pairs (palm and wrist against the shoulder and upper arm of the same
arm). Adjacent links never collide (MuJoCo's parent-child filter, and non-adjacent pairs within
an arm are only the explicit ones).
"""

from __future__ import annotations

import argparse
import pathlib
from dataclasses import dataclass

import mujoco
import numpy as np

from mjx_grasp import kinematics
from mjx_grasp.config import EnvConfig, SceneConfig
from mjx_grasp.files import atomic_write

MODELS_DIR = pathlib.Path(__file__).resolve().parent.parent / "models"
ARM_XML = MODELS_DIR / "cr5.xml"
SCENE_XML = MODELS_DIR / "scene.xml"
ARM_PREFIXES = ("arm1_", "arm2_")
N_ARM_JOINTS = 6

WORLD_BIT, BELT_BIT, COAL_BIT, OBJECT_BIT, CARRIER_BIT = 1, 2, 512, 64, 1024
DISTAL_BITS, PROXIMAL_BITS, FINGER_BITS = (4, 8), (16, 32), (128, 256)
PLACEMENT_RIM_HALF_THICKNESS = 0.01
# geoms of one arm that are checked against its own shoulder / upper arm
SELF_PAIRS = (("palm", "shoulder"), ("palm", "upper_arm"), ("wrist2", "upper_arm"), ("wrist2", "shoulder"))


def _masks(kind: str, arm: int) -> tuple[int, int]:
    other = 1 - arm
    if kind == "distal":
        return DISTAL_BITS[arm], WORLD_BIT | BELT_BIT | COAL_BIT | DISTAL_BITS[other] | PROXIMAL_BITS[other]
    if kind == "proximal":
        return PROXIMAL_BITS[arm], BELT_BIT | DISTAL_BITS[other]
    if kind == "shoulder":  # sits on the platform; only the arm's own wrist can reach it
        return 0, 0
    if kind == "finger":
        return FINGER_BITS[arm], BELT_BIT | OBJECT_BIT
    raise ValueError(kind)


def _geom_kind(name: str) -> str | None:
    if name == "shoulder":
        return "shoulder"
    if name == "upper_arm":
        return "proximal"
    if name in ("forearm", "wrist1", "wrist2", "palm"):
        return "distal"
    if name.startswith("finger"):
        return "finger"
    return None


def _box(body: mujoco.MjsBody, name: str, half: tuple[float, float, float], pos: tuple[float, float, float],
         rgba: tuple[float, float, float, float], contype: int, conaffinity: int) -> mujoco.MjsGeom:
    g = body.add_geom(name=name, type=mujoco.mjtGeom.mjGEOM_BOX, size=list(half), pos=list(pos), rgba=list(rgba))
    g.contype, g.conaffinity = contype, conaffinity
    return g


def build_spec(scene: SceneConfig = SceneConfig(), env: EnvConfig = EnvConfig()) -> mujoco.MjSpec:
    """The two-arm cell as an MjSpec (both arms attached from ``models/cr5.xml``)."""
    spec = mujoco.MjSpec()
    spec.modelname = "mjx_grasp_scene"
    spec.compiler.degree = False
    spec.option.timestep = 0.002
    spec.option.integrator = mujoco.mjtIntegrator.mjINT_IMPLICITFAST
    spec.visual.global_.offwidth = 1280
    spec.visual.global_.offheight = 720
    # the one overhead light leaves the sides of the arms dark in the overview camera
    spec.visual.headlight.ambient = [0.35, 0.35, 0.35]
    spec.visual.headlight.diffuse = [0.55, 0.55, 0.55]
    world = spec.worldbody
    spec.add_texture(name="grid", type=mujoco.mjtTexture.mjTEXTURE_2D, builtin=mujoco.mjtBuiltin.mjBUILTIN_CHECKER,
                     rgb1=[0.25, 0.27, 0.3], rgb2=[0.3, 0.32, 0.35], width=300, height=300)
    spec.add_material(name="floor", textures=["", "grid"], texrepeat=[8, 8])
    floor = world.add_geom(name="floor", type=mujoco.mjtGeom.mjGEOM_PLANE, size=[3, 3, 0.05], pos=[0, 0, -0.6],
                           material="floor")
    floor.contype, floor.conaffinity = 0, 0
    world.add_light(pos=[0.3, 0, 2.5], dir=[0, 0, -1], diffuse=[0.8, 0.8, 0.8])
    world.add_camera(name="overview", pos=[1.9, -1.6, 1.3], xyaxes=[0.64, 0.77, 0, -0.33, 0.28, 0.9])

    px, py, pz = scene.platform_half
    platform = world.add_body(name="platform")
    _box(platform, "platform", (px, py, pz), (0, 0, -pz), (0.45, 0.45, 0.5, 1), WORLD_BIT, OBJECT_BIT)

    bx0, bx1 = scene.belt_x
    by0, by1 = scene.belt_y
    half_t = scene.belt_thickness / 2
    belt = world.add_body(name="belt")
    # The belt box carries objects; the arms collide with the plane of its top face instead,
    # which is also the placement table's top: no arm may go below it anywhere in the cell, and
    # capsule-plane tests are far cheaper in MJX than capsule-box ones.
    _box(belt, "belt", ((bx1 - bx0) / 2, (by1 - by0) / 2, half_t), ((bx0 + bx1) / 2, (by0 + by1) / 2, scene.belt_top - half_t),
         (0.08, 0.08, 0.08, 1), CARRIER_BIT, OBJECT_BIT)
    cell_floor = belt.add_geom(name="cell_floor", type=mujoco.mjtGeom.mjGEOM_PLANE, size=[1.5, 1.5, 0.05],
                               pos=[0.0, 0.0, scene.belt_top], rgba=[0, 0, 0, 0])
    cell_floor.contype, cell_floor.conaffinity, cell_floor.group = BELT_BIT, 0, 4

    qx0, qx1 = scene.placement_x
    place = world.add_body(name="placement")
    cx, cy, hx, hy = (qx0 + qx1) / 2, (by0 + by1) / 2, (qx1 - qx0) / 2, (by1 - by0) / 2
    # Arms meet the placement table through the cell floor plane; the boxes carry objects.
    _box(place, "placement", (hx, hy, half_t), (cx, cy, scene.belt_top - half_t), (0.35, 0.45, 0.35, 1), CARRIER_BIT, OBJECT_BIT)
    rim, rh = PLACEMENT_RIM_HALF_THICKNESS, scene.placement_rim_height / 2
    for name, half, pos in (("rim_near", (rim, hy, rh), (qx1 - rim, cy, scene.belt_top + rh)),
                            ("rim_far", (rim, hy, rh), (qx0 + rim, cy, scene.belt_top + rh)),
                            ("rim_left", (hx, rim, rh), (cx, by0 + rim, scene.belt_top + rh)),
                            ("rim_right", (hx, rim, rh), (cx, by1 - rim, scene.belt_top + rh))):
        _box(place, name, half, pos, (0.35, 0.45, 0.35, 1), CARRIER_BIT, OBJECT_BIT)

    # Coal lumps of the reaching scene: capsule proxies lying on the belt (cheap capsule-capsule
    # tests in MJX); their radius and length come in several sizes, position and yaw per episode.
    for i, (radius, half_len) in enumerate(scene.coal_sizes):
        lump = world.add_body(name=f"coal{i}", mocap=True, pos=[0.0, 0.0, scene.coal_parking_z - i])
        g = lump.add_geom(name=f"coal{i}", type=mujoco.mjtGeom.mjGEOM_CAPSULE, size=[radius, half_len, 0],
                          quat=[1, 0, 1, 0], rgba=[0.05, 0.05, 0.06, 1])
        g.contype, g.conaffinity = COAL_BIT, OBJECT_BIT

    for arm, (prefix, base) in enumerate(zip(ARM_PREFIXES, scene.arm_bases)):
        child = mujoco.MjSpec.from_file(str(ARM_XML))
        for geom in child.geoms:
            kind = _geom_kind(geom.name)
            if kind is not None:
                geom.contype, geom.conaffinity = _masks(kind, arm)
        frame = world.add_frame(pos=list(base))
        frame.attach_body(child.body("base"), prefix, "")
    for prefix in ARM_PREFIXES:
        for g1, g2 in SELF_PAIRS:
            spec.add_pair(geomname1=prefix + g1, geomname2=prefix + g2)

    home = kinematics.apply_tool_down(np.array(env.home_pose))
    open_fingers = 0.07
    qpos = np.concatenate([np.concatenate([home, [open_fingers, open_fingers]]) for _ in ARM_PREFIXES])
    spec.add_key(name="home", qpos=qpos.tolist(), ctrl=qpos.tolist(),
                 mpos=np.array([[0.0, 0.0, scene.coal_parking_z - i] for i in range(len(scene.coal_sizes))]).ravel().tolist(),
                 mquat=np.tile([1.0, 0, 0, 0], len(scene.coal_sizes)).tolist())
    return spec


def scene_xml(scene: SceneConfig = SceneConfig(), env: EnvConfig = EnvConfig()) -> str:
    """The generated MJCF text, with a header saying how it was made."""
    spec = build_spec(scene, env)
    spec.compile()
    frac = reachable_fraction(scene, env)
    header = (
        "<!-- Generated by `python -m mjx_grasp.scene` from models/cr5.xml: do not edit by hand.\n"
        f"     Belt top at z = {scene.belt_top:.3f} m: {100 * frac:.1f} % of each arm's belt area is reachable with the\n"
        f"     tool pointing down over the target-height band {env.target_height} m above the belt\n"
        "     (mjx_grasp.scene.reachable_fraction; the best belt height on a 0.01 m grid). -->\n"
    )
    return header + spec.to_xml()


def write_scene(path: pathlib.Path = SCENE_XML) -> pathlib.Path:
    """(Re)write the committed scene file atomically."""
    return atomic_write(path, scene_xml())


def _scene_file(path: pathlib.Path | str) -> str:
    path = pathlib.Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"scene file not found: {path}")
    return str(path)


def load_model(path: pathlib.Path | str = SCENE_XML) -> mujoco.MjModel:
    return mujoco.MjModel.from_xml_path(_scene_file(path))


def load_reach_model(path: pathlib.Path | str = SCENE_XML) -> mujoco.MjModel:
    """The scene as the reaching environment (MJX and its classic twin) sees it: each finger
    fixed at its home opening, and every body without a joint fused into its parent.

    Reaching never moves the fingers. Without their slide joints, coupling and actuators,
    MJX's kinematics has one joint type and one tree level less to compile (the
    fused scene has 17 bodies instead of 26): measured in paired runs, the env step compiles
    1.5-2 s faster.
    Geometry is unchanged: tests/test_scene.py compares every geom's pose with the full scene."""
    spec = mujoco.MjSpec.from_file(_scene_file(path))
    full = spec.compile()  # the scene as written, for the home pose
    home = {mujoco.mj_id2name(full, mujoco.mjtObj.mjOBJ_JOINT, j): full.key_qpos[0, full.jnt_qposadr[j]]
            for j in range(full.njnt)}
    fingers = [j for j in spec.joints if j.type == mujoco.mjtJoint.mjJNT_SLIDE and "finger" in j.name]
    names = {j.name for j in fingers}
    for e in list(spec.equalities):
        if e.name1 in names or e.name2 in names:
            spec.delete(e)
    for a in list(spec.actuators):
        if a.target in names:
            spec.delete(a)
    for x in list(spec.excludes):  # pairs of fingers that can no longer move apart
        if "finger" in x.bodyname1 and "finger" in x.bodyname2:
            spec.delete(x)
    for j in fingers:
        body = j.parent
        quat = np.asarray(body.quat, float)
        rot = np.zeros(9)
        mujoco.mju_quat2Mat(rot, quat / np.linalg.norm(quat))
        body.pos = np.asarray(body.pos) + rot.reshape(3, 3) @ (np.asarray(j.axis) / np.linalg.norm(j.axis)) * home[j.name]
        spec.delete(j)
    kept_joints = [j.name for j in spec.joints]
    kept_acts = [a.name for a in spec.actuators]
    for key in spec.keys:
        key.qpos = [home[n] for n in kept_joints]
        key.ctrl = [full.key_ctrl[0, mujoco.mj_name2id(full, mujoco.mjtObj.mjOBJ_ACTUATOR, n)] for n in kept_acts]
    spec.compiler.fusestatic = True
    return spec.compile()


# --------------------------------------------------------------------------- reachability ---
def arm_area(scene: SceneConfig, arm: int) -> tuple[tuple[float, float], tuple[float, float]]:
    """x and y bounds of arm ``arm``'s half of the belt (arm 0: y < 0, arm 1: y > 0)."""
    y0, y1 = scene.belt_y
    mid = (y0 + y1) / 2
    return scene.belt_x, ((y0, mid) if arm == 0 else (mid, y1))


def reachable_fraction(scene: SceneConfig = SceneConfig(), env: EnvConfig = EnvConfig(), n: int = 60) -> float:
    """Fraction of arm 1's belt area (a grid over x, y and the target-height band) that is
    reachable with the tool down and lies within the reach bound; arm 2 is its mirror image."""
    (x0, x1), (y0, y1) = arm_area(scene, 0)
    xs, ys, hs = np.meshgrid(np.linspace(x0, x1, n), np.linspace(y0, y1, n),
                             np.linspace(*env.target_height, 7), indexing="ij")
    base = np.array(scene.arm_bases[0])
    p = np.stack([xs.ravel(), ys.ravel(), scene.belt_top + hs.ravel()], -1) - base
    _, ok = kinematics.tool_down_ik(p)
    ok &= np.linalg.norm(p, axis=-1) <= scene.max_reach
    return float(ok.mean())


@dataclass(frozen=True)
class SceneIndex:
    """Ids of the named parts of a compiled scene, looked up once."""

    arm_qpos: np.ndarray  # (2, 6) qpos addresses of the arm joints
    arm_dof: np.ndarray  # (2, 6)
    arm_joint_ids: np.ndarray  # (2, 6)
    finger_qpos: np.ndarray  # (2, 2)
    arm_act: np.ndarray  # (2, 6) actuator ids
    finger_act: np.ndarray  # (2, 2)
    tcp_site: np.ndarray  # (2,)
    coal_mocap: np.ndarray  # (n_coal,) mocap ids
    geom_arm: np.ndarray  # (ngeom,) 0 / 1 for arm geoms, -1 otherwise

    @staticmethod
    def of(m: mujoco.MjModel) -> SceneIndex:
        def jid(name: str) -> int:
            return mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, name)

        def aid(name: str) -> int:
            return mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_ACTUATOR, name)

        joints = np.array([[jid(f"{p}joint{k + 1}") for k in range(N_ARM_JOINTS)] for p in ARM_PREFIXES])
        # -1 where the model has no finger joints (load_reach_model)
        fingers = np.array([[jid(f"{p}finger_left"), jid(f"{p}finger_right")] for p in ARM_PREFIXES])
        coal = []
        i = 0
        while (b := mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, f"coal{i}")) >= 0:
            coal.append(m.body_mocapid[b])
            i += 1
        geom_arm = np.full(m.ngeom, -1)
        for g in range(m.ngeom):
            name = mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_GEOM, g) or ""
            for a, p in enumerate(ARM_PREFIXES):
                if name.startswith(p):
                    geom_arm[g] = a
        return SceneIndex(
            arm_qpos=m.jnt_qposadr[joints], arm_dof=m.jnt_dofadr[joints], arm_joint_ids=joints,
            finger_qpos=np.where(fingers >= 0, m.jnt_qposadr[fingers], -1),
            arm_act=np.array([[aid(f"{p}joint{k + 1}") for k in range(N_ARM_JOINTS)] for p in ARM_PREFIXES]),
            finger_act=np.array([[aid(f"{p}finger_left"), aid(f"{p}finger_right")] for p in ARM_PREFIXES]),
            tcp_site=np.array([mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_SITE, f"{p}tcp") for p in ARM_PREFIXES]),
            coal_mocap=np.array(coal), geom_arm=geom_arm,
        )


def main() -> None:
    parser = argparse.ArgumentParser(description="Regenerate models/scene.xml from models/cr5.xml.")
    parser.add_argument("--out", type=pathlib.Path, default=SCENE_XML)
    parser.add_argument("--belt-sweep", action="store_true", help="print the reachable fraction per belt height")
    args = parser.parse_args()
    if args.belt_sweep:
        for h in np.arange(-0.35, 0.11, 0.01):
            print(f"belt_top={h:+.2f}  reachable={reachable_fraction(SceneConfig(belt_top=float(h))):.4f}")
        return
    print(f"wrote {write_scene(args.out)}")


if __name__ == "__main__":
    main()
