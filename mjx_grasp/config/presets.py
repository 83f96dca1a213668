"""The named training schedules and the one place where a variant's flags are applied."""

from __future__ import annotations

import dataclasses

from mjx_grasp.config.base import ConfigError
from mjx_grasp.config.scene import DisturbanceConfig, EnvConfig, RewardConfig
from mjx_grasp.config.training import AgentConfig, TrainConfig

# Domain randomisation for ``train.py --disturbance``: each training episode draws its action
# noise, camera jitter and latency from these ranges (measured not to pay yet: docs/robustness.md).
TRAINING_DISTURBANCE = DisturbanceConfig(action_noise=(0.0, 0.1), target_noise=(0.0, 0.005), delay_prob=0.2)


PRESETS = ("cpu", "conveyor", "paper", "smoke")
CONVEYOR_MAX_SPEED = 0.2  # m/s: the conveyor preset's fastest belt
# The conveyor preset learns the stopped belt's reach first, then ever faster belts (a belt
# drawn from the whole range from the start never learns to hold: docs/moving_belt.md).
CONVEYOR_ENV_STEPS = 800_000
CONVEYOR_RAMP = (0.25, 0.6)  # fractions of training over which the top belt speed rises to the max


def preset(name: str) -> TrainConfig:
    """The named schedules (docs/measurements.md, "Presets", says how they were chosen).

    cpu: the default, the fastest route to a good policy on a laptop CPU: data is cheap and
    updates are dear, so 32 envs x 8 steps feed 8 updates per iteration; a 2e5 replay; faster
    targets (tau 2e-3) and learning rates (1e-3), less exploration noise, the finer step size
    from 40 k env steps on, the schedules over 400 k env steps and 200 k more at their final
    values (where the policy keeps gaining under noise), the Polyak-averaged actor as the
    tested and kept policy, evaluated every 12,800 env steps (about 3 s), more single-arm
    tasks in the training mix (p_dual 0.3: a lone arm's targets are the harder ones and the
    last to pass the bar), and training episodes of 32 steps (the evaluation keeps 256: an arm
    reaches its point in about 7 steps, so 8 times as many targets per env step).
    conveyor: an earlier cpu schedule (16 updates per iteration, tau 5e-3, p_dual 0.5, the
    schedules over the whole run, training episodes of 256 steps: its policy was found and
    measured on it) on a moving belt: each episode's belt runs at a speed drawn from [0, top],
    the top rising from 0 to CONVEYOR_MAX_SPEED over CONVEYOR_RAMP of a longer run; the policy
    sees the target's velocity; a target carried out of reach ends that arm's task, unpaid
    (docs/moving_belt.md says why, and how the top speed was found).
    paper: Table 2's schedule, one environment, 600 episodes of 256 steps, one update per step.
    smoke: about a minute, for tests and CI: small networks and an easier hold (5 steps within
    5 cm); the task, reward terms and algorithm are otherwise the real ones."""
    if name == "cpu":
        return TrainConfig(total_env_steps=600_000, schedule_env_steps=400_000, updates_per_iter=8,
                           replay_capacity=200_000, explore_noise=(0.3, 0.1), step_size_switch=0.1,
                           eval_every_env_steps=12_800, eval_actor="target", train_episode_length=32,
                           env=EnvConfig(p_dual=0.3),
                           agent=AgentConfig(tau=0.002, actor_lr=1e-3, critic_lr=1e-3))
    if name == "conveyor":
        cpu = preset("cpu")
        moving = dataclasses.replace(cpu.env, belt_speed=(0.0, CONVEYOR_MAX_SPEED), observe_belt=True, p_dual=0.5)
        return dataclasses.replace(cpu, env=moving, total_env_steps=CONVEYOR_ENV_STEPS, belt_ramp=CONVEYOR_RAMP,
                                   schedule_env_steps=0, updates_per_iter=16, train_episode_length=0,
                                   agent=dataclasses.replace(cpu.agent, tau=0.005))
    if name == "paper":
        return TrainConfig(total_env_steps=600 * 256, num_envs=1, steps_per_iter=256, updates_per_iter=256,
                           warmup_env_steps=256, eval_every_env_steps=5_000, checkpoint_every_iters=20)
    if name == "smoke":
        easy = RewardConfig(done_radius=0.05, done_hold_steps=5)
        return TrainConfig(total_env_steps=65_536, num_envs=32, steps_per_iter=8, updates_per_iter=16,
                           replay_capacity=65_536, warmup_env_steps=2_048, eval_every_env_steps=16_384,
                           eval_episodes=16, checkpoint_every_iters=64, step_size_switch=0.3,
                           env=EnvConfig(reward=easy),
                           agent=AgentConfig(batch_size=128, actor_hidden=(64, 64), critic_hidden=(64, 64)))
    raise ConfigError(f"unknown preset {name!r}; choose one of {PRESETS}")


def with_variant(cfg: TrainConfig, algo: str | None = None, per: bool | None = None, guidance: bool | None = None,
                 seed: int | None = None, total_env_steps: int | None = None,
                 disturbance: bool | None = None) -> TrainConfig:
    """``cfg`` with the flags that tell the paper's variants apart (None keeps a value), validated:
    the one place train.py's flags and the experiment suites' variants are applied."""
    agent = dataclasses.replace(cfg.agent, **{k: v for k, v in (("algo", algo), ("per", per)) if v is not None})
    reward = cfg.env.reward if guidance is None else dataclasses.replace(cfg.env.reward, use_guidance=guidance)
    top = {k: v for k, v in (("seed", seed), ("total_env_steps", total_env_steps)) if v is not None}
    env = dataclasses.replace(cfg.env, reward=reward)
    if disturbance is not None:  # True: the training ranges; False: exact actuators and targets
        env = dataclasses.replace(env, disturbance=TRAINING_DISTURBANCE if disturbance else DisturbanceConfig())
    out = dataclasses.replace(cfg, agent=agent, env=env, **top)
    out.validate()
    return out

