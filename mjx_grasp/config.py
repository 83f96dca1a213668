"""Every number of the pipeline, in one place, with the SPEC's defaults.

Config objects are frozen dataclasses (hashable, so jitted functions can close over them).
``validate()`` turns a bad value into one clear ``ConfigError``; presets live at the bottom.
"""

from __future__ import annotations

import dataclasses
import json
from dataclasses import dataclass, field
from typing import Any

from mjx_grasp import kinematics


class ConfigError(ValueError):
    """A configuration value out of range; the message names the field."""


def _check(cond: bool, msg: str) -> None:
    if not cond:
        raise ConfigError(msg)


# --------------------------------------------------------------------------------- scene ----
@dataclass(frozen=True)
class SceneConfig:
    """Geometry of the conveyor cell (SPEC 1), world frame, metres."""

    arm_bases: tuple[tuple[float, float, float], ...] = ((0.0, -0.5, 0.0), (0.0, 0.5, 0.0))
    platform_half: tuple[float, float, float] = (0.25, 0.75, 0.25)  # x, y, z half sizes; top at z=0
    belt_x: tuple[float, float] = (0.4, 0.9)
    belt_y: tuple[float, float] = (-0.75, 0.75)
    # Belt top height. Chosen by ``mjx_grasp.scene.reachable_fraction`` so that the most of each
    # arm's belt area is reachable with the tool down over the target-height band below.
    belt_top: float = -0.22
    belt_thickness: float = 0.05
    placement_x: tuple[float, float] = (-0.9, -0.4)
    placement_rim_height: float = 0.03
    max_reach: float = kinematics.MAX_REACH
    # Coal-lump slots of the reaching scene: (radius, half length) of capsules lying on the belt,
    # moved and turned per episode; an episode uses a random subset of them.
    coal_sizes: tuple[tuple[float, float], ...] = ((0.03, 0.03), (0.04, 0.05), (0.05, 0.04), (0.06, 0.06))
    coal_parking_z: float = -2.0  # inactive lumps wait here, far from every arm


# ------------------------------------------------------------------------------- reward -----
@dataclass(frozen=True)
class RewardConfig:
    """Multi-factor reward (SPEC 3, Eq. 14-19); each term can be switched off."""

    use_distance: bool = True
    use_collision: bool = True
    use_guidance: bool = True
    use_done: bool = True
    alpha: float = 1.0
    add_thresholds: tuple[float, ...] = (0.2, 0.1, 0.01)
    add_values: tuple[float, ...] = (0.1, 0.2, 0.3)
    collision_penalty: float = 1.0
    guidance_closer: float = 0.05
    guidance_farther: float = -0.1
    done_bonus: float = 10.0
    done_radius: float = 0.01
    done_hold_steps: int = 50

    def validate(self) -> None:
        _check(self.alpha >= 0, f"reward.alpha must be >= 0, got {self.alpha}")
        _check(len(self.add_thresholds) == len(self.add_values), "reward.add_thresholds and add_values differ in length")
        _check(self.done_radius > 0, f"reward.done_radius must be > 0, got {self.done_radius}")
        _check(self.done_hold_steps >= 1, f"reward.done_hold_steps must be >= 1, got {self.done_hold_steps}")


# ---------------------------------------------------------------------------------- env -----
@dataclass(frozen=True)
class EnvConfig:
    """The reaching MDP (SPEC 3)."""

    episode_length: int = 256
    # Target sampling (Eq. 1): coal boxes grown by this margin are forbidden.
    coal_margin: float = 0.03
    p_primary: float = 0.7
    # Primary region = the part of the arm's area within this horizontal distance of its base.
    primary_radius: float = 0.65
    target_height: tuple[float, float] = (0.08, 0.20)  # pre-grasp height above the belt top
    n_coal: tuple[int, int] = (2, 4)  # lumps per episode, inclusive range
    sample_candidates: int = 64  # rejection-sampling draws per target (vectorised)
    # Task mix: probability of a dual-arm (rod) task; single tasks pick either arm.
    p_dual: float = 0.5
    # Dual tasks: a rod lying across both areas; its two grasp points, one per arm.
    rod_grasp_separation: tuple[float, float] = (0.35, 0.7)
    rod_max_angle: float = 0.35  # rad, from the belt direction (y)
    # Actions (Eq. 5-6).
    action_low: float = -1.0
    action_high: float = 1.0
    step_size: float = 0.2  # rad per unit action per step; the trainer schedules it
    action_noise: float = 0.0  # sigma of Gaussian noise on the executed action (robustness)
    home_pose: tuple[float, ...] = (0.0, -0.6, -1.6, 0.0, 0.0, 0.0)  # r3, r4 from the constraint
    physics: str = "kinematic"  # "kinematic" (default, measured fastest) or "dynamic"
    dynamic_substeps: int = 10  # mjx.step calls per env step in the dynamic mode
    reward: RewardConfig = field(default_factory=RewardConfig)

    def validate(self) -> None:
        _check(self.episode_length >= 1, f"env.episode_length must be >= 1, got {self.episode_length}")
        _check(0.0 <= self.p_primary <= 1.0, f"env.p_primary must be in [0, 1], got {self.p_primary}")
        _check(0.0 <= self.p_dual <= 1.0, f"env.p_dual must be in [0, 1], got {self.p_dual}")
        _check(self.coal_margin >= 0, f"env.coal_margin must be >= 0, got {self.coal_margin}")
        _check(self.step_size > 0, f"env.step_size must be > 0, got {self.step_size}")
        _check(self.action_noise >= 0, f"env.action_noise must be >= 0, got {self.action_noise}")
        _check(self.action_low < self.action_high, "env.action_low must be below env.action_high")
        _check(self.physics in ("kinematic", "dynamic"), f"env.physics must be 'kinematic' or 'dynamic', got {self.physics!r}")
        _check(1 <= self.n_coal[0] <= self.n_coal[1], f"env.n_coal must be an increasing range >= 1, got {self.n_coal}")
        _check(self.sample_candidates >= 1, "env.sample_candidates must be >= 1")
        _check(len(self.home_pose) == 6, "env.home_pose needs 6 angles")
        self.reward.validate()


def to_dict(cfg: Any) -> dict[str, Any]:
    """Plain-JSON view of a config dataclass (tuples become lists)."""
    return json.loads(json.dumps(dataclasses.asdict(cfg)))


# ----------------------------------------------------------------------------- sequence -----
@dataclass(frozen=True)
class SequenceConfig:
    """The scripted grasp, lift, transfer and place of the classic-MuJoCo replay (SPEC 5)."""

    # A control step is a blocking joint move, like the CR5 controller's own MovJ: the position
    # actuators get the new set-point and physics runs (2 ms steps) until every arm joint is
    # within ``settle_tolerance`` of it, at least ``control_substeps`` steps (40 ms keeps the
    # policy's 0.1 rad steps below the CR5's pi rad/s) and at most ``max_substeps``. Without
    # the settling, the servo lag of the heavy arm turned the policy's approach into a limit
    # cycle 3 cm from the target (the policy was trained on joints that reach their set-point).
    # Near full stretch the policy holds about 8 mm from a target, so the servo error must stay
    # well below the 1 cm hold radius: at 2e-3 rad (1.7 mm at the TCP) 3 of 100 block episodes
    # never held 50 steps in a row there; at 5e-4 rad each reached in its kinematic step count.
    control_substeps: int = 20
    max_substeps: int = 200
    settle_tolerance: float = 5e-4  # rad
    # The scripted phases follow their waypoints without stopping, no joint faster than this.
    script_joint_speed: float = 0.5  # rad/s
    integral_gain: float = 0.5  # per control step: the joint controller's integral action
    interp_steps: int = 100  # N of the paper's Eq. 27-41 (lift, transfer, place)
    align_steps: int = 25  # joint-space move from the reached pose to the grasp yaw
    descend_steps: int = 50
    grip_max_steps: int = 50  # close until both fingers hold, at most this long
    grip_settle_steps: int = 5  # steps both fingers must keep contact before lifting
    open_steps: int = 25
    retreat_steps: int = 50
    settle_steps: int = 50  # after retreating: the object must come to rest
    # Lift above the grasp height: the object's bottom then clears the platform top (z = 0,
    # 0.22 m above the belt) by ~8 cm on the way to the placement area.
    lift_height: float = 0.30
    retreat_height: float = 0.12
    fingertip_clearance: float = 0.005  # fingertips above the belt at the grasp
    palm_clearance: float = 0.012  # object top below the palm at the grasp
    pregrasp_clearance: float = 0.08  # fingertips above the object top at the pre-grasp point (the policy never saw the object: approach from well above it)
    place_clearance: float = 0.008  # release this far above the table
    rod_end_margin: float = 0.06  # dual grasp points at least this far in from the ends
    rod_separations: tuple[float, ...] = (0.7, 0.6, 0.5, 0.4)  # grasp separations tried, widest first
    fence_margin: float = 0.03  # the virtual fence: min distance between the two arms' links
    # Dropped = the fingers lost the object for this many control steps, or it moved this far
    # in the gripper frame (out of the grip even if a finger still brushes it). Smaller shifts
    # with the fingers holding are slip, reported as max_slip_mm.
    lost_contact_steps: int = 5
    drop_distance: float = 0.05
    rest_speed: float = 0.02  # m/s: the object is at rest below this speed
    plan_tries: int = 50  # object poses drawn before a task is declared infeasible

    def validate(self) -> None:
        for name in ("control_substeps", "interp_steps", "align_steps", "descend_steps", "grip_max_steps",
                     "open_steps", "retreat_steps", "settle_steps", "plan_tries"):
            _check(getattr(self, name) >= 1, f"sequence.{name} must be >= 1, got {getattr(self, name)}")
        _check(self.lift_height > 0, f"sequence.lift_height must be > 0, got {self.lift_height}")
        _check(self.fence_margin >= 0, f"sequence.fence_margin must be >= 0, got {self.fence_margin}")
        _check(len(self.rod_separations) >= 1 and all(s > 0 for s in self.rod_separations),
               "sequence.rod_separations needs positive values")


# -------------------------------------------------------------------------------- agent -----
@dataclass(frozen=True)
class AgentConfig:
    """MATD3 / MADDPG (SPEC 4, the paper's Tables 1-2)."""

    algo: str = "matd3"  # "matd3" (twin critics, smoothing, delay) or "maddpg"
    actor_hidden: tuple[int, ...] = (256, 128, 64)
    critic_hidden: tuple[int, ...] = (256, 128, 64)
    actor_lr: float = 5e-4
    critic_lr: float = 5e-4
    gamma: float = 0.99
    tau: float = 0.0005
    policy_noise: float = 0.2
    noise_clip: float = 0.5
    policy_delay: int = 2
    batch_size: int = 256
    per: bool = True
    per_alpha: float = 0.4
    per_beta: tuple[float, float] = (0.4, 1.0)
    per_beta_frames: float = 1e5  # sampled frames over which beta reaches its final value
    per_eps: float = 1e-6
    priority_combine: str = "mean"  # how both agents' TD errors make one priority: mean | max

    def validate(self) -> None:
        _check(self.algo in ("matd3", "maddpg"), f"agent.algo must be 'matd3' or 'maddpg', got {self.algo!r}")
        _check(0 < self.gamma < 1, f"agent.gamma must be in (0, 1), got {self.gamma}")
        _check(0 < self.tau <= 1, f"agent.tau must be in (0, 1], got {self.tau}")
        _check(self.actor_lr > 0 and self.critic_lr > 0, "agent learning rates must be > 0")
        _check(self.batch_size >= 1, f"agent.batch_size must be >= 1, got {self.batch_size}")
        _check(self.policy_delay >= 1, f"agent.policy_delay must be >= 1, got {self.policy_delay}")
        _check(self.priority_combine in ("mean", "max"), f"agent.priority_combine must be mean or max, got {self.priority_combine!r}")
        _check(self.per_alpha >= 0 and self.per_eps > 0, "agent.per_alpha must be >= 0 and per_eps > 0")


# -------------------------------------------------------------------------------- train -----
@dataclass(frozen=True)
class TrainConfig:
    """The training schedule. One iteration = num_envs x steps_per_iter env steps, then
    updates_per_iter gradient updates, all in one jitted call."""

    total_env_steps: int = 1_500_000
    num_envs: int = 32
    steps_per_iter: int = 8
    updates_per_iter: int = 16
    replay_capacity: int = 20_000
    warmup_env_steps: int = 5_000  # uniform random actions first
    explore_noise: tuple[float, float] = (0.5, 0.2)  # linear decay over training
    step_size_schedule: tuple[float, float] = (0.2, 0.1)
    step_size_switch: float = 0.5  # fraction of training (the paper: episode 300 of 600)
    eval_every_env_steps: int = 50_000
    eval_episodes: int = 50  # per mode
    eval_noise: float = 0.01
    eval_seed: int = 12345
    checkpoint_every_iters: int = 200
    seed: int = 0
    # Data-parallel devices (Trainer): num_envs, replay_capacity and batch_size are totals,
    # split evenly across them. 1 = the plain single-device path.
    num_devices: int = 1
    env: EnvConfig = field(default_factory=EnvConfig)
    agent: AgentConfig = field(default_factory=AgentConfig)

    def validate(self) -> None:
        _check(self.total_env_steps >= 1, "train.total_env_steps must be >= 1")
        _check(self.num_envs >= 1 and self.steps_per_iter >= 1, "train.num_envs and steps_per_iter must be >= 1")
        _check(self.updates_per_iter >= 0, "train.updates_per_iter must be >= 0")
        _check(self.replay_capacity >= self.num_envs * self.steps_per_iter,
               f"train.replay_capacity ({self.replay_capacity}) must hold one iteration's "
               f"{self.num_envs * self.steps_per_iter} transitions")
        _check(0 <= self.step_size_switch <= 1, "train.step_size_switch must be in [0, 1]")
        _check(self.eval_episodes >= 1, "train.eval_episodes must be >= 1")
        _check(self.eval_every_env_steps >= 1, "train.eval_every_env_steps must be >= 1")
        _check(self.num_devices >= 1, f"train.num_devices must be >= 1, got {self.num_devices}")
        for name in ("num_envs", "replay_capacity"):
            _check(getattr(self, name) % self.num_devices == 0,
                   f"train.{name} ({getattr(self, name)}) must split evenly over {self.num_devices} devices")
        _check(self.agent.batch_size % self.num_devices == 0,
               f"agent.batch_size ({self.agent.batch_size}) must split evenly over {self.num_devices} devices")
        self.env.validate()
        self.agent.validate()

    @property
    def env_steps_per_iter(self) -> int:
        return self.num_envs * self.steps_per_iter

    @property
    def iterations(self) -> int:
        return -(-self.total_env_steps // self.env_steps_per_iter)


def preset(name: str) -> TrainConfig:
    """cpu: the default, the fastest route to a good policy on a laptop CPU (about 15 min on
    2 cores). Why these numbers: one MATD3 update at batch 256 costs ~9 ms on 2 cores while a
    batched env step costs ~0.05 ms, so data is cheap and updates are dear; 32 envs x 8 steps
    give 256 fresh transitions per 16 updates (update-to-data 1/16), so ~90 % of the time goes
    to learning and every transition is still replayed ~16 times on average.
    paper: Table 2's schedule, one environment, 600 episodes of 256 steps, one update per step.
    smoke: under a minute, for tests and CI."""
    if name == "cpu":
        # Measured on 2 cores: with the paper's 2e4 replay the 32 envs refill it every ~80
        # iterations and evaluation success swung (94 % single-arm at 0.85 M steps, 26 % at
        # 1.0 M); a 2e5 replay keeps the approach phase in memory. The finer step size is where
        # the 50-step hold becomes reachable, so it starts at 30 % of training.
        return TrainConfig(total_env_steps=1_200_000, replay_capacity=200_000, step_size_switch=0.3)
    if name == "paper":
        return TrainConfig(total_env_steps=600 * 256, num_envs=1, steps_per_iter=256, updates_per_iter=256,
                           warmup_env_steps=256, eval_every_env_steps=5_000, checkpoint_every_iters=20)
    if name == "smoke":
        # Small networks and an easier hold (5 steps within 5 cm) so that learning shows within
        # a minute of updates; the task, reward terms and algorithm are otherwise the real ones.
        easy = RewardConfig(done_radius=0.05, done_hold_steps=5)
        return TrainConfig(total_env_steps=65_536, num_envs=32, steps_per_iter=8, updates_per_iter=16,
                           replay_capacity=65_536, warmup_env_steps=2_048, eval_every_env_steps=16_384,
                           eval_episodes=16, checkpoint_every_iters=64, step_size_switch=0.3,
                           env=EnvConfig(reward=easy),
                           agent=AgentConfig(batch_size=128, actor_hidden=(64, 64), critic_hidden=(64, 64)))
    raise ConfigError(f"unknown preset {name!r}; choose cpu, paper or smoke")
