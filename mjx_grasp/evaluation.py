"""Evaluation of the reaching policies (SPEC 6): success rates with Wilson intervals, the
fixed test episodes, the robustness table (the paper's Table 3) and the success bar.

The classic-MuJoCo pick-and-place suite is ``pick_place.suite``; both report rates the same way
(``rate``).
"""

from __future__ import annotations

import csv
import math
import pathlib
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from mjx_grasp.modes import Mode

Z95 = 1.959964


def wilson_interval(successes: int, n: int, z: float = Z95) -> tuple[float, float]:
    """95 % Wilson score interval of a binomial proportion."""
    if n == 0:
        return 0.0, 1.0
    p = successes / n
    centre = (p + z * z / (2 * n)) / (1 + z * z / n)
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / (1 + z * z / n)
    return max(0.0, centre - half), min(1.0, centre + half)


def rate(successes: int, n: int) -> dict[str, Any]:
    lo, hi = wilson_interval(successes, n)
    return {"episodes": n, "successes": successes, "success_rate": successes / n if n else None,
            "ci95": [round(lo, 4), round(hi, 4)]}


# ------------------------------------------------------------------------ reaching -----
ROBUSTNESS_NOISES = (0.01, 0.05, 0.1)  # the paper's Table 3
# The paper's Table 3 (P-MATD3, its PyBullet scene): success in % per noise level.
PAPER_ROBUSTNESS = {0.01: {"single": 85.12, "dual": 95.17}, 0.05: {"single": 82.84, "dual": 93.42},
                    0.1: {"single": 80.18, "dual": 90.14}}
# A run has learned the task once its training-time evaluation reaches the paper's own success
# at noise 0.01 in both modes; with 50 episodes per mode that is 43/50 single and 48/50 dual.
SUCCESS_BAR = {mode: PAPER_ROBUSTNESS[0.01][mode] / 100 for mode in ("single", "dual")}


def evaluation_rows(run_dir: pathlib.Path) -> list[dict[str, str]]:
    """The rows of a run's metrics.csv that hold a training-time evaluation."""
    with open(pathlib.Path(run_dir) / "metrics.csv", newline="") as f:
        return [r for r in csv.DictReader(f) if r["eval_single_success"] != ""]


def passes_bar(row: dict[str, str]) -> bool:
    return all(float(row[f"eval_{mode}_success"]) >= bar for mode, bar in SUCCESS_BAR.items())


def first_at_bar(run_dir: pathlib.Path) -> dict[str, str] | None:
    """The first training-time evaluation of a run at or above ``SUCCESS_BAR``, or None."""
    return next((r for r in evaluation_rows(run_dir) if passes_bar(r)), None)


def eval_episode_keys(modes: jax.Array, seed: int) -> jax.Array:
    """The fixed test set: episode i of a mode always gets the same key, whatever else runs."""
    base = jax.random.PRNGKey(seed)
    index = jnp.cumsum(jnp.ones_like(modes)) - 1  # position of each episode
    first_of_mode = jnp.where(modes == Mode.DUAL, jnp.sum(modes != Mode.DUAL), 0)
    return jax.vmap(lambda m, i: jax.random.fold_in(jax.random.fold_in(base, m), i))(modes, index - first_of_mode)


def evaluate_actor(env: Any, agent: Any, actor: Any, modes: jax.Array, seed: int,
                   step_size: jax.Array | float | None = None, action_noise: jax.Array | float = 0.0
                   ) -> dict[str, jax.Array]:
    """Run one episode per entry of ``modes`` with the deterministic actor (SPEC 6), on the
    fixed keys of ``eval_episode_keys``. Modes must come grouped (all SINGLE first, then DUAL)
    for the keys to line up."""
    return evaluate_episodes(env, agent, actor, eval_episode_keys(modes, seed), modes, step_size, action_noise)


def evaluate_episodes(env: Any, agent: Any, actor: Any, keys: jax.Array, modes: jax.Array,
                      step_size: jax.Array | float | None = None, action_noise: jax.Array | float = 0.0
                      ) -> dict[str, jax.Array]:
    """One episode per (key, mode) with the deterministic actor: per-episode ``success``
    (every targeted arm done) and ``steps`` (completion step). The env is not auto-reset:
    an episode's outcome is read at its first end."""
    n = modes.shape[0]
    state = jax.vmap(env.reset)(keys, modes)
    size = env.cfg.step_size if step_size is None else step_size
    state = state.replace(step_size=jnp.full_like(state.step_size, size),
                          action_noise=jnp.full_like(state.action_noise, action_noise))

    def body(carry, _):
        s, finished, success, steps = carry
        s = jax.vmap(env.step)(s, agent.act(actor, s.obs))
        first = (s.terminated | s.truncated) & ~finished
        success = jnp.where(first, s.terminated, success)
        steps = jnp.where(first, s.step_count, steps)
        return (s, finished | first, success, steps), None

    init = (state, jnp.zeros(n, bool), jnp.zeros(n, bool), jnp.zeros(n, jnp.int32))
    (_, _, success, steps), _ = jax.lax.scan(body, init, None, length=env.cfg.episode_length)
    return {"success": success, "steps": steps}


class ReachEvaluator:
    """Success and completion steps of an actor on a fixed, reproducible set of test episodes.

    Compiled once per configuration, for batches of at most ``batch`` episodes (a larger test
    set runs batch after batch, so memory stays flat); the action noise is an argument of the
    compiled function, so a robustness table costs one compile. Episode i of a mode always
    gets the same task for the same seed (``eval_episode_keys``)."""

    def __init__(self, cfg: Any, episodes: int, seed: int, modes: tuple[str, ...] = ("single", "dual"),
                 env: Any = None, batch: int = 1024) -> None:
        from mjx_grasp.agents import MultiAgentTD3
        from mjx_grasp.env import ReachEnv

        if episodes < 1:
            raise ValueError("episodes must be >= 1")
        self.modes, self.episodes = modes, episodes
        env = env if env is not None else ReachEnv(cfg.env)
        agent = MultiAgentTD3(cfg.agent)
        self.codes = jnp.concatenate([jnp.full(episodes, Mode.parse(m)) for m in modes])
        self.keys = jax.jit(eval_episode_keys, static_argnums=1)(self.codes, seed)
        self.batch = min(batch, len(self.codes))
        step = cfg.step_size_schedule[-1]  # the policy's final step size
        self._run = jax.jit(lambda actor, keys, codes, noise: evaluate_episodes(env, agent, actor, keys, codes, step,
                                                                                noise))

    def __call__(self, actor: Any, noise: float) -> dict[str, dict[str, Any]]:
        n, b = len(self.codes), self.batch
        success, steps = np.zeros(n, bool), np.zeros(n, np.int32)
        for start in range(0, n, b):
            idx = np.minimum(np.arange(start, start + b), n - 1)  # the last batch repeats its last episode
            out = jax.device_get(self._run(actor, self.keys[idx], self.codes[idx], np.float32(noise)))
            take = slice(0, min(b, n - start))
            success[start:start + b] = np.asarray(out["success"])[take]
            steps[start:start + b] = np.asarray(out["steps"])[take]
        res = {}
        for i, mode in enumerate(self.modes):
            sl = slice(i * self.episodes, (i + 1) * self.episodes)
            s = success[sl]
            entry = rate(int(s.sum()), self.episodes)
            entry["mean_steps"] = round(float(steps[sl][s].mean()), 2) if s.any() else None
            res[mode] = entry
        return res


def robustness(cfg: Any, actor: Any, episodes: int, seed: int, noises: tuple[float, ...] = ROBUSTNESS_NOISES
               ) -> list[dict[str, Any]]:
    """The paper's Table 3 for one policy: success and steps per noise level and mode."""
    ev = ReachEvaluator(cfg, episodes, seed)
    return [{"noise": noise, **ev(actor, noise),
             "paper_success_pct": PAPER_ROBUSTNESS.get(noise)} for noise in noises]
