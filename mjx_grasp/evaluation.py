"""Evaluation: success rates with Wilson intervals, and the classic-MuJoCo replay suite.

The replay episodes are reproducible: episode ``i`` of seed ``s`` draws its object, pose, coal
and action noise from ``numpy.random.default_rng([s, i])`` alone, so any episode can be rerun by
itself and a longer run starts with the same episodes as a shorter one.
"""

from __future__ import annotations

import csv
import math
import pathlib
from collections import Counter
from typing import Any, Callable

import numpy as np

from mjx_grasp.config import EnvConfig, SceneConfig, SequenceConfig

# mujoco (through mjx_grasp.sequence) is imported inside the functions that need it: it reads
# MUJOCO_GL once, at import, and eval.py sets that only when a video is asked for.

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


def episode_kind(object_choice: str, seed: int, i: int) -> str:
    """The object kind of episode ``i``: fixed, or for ``mixed`` drawn evenly from all kinds."""
    from mjx_grasp import sequence

    if object_choice != "mixed":
        return object_choice
    return sequence.OBJECT_KINDS[int(np.random.default_rng([seed, i, 1]).integers(len(sequence.OBJECT_KINDS)))]


def replay_suite(policy: Any, object_choice: str, episodes: int, seed: int, noise: float = 0.0,
                 seq: SequenceConfig = SequenceConfig(), scene: SceneConfig = SceneConfig(),
                 env: EnvConfig = EnvConfig(), video: Callable | None = None, video_episodes: int = 1,
                 plots_dir: pathlib.Path | None = None, on_episode: Callable[[int, dict], None] | None = None,
                 progress: bool = False, reach: str = "policy") -> dict[str, Any]:
    """Run ``episodes`` pick-and-place episodes; per-episode summaries go to ``on_episode``.

    ``video`` (a frame callback) records the first ``video_episodes`` episodes; ``plots_dir``
    gets joint-angle and TCP-path PNGs of the first episode of each object kind."""
    from mjx_grasp import sequence

    if object_choice != "mixed" and object_choice not in sequence.OBJECT_KINDS:
        raise ValueError(f"unknown object {object_choice!r}; choose from {sequence.OBJECT_KINDS + ('mixed',)}")
    results: list = []
    plotted: set[str] = set()
    bar = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(total=episodes, desc="replay", unit="episode")
    for i in range(episodes):
        kind = episode_kind(object_choice, seed, i)
        rng = np.random.default_rng([seed, i])
        callback = video if (video is not None and i < video_episodes) else None
        r = sequence.run_episode(policy, kind, rng, seq, scene, env, noise, frame_callback=callback, reach=reach)
        results.append(r)
        if plots_dir is not None and kind not in plotted and r.log is not None:
            arms = (0, 1)
            from mjx_grasp import media

            media.plot_episode(r.log.arrays(), sequence.PHASES, f"{kind} ({r.grasp}-arm), episode {i}: {r.outcome}",
                               plots_dir, f"{kind}_episode{i}", arms)
            plotted.add(kind)
        r.log = None  # keep memory flat over long suites
        if on_episode is not None:
            on_episode(i, r.summary())
        if bar is not None:
            bar.update(1)
            bar.set_postfix(success=f"{sum(x.success for x in results)}/{len(results)}")
    if bar is not None:
        bar.close()
    return summarize_replay(results)


def summarize_replay(results: list) -> dict[str, Any]:
    """Success overall, per object kind and per grasp mode, and the failure causes."""
    n = len(results)
    ok = sum(r.success for r in results)

    def group(key: Callable[[Any], str]) -> dict[str, Any]:
        out = {}
        for name in sorted({key(r) for r in results}):
            rs = [r for r in results if key(r) == name]
            entry = rate(sum(r.success for r in rs), len(rs))
            done = [r.reach_steps for r in rs if r.outcome != "reach_timeout"]
            entry["mean_reach_steps"] = round(float(np.mean(done)), 2) if done else None
            out[name] = entry
        return out

    failures = Counter(r.outcome for r in results if not r.success)
    carried = [r.max_slip for r in results if r.max_slip > 0]
    return {"episodes": n, "success_rate": ok / n if n else None, "ci95": rate(ok, n)["ci95"],
            "by_class": group(lambda r: r.kind), "by_grasp": group(lambda r: r.grasp),
            "failures": dict(sorted(failures.items())),
            "failure_details": [f"{r.kind}: {r.outcome}: {r.detail}" for r in results if not r.success][:20],
            "max_slip_mm": round(1000 * max(carried), 1) if carried else 0.0,
            "planner_redraws": int(sum(r.redraws for r in results))}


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


class ReachEvaluator:
    """Success and completion steps of an actor on a fixed, reproducible set of test episodes.

    Compiled once per configuration; the action noise is an argument of the compiled
    function, so a robustness table costs one compile. Episode i of a mode always gets the
    same task for the same seed (``training.eval_episode_keys``)."""

    def __init__(self, cfg: Any, episodes: int, seed: int, modes: tuple[str, ...] = ("single", "dual"),
                 env: Any = None) -> None:
        import jax
        import jax.numpy as jnp

        from mjx_grasp import tasks
        from mjx_grasp.agents import MultiAgentTD3
        from mjx_grasp.env import ReachEnv
        from mjx_grasp.training import evaluate_actor

        if episodes < 1:
            raise ValueError("episodes must be >= 1")
        self.modes, self.episodes = modes, episodes
        env = env if env is not None else ReachEnv(cfg.env)
        agent = MultiAgentTD3(cfg.agent)
        codes = jnp.concatenate([jnp.full(episodes, tasks.SINGLE if m == "single" else tasks.DUAL) for m in modes])
        step = cfg.step_size_schedule[-1]  # the policy's final step size
        self._run = jax.jit(lambda actor, noise: evaluate_actor(env, agent, actor, codes, seed, step, noise))

    def __call__(self, actor: Any, noise: float) -> dict[str, dict[str, Any]]:
        import jax

        out = jax.device_get(self._run(actor, np.float32(noise)))
        success, steps = np.asarray(out["success"]), np.asarray(out["steps"])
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
