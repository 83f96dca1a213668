"""The pick-and-place suite: many episodes, their summary (``eval.py pick-place``).

The episodes are reproducible: episode ``i`` of seed ``s`` draws its object, pose, coal and
action noise from ``numpy.random.default_rng([s, i])`` alone, so any episode can be rerun by
itself and a longer run starts with the same episodes as a shorter one.
"""

from __future__ import annotations

import pathlib
from collections import Counter
from collections.abc import Callable
from typing import Any

import numpy as np

from mjx_grasp.config import FOREIGN_KINDS, EnvConfig, SceneConfig, SequenceConfig
from mjx_grasp.evaluation import rate
from mjx_grasp.pick_place.episode import run_episode
from mjx_grasp.pick_place.script import PHASES


def episode_kind(object_choice: str, seed: int, i: int) -> str:
    """The object kind of episode ``i``: fixed, or for ``mixed`` drawn evenly from all kinds."""
    if object_choice != "mixed":
        return object_choice
    return FOREIGN_KINDS[int(np.random.default_rng([seed, i, 1]).integers(len(FOREIGN_KINDS)))]


def replay_suite(policy: Any, object_choice: str, episodes: int, seed: int, noise: float = 0.0,
                 seq: SequenceConfig = SequenceConfig(), scene: SceneConfig = SceneConfig(),
                 env: EnvConfig = EnvConfig(), video: Callable | None = None, video_episodes: int = 1,
                 plots_dir: pathlib.Path | None = None, on_episode: Callable[[int, dict], None] | None = None,
                 progress: bool = False, reach: str = "policy", obs_noise: float = 0.0, delay: bool = False,
                 belt_speed: float = 0.0) -> dict[str, Any]:
    """Run ``episodes`` pick-and-place episodes; per-episode summaries go to ``on_episode``.

    ``video`` (a frame callback) records the first ``video_episodes`` episodes; ``plots_dir``
    gets joint-angle and TCP-path PNGs of the first episode of each object kind."""
    if object_choice != "mixed" and object_choice not in FOREIGN_KINDS:
        raise ValueError(f"unknown object {object_choice!r}; choose from {FOREIGN_KINDS + ('mixed',)}")
    results: list = []
    plotted: set[str] = set()
    bar = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(total=episodes, desc="pick-place", unit="episode")
    for i in range(episodes):
        kind = episode_kind(object_choice, seed, i)
        rng = np.random.default_rng([seed, i])
        callback = video if (video is not None and i < video_episodes) else None
        r = run_episode(policy, kind, rng, seq, scene, env, noise, frame_callback=callback, reach=reach,
                        obs_noise=obs_noise, delay=delay, belt_speed=belt_speed)
        results.append(r)
        if plots_dir is not None and kind not in plotted and r.log is not None:
            arms = (0, 1)
            from mjx_grasp import media

            media.plot_episode(r.log.arrays(), PHASES, f"{kind} ({r.grasp}-arm), episode {i}: {r.outcome}",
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
            done = [r.reach_steps for r in rs if r.outcome not in ("reach_timeout", "no_window")]
            entry["mean_reach_steps"] = round(float(np.mean(done)), 2) if done else None
            # where a successful pick's simulated seconds go, phase by phase (mean over them)
            won = [r for r in rs if r.success]
            entry["mean_cycle_time_s"] = round(float(np.mean([r.cycle_time for r in won])), 2) if won else None
            entry["mean_phase_time_s"] = ({p: round(float(np.mean([r.phase_time.get(p, 0.0) for r in won])), 3)
                                           for p in PHASES} if won else None)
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
