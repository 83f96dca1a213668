"""Evaluation of the reaching policies (SPEC 6): success rates with Wilson intervals, the
fixed test episodes, the robustness table (the paper's Table 3) and the success bar.

The classic-MuJoCo pick-and-place suite is ``pick_place.suite``; both report rates the same way
(``rate``).
"""

from __future__ import annotations

import csv
import dataclasses
import math
import pathlib
from collections.abc import Callable
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from mjx_grasp import compiling, program_cache, reach
from mjx_grasp.config.base import ROBUSTNESS_NOISES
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


def policy_act(agent: Any, actor: Any) -> Callable[[Any], jax.Array]:
    """The deterministic actor as an act function of a batched state."""
    return lambda s: agent.act(actor, s.obs)


def oracle_act(env: Any) -> Callable[[Any], jax.Array]:
    """The best any policy can do under the hold rule, for a ceiling to report beside it:
    every step it commands the tool-down IK solution of the true target (camera errors do not
    reach it), allowing for the action still pending in a delayed episode. The action noise of
    the step it is in is what no policy can cancel."""
    bases = jnp.asarray(env.scene.arm_bases, jnp.float32)
    return lambda s: reach.oracle_action(s, bases, env.cfg, jnp)


def evaluate_actor(env: Any, agent: Any, actor: Any, modes: jax.Array, seed: int,
                   step_size: jax.Array | float | None = None, spec: Any = None) -> dict[str, jax.Array]:
    """Run one episode per entry of ``modes`` with the deterministic actor (SPEC 6), on the
    fixed keys of ``eval_episode_keys``. Modes must come grouped (all SINGLE first, then DUAL)
    for the keys to line up."""
    return evaluate_episodes(env, policy_act(agent, actor), eval_episode_keys(modes, seed), modes, step_size, spec)


def evaluate_episodes(env: Any, act: Callable[[Any], jax.Array], keys: jax.Array, modes: jax.Array,
                      step_size: jax.Array | float | None = None, spec: Any = None) -> dict[str, jax.Array]:
    """One episode per (key, mode), ``act`` choosing the actions of the whole batch: per-episode
    ``success`` (every targeted arm done) and ``steps`` (completion step). ``spec``
    (``reach.Spec``) fixes the disturbances; the env is not auto-reset: an episode's outcome
    is read at its first end."""
    n = modes.shape[0]
    state = jax.vmap(lambda k, m: env.reset(k, m, spec))(keys, modes)
    size = env.cfg.step_size if step_size is None else step_size
    state = state.replace(step_size=jnp.full_like(state.step_size, size))

    def body(carry, _):
        s, finished, success, steps = carry
        s = jax.vmap(env.step)(s, act(s))
        first = (s.terminated | s.truncated) & ~finished
        success = jnp.where(first, reach.succeeded(s, jnp), success)
        steps = jnp.where(first, s.step_count, steps)
        return (s, finished | first, success, steps), None

    init = (state, jnp.zeros(n, bool), jnp.zeros(n, bool), jnp.zeros(n, jnp.int32))
    (_, _, success, steps), _ = jax.lax.scan(body, init, None, length=env.cfg.episode_length)
    return {"success": success, "steps": steps}


def with_rule(cfg: Any, rule: str | None) -> Any:
    """``cfg`` judged by completion rule ``rule`` (None keeps the config's)."""
    if rule is None:
        return cfg
    reward = dataclasses.replace(cfg.env.reward, completion_rule=rule)
    return dataclasses.replace(cfg, env=dataclasses.replace(cfg.env, reward=reward))


class ReachEvaluator:
    """Success and completion steps of an actor (or of the oracle: ``oracle=True``) on a fixed,
    reproducible set of test episodes.

    Compiled once per configuration and completion rule, for batches of at most ``batch``
    episodes (a larger test set runs batch after batch, so memory stays flat); the
    disturbances are arguments of the compiled function, so a robustness table costs one
    compile per rule. Episode i of a mode always gets the same task and the same random
    numbers for the same seed (``eval_episode_keys``)."""

    def __init__(self, cfg: Any, episodes: int, seed: int, modes: tuple[str, ...] = ("single", "dual"),
                 env: Any = None, batch: int = 1024, rule: str | None = None, oracle: bool = False) -> None:
        from mjx_grasp.agents import MultiAgentTD3
        from mjx_grasp.env import ReachEnv
        from mjx_grasp.observation import obs_size

        if episodes < 1:
            raise ValueError("episodes must be >= 1")
        cfg = with_rule(cfg, rule)
        self.modes, self.episodes = modes, episodes
        self.belt_speed = cfg.env.belt_speed[1]
        env = env if env is not None and rule is None else ReachEnv(cfg.env)
        agent = MultiAgentTD3(cfg.agent, obs_size=obs_size(cfg.env.observe_belt))
        self.codes = jnp.concatenate([jnp.full(episodes, Mode.parse(m)) for m in modes])
        self.keys = compiling.jit(eval_episode_keys, static_argnums=1)(self.codes, seed)
        self.batch = min(batch, len(self.codes))
        step = cfg.step_size_schedule[-1]  # the policy's final step size

        def run(actor: Any, keys: jax.Array, codes: jax.Array, spec: Any) -> dict[str, jax.Array]:
            act = oracle_act(env) if oracle else policy_act(agent, actor)
            return evaluate_episodes(env, act, keys, codes, step, spec)

        self._run, self._program = run, None
        # what ``run`` closes over, for the traced program kept on disk (an env of a model of
        # the caller's own is not described by its config: that one is traced every time)
        self._closure = (repr(("ReachEvaluator", env.cfg, env.scene, cfg.agent, obs_size(cfg.env.observe_belt), step,
                               oracle)) if getattr(env, "default_model", False) else None)

    def __call__(self, actor: Any, disturbance: float | Any, belt_speed: float | None = None) -> dict[str, dict[str, Any]]:
        """Results per mode; ``disturbance`` is an action-noise sigma or a ``reach.Spec``. A sigma
        runs the belt at ``belt_speed`` (None: the fastest the config trains on; 0 if it stops)."""
        from mjx_grasp.reach import Spec

        belt = self.belt_speed if belt_speed is None else belt_speed
        spec = disturbance if isinstance(disturbance, Spec) else Spec(action_noise=disturbance, belt_speed=belt)
        spec = jax.tree_util.tree_map(np.float32, spec)
        n, b = len(self.codes), self.batch
        success, steps = np.zeros(n, bool), np.zeros(n, np.int32)
        for start in range(0, n, b):
            idx = np.minimum(np.arange(start, start + b), n - 1)  # the last batch repeats its last episode
            args = (actor, self.keys[idx], self.codes[idx], spec)
            if self._program is None:  # traced once per evaluator, or read from disk (program_cache)
                self._program = (program_cache.cached(self._run, self._closure, *args) if self._closure is not None
                                 else compiling.jit(self._run))
            out = jax.device_get(self._program(*args))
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


def robustness(cfg: Any, actor: Any, episodes: int, seed: int, noises: tuple[float, ...] = ROBUSTNESS_NOISES,
               rules: tuple[str, ...] = ("hold",), target_noise: float = 0.0, target_bias: float = 0.0,
               delay: bool = False, ceiling: bool = True) -> list[dict[str, Any]]:
    """The paper's Table 3 for one policy, under each completion rule: success and steps per
    noise level and mode, beside the oracle's ceiling on the same episodes and disturbances,
    and the paper's numbers. Camera errors and latency (``target_noise``, ``target_bias``,
    ``delay``) are added to every row when given."""
    from mjx_grasp.reach import Spec

    rows = []
    for rule in rules:
        ours = ReachEvaluator(cfg, episodes, seed, rule=rule)
        best = ReachEvaluator(cfg, episodes, seed, rule=rule, oracle=True) if ceiling else None
        for noise in noises:
            spec = Spec(action_noise=noise, target_noise=target_noise, target_bias=target_bias,
                        delay_prob=1.0 if delay else 0.0)
            row = {"rule": rule, "noise": noise, "target_noise_m": target_noise, "target_bias_m": target_bias,
                   "delay": delay, **ours(actor, spec)}
            if best is not None:
                row["ceiling"] = best(None, spec)
            row["paper_success_pct"] = PAPER_ROBUSTNESS.get(noise)
            rows.append(row)
    return rows
