"""What the suites are: their variants, the test they end with, the paper's numbers, and the
configuration of each (variant, seed) run."""

from __future__ import annotations

import hashlib
from dataclasses import dataclass

from mjx_grasp.config import AgentConfig, EnvConfig, RewardConfig, TrainConfig, to_json, with_variant

TEST_SEED = 2025  # the test episodes; training evaluates (and picks its best policy) on cfg.eval_seed
TEST_EPISODES = 50
TEST_NOISE = 0.01
# The measures registered before the suites ran (the README records them): where the variants can differ.
ROBUST_NOISE = 0.05  # robust success: the test episodes under this action noise, the run's own rule
EARLY_FRACTION = 0.25  # early success: the training-time evaluation at this fraction of the budget


@dataclass(frozen=True)
class Variant:
    name: str
    algo: str
    per: bool
    guidance: bool


SUITES: dict[str, tuple[Variant, ...]] = {
    "compare": (Variant("P-MATD3", "matd3", True, True), Variant("MATD3", "matd3", False, True),
                Variant("MADDPG", "maddpg", False, True)),
    "ablation": (Variant("P-L-MATD3", "matd3", True, True), Variant("L-MATD3", "matd3", False, True),
                 Variant("P-MATD3", "matd3", True, False), Variant("MATD3", "matd3", False, False)),
}
# What the paper reports (its PyBullet scene): P-MATD3's success at noise 0.01 (Table 3) and its
# gains over the baselines (Fig. 6-7): success in points, steps in % fewer. The baselines'
# success is derived from the two (P-MATD3 minus the gain).
PAPER_SUCCESS = {"P-MATD3": {"single": 85.12, "dual": 95.17}}
PAPER_GAIN = {"MATD3": {"single_points": 7.1, "dual_points": 5.58, "single_steps_pct": 11.44, "dual_steps_pct": 11.6},
              "MADDPG": {"single_points": 9.94, "dual_points": 9.84, "single_steps_pct": 12.77, "dual_steps_pct": 18.92}}
for _name, _gain in PAPER_GAIN.items():
    PAPER_SUCCESS[_name] = {m: round(PAPER_SUCCESS["P-MATD3"][m] - _gain[f"{m}_points"], 2) for m in ("single", "dual")}


def quick_config() -> TrainConfig:
    """A few thousand env steps with small networks: every file of a suite, in seconds."""
    easy = RewardConfig(done_radius=0.05, done_hold_steps=5)
    return TrainConfig(total_env_steps=2048, num_envs=16, steps_per_iter=8, updates_per_iter=4, replay_capacity=4096,
                       warmup_env_steps=512, eval_every_env_steps=1024, eval_episodes=4, checkpoint_every_iters=8,
                       env=EnvConfig(reward=easy),
                       agent=AgentConfig(batch_size=32, actor_hidden=(32, 32), critic_hidden=(32, 32)))


def variant_config(base: TrainConfig, v: Variant, seed: int, total_env_steps: int | None = None) -> TrainConfig:
    return with_variant(base, algo=v.algo, per=v.per, guidance=v.guidance, seed=seed, total_env_steps=total_env_steps)


def run_name(cfg: TrainConfig) -> str:
    """Readable and unique: what a run trains, and a hash of its whole configuration."""
    digest = hashlib.sha256(to_json(cfg).encode()).hexdigest()[:8]
    a = cfg.agent
    return f"{a.algo}{'-per' if a.per else ''}{'-guidance' if cfg.env.reward.use_guidance else ''}-s{cfg.seed}-{digest}"
