"""The learner and its training schedule (SPEC 4, the paper's Tables 1-2)."""

from __future__ import annotations

from dataclasses import dataclass, field

from mjx_grasp.config.base import EVAL_ACTORS, check
from mjx_grasp.config.scene import EnvConfig


@dataclass(frozen=True)
class AgentConfig:
    """MATD3 / MADDPG (SPEC 4, the paper's Tables 1-2)."""

    algo: str = "matd3"  # "matd3" (twin critics, smoothing, delay) or "maddpg"
    actor_hidden: tuple[int, ...] = (256, 128, 64)  # ReLU layers; 22 in, 6 tanh out
    critic_hidden: tuple[int, ...] = (256, 128, 64)  # ReLU layers; global state + both actions in, Q out
    actor_lr: float = 5e-4  # Adam
    critic_lr: float = 5e-4  # Adam
    gamma: float = 0.99  # discount
    tau: float = 0.0005  # soft target update per actor update
    policy_noise: float = 0.2  # target policy smoothing sigma (MATD3)
    noise_clip: float = 0.5  # ... clipped at this
    policy_delay: int = 2  # critic updates per actor and target update (MATD3)
    batch_size: int = 256  # transitions per update (the total over devices)
    per: bool = True  # prioritized replay (sum tree) instead of uniform
    per_alpha: float = 0.4  # priority exponent
    per_beta: tuple[float, float] = (0.4, 1.0)  # importance-weight exponent, start and end
    per_beta_frames: float = 1e5  # sampled frames over which beta reaches its final value
    per_eps: float = 1e-6  # added to |TD error| before the exponent
    priority_combine: str = "mean"  # how both agents' TD errors make one priority: mean | max

    def validate(self) -> None:
        check(self.algo in ("matd3", "maddpg"), f"agent.algo must be 'matd3' or 'maddpg', got {self.algo!r}")
        check(0 < self.gamma < 1, f"agent.gamma must be in (0, 1), got {self.gamma}")
        check(0 < self.tau <= 1, f"agent.tau must be in (0, 1], got {self.tau}")
        check(self.actor_lr > 0 and self.critic_lr > 0, "agent learning rates must be > 0")
        check(self.batch_size >= 1, f"agent.batch_size must be >= 1, got {self.batch_size}")
        check(self.policy_delay >= 1, f"agent.policy_delay must be >= 1, got {self.policy_delay}")
        check(self.priority_combine in ("mean", "max"),
               f"agent.priority_combine must be mean or max, got {self.priority_combine!r}")
        check(self.per_alpha >= 0 and self.per_eps > 0, "agent.per_alpha must be >= 0 and per_eps > 0")


# -------------------------------------------------------------------------------- train -----
@dataclass(frozen=True)
class TrainConfig:
    """The training schedule. One iteration = num_envs x steps_per_iter env steps, then
    updates_per_iter gradient updates, in two compiled programs (``Trainer.iterate``)."""

    total_env_steps: int = 1_500_000  # the run's length, over all envs
    num_envs: int = 32  # environments stepped together (the total over devices)
    steps_per_iter: int = 8  # env steps per environment per iteration
    updates_per_iter: int = 16  # gradient updates per iteration (the update-to-data ratio)
    replay_capacity: int = 20_000  # transitions (the total over devices)
    warmup_env_steps: int = 5_000  # uniform random actions first, no updates
    # steps after which a training episode is truncated (0: env.episode_length, which every
    # evaluation keeps). A policy reaches its point in about 7 steps and hovers there for the
    # rest of an episode, so shorter training episodes show the learner more targets per env step.
    train_episode_length: int = 0
    explore_noise: tuple[float, float] = (0.5, 0.2)  # exploration sigma, linear decay over the schedule
    step_size_schedule: tuple[float, float] = (0.2, 0.1)  # rad per unit action, before and after the switch
    step_size_switch: float = 0.5  # fraction of the schedule (the paper: episode 300 of 600)
    # The env steps over which the exploration noise decays and in which the step-size switch
    # lies (its fractions); the run's end if sooner, or if 0. Beyond it, training goes on at the
    # final values.
    schedule_env_steps: int = 0
    disturbance_start: float = 0.0  # fraction of training after which episodes draw env.disturbance
    # The moving belt's curriculum: between these fractions of training the top of the belt
    # speeds that new episodes draw rises linearly from env.belt_speed's low end to its high
    # end (before: the low end only). (0, 0): the whole range from the start.
    belt_ramp: tuple[float, float] = (0.0, 0.0)
    eval_every_env_steps: int = 50_000  # training-time evaluation interval
    eval_episodes: int = 50  # per mode
    eval_noise: float = 0.01  # action noise of the training-time evaluation
    eval_seed: int = 12345  # the training-time evaluation's fixed episodes (picks the best policy)
    # The best policy is the evaluation with the highest success at eval_noise; among those that
    # succeed in every episode (success no longer ranks them, and it saturates long before a
    # policy stops improving), the highest success under this harder action noise on the same
    # episodes (a second evaluation, columns select_*); among equals, the latest. 0: no second
    # evaluation, and the first of the best is kept (the rule before this one).
    select_noise: float = 0.05
    # The actor that the evaluation tests and the best policy keeps: "online" (the paper's), or
    # "target", its Polyak average (agent.tau) over the recent actor updates, which swings less
    # from one evaluation to the next (docs/measurements.md).
    eval_actor: str = "online"
    checkpoint_every_iters: int = 200  # iterations between checkpoints
    seed: int = 0  # the run's random seed
    # Data-parallel devices (Trainer): num_envs, replay_capacity and batch_size are totals,
    # split evenly across them. 1 = the plain single-device path.
    num_devices: int = 1
    env: EnvConfig = field(default_factory=EnvConfig)  # the reaching MDP
    agent: AgentConfig = field(default_factory=AgentConfig)  # the learner

    def validate(self) -> None:
        check(self.total_env_steps >= 1, "train.total_env_steps must be >= 1")
        check(self.total_env_steps + self.num_envs * self.steps_per_iter < 2**31,
               f"train.total_env_steps ({self.total_env_steps}) must stay below 2^31 (the env-step counter is int32)")
        for name in ("seed", "eval_seed"):
            check(0 <= getattr(self, name) < 2**31, f"train.{name} must be in [0, 2^31), got {getattr(self, name)}")
        check(self.num_envs >= 1 and self.steps_per_iter >= 1, "train.num_envs and steps_per_iter must be >= 1")
        check(self.updates_per_iter >= 0, "train.updates_per_iter must be >= 0")
        check(self.replay_capacity >= self.num_envs * self.steps_per_iter,
               f"train.replay_capacity ({self.replay_capacity}) must hold one iteration's "
               f"{self.num_envs * self.steps_per_iter} transitions")
        check(0 <= self.step_size_switch <= 1, "train.step_size_switch must be in [0, 1]")
        check(0 <= self.train_episode_length <= self.env.episode_length,
               f"train.train_episode_length must be in [0, env.episode_length = {self.env.episode_length}], "
               f"got {self.train_episode_length}")
        check(self.schedule_env_steps >= 0, f"train.schedule_env_steps must be >= 0, got {self.schedule_env_steps}")
        check(0 <= self.disturbance_start <= 1, "train.disturbance_start must be in [0, 1]")
        check(0 <= self.belt_ramp[0] <= self.belt_ramp[1] <= 1,
               f"train.belt_ramp must be fractions 0 <= start <= end <= 1, got {self.belt_ramp}")
        check(self.eval_episodes >= 1, "train.eval_episodes must be >= 1")
        check(0.0 <= self.select_noise <= 1.0, f"train.select_noise must be in [0, 1], got {self.select_noise}")
        check(self.eval_every_env_steps >= 1, "train.eval_every_env_steps must be >= 1")
        check(self.eval_actor in EVAL_ACTORS, f"train.eval_actor must be one of {EVAL_ACTORS}, got {self.eval_actor!r}")
        check(self.num_devices >= 1, f"train.num_devices must be >= 1, got {self.num_devices}")
        for name in ("num_envs", "replay_capacity"):
            check(getattr(self, name) % self.num_devices == 0,
                   f"train.{name} ({getattr(self, name)}) must split evenly over {self.num_devices} devices")
        check(self.agent.batch_size % self.num_devices == 0,
               f"agent.batch_size ({self.agent.batch_size}) must split evenly over {self.num_devices} devices")
        self.env.validate()
        self.agent.validate()

    @property
    def env_steps_per_iter(self) -> int:
        return self.num_envs * self.steps_per_iter

    @property
    def training_episode_steps(self) -> int:
        """The length of a training episode (``train_episode_length``, or the env's)."""
        return self.train_episode_length or self.env.episode_length

    @property
    def schedule_steps(self) -> int:
        """The env steps of the exploration and step-size schedules (``schedule_env_steps``)."""
        return min(self.schedule_env_steps or self.total_env_steps, self.total_env_steps)

    @property
    def iterations(self) -> int:
        return -(-self.total_env_steps // self.env_steps_per_iter)


