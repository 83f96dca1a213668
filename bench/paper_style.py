"""The paper's loop shape, timed, as the anchor of our speed: one classic-MuJoCo twin
environment (``mjx_grasp.twin``), the PyTorch eager MATD3 of ``torch_matd3.py``, one update of
batch 256 per env step after a 256-step warm-up, for a fixed wall time.

    python bench/paper_style.py [--seconds 120] [--paper-run RUN_DIR] [--ours RUN_DIR ...]

It reports the loop's env steps/s and updates/s and from them the minutes the paper's loop
needs for the paper's 600 x 256 env steps, and for the env steps our implementation on the
paper's schedule (``python train.py --preset paper``, one env, one update per step; its run
given by --paper-run) took to first reach the paper's bar. If that run never reached the bar,
the minutes are None and ``paper_run_best`` says what it reached. --ours takes runs of the
default preset (``bench/time_to_success.py``) for their median minutes to the bar.

The replay here is a uniform numpy ring (sampling costs microseconds), not the paper's
prioritized one: a Python sum tree would only slow the anchor, so these minutes are a lower
bound on the paper loop's. Last line: JSON.
"""

from __future__ import annotations

import argparse
import json
import pathlib
import time

import jax
import numpy as np
import torch
from torch_matd3 import TorchMATD3  # bench/torch_matd3.py, beside this script

from mjx_grasp.config import preset
from mjx_grasp.evaluation import evaluation_rows, first_at_bar
from mjx_grasp.observation import ACT_SIZE, N_AGENTS, OBS_SIZE
from mjx_grasp.twin import ClassicReachEnv

PAPER_ENV_STEPS = 600 * 256  # Table 2: 600 episodes of 256 steps


class RingReplay:
    """Uniform replay in preallocated numpy arrays."""

    def __init__(self, capacity: int) -> None:
        self.capacity, self.size, self.pos = capacity, 0, 0
        self.obs = np.zeros((capacity, N_AGENTS, OBS_SIZE), np.float32)
        self.next_obs = np.zeros_like(self.obs)
        self.act = np.zeros((capacity, N_AGENTS, ACT_SIZE), np.float32)
        self.rew = np.zeros((capacity, N_AGENTS), np.float32)
        self.done = np.zeros((capacity, N_AGENTS), np.float32)

    def add(self, obs, act, rew, next_obs, done) -> None:
        i = self.pos
        self.obs[i], self.act[i], self.rew[i], self.next_obs[i], self.done[i] = obs, act, rew, next_obs, done
        self.pos, self.size = (i + 1) % self.capacity, min(self.size + 1, self.capacity)

    def sample(self, rng: np.random.Generator, batch: int) -> list[torch.Tensor]:
        idx = rng.integers(0, self.size, batch)
        return [torch.from_numpy(x[idx]) for x in (self.obs, self.act, self.rew, self.next_obs, self.done)]


def run_loop(seconds: float, seed: int = 0) -> dict:
    """The paper-shaped loop for ``seconds`` of wall time (after a first reset, which compiles
    the task sampler); counts env steps and updates."""
    cfg = preset("paper")
    env, agent = ClassicReachEnv(cfg.env), TorchMATD3(cfg.agent, seed)
    replay, rng = RingReplay(cfg.replay_capacity), np.random.default_rng(seed)
    key = jax.random.PRNGKey(seed)
    key, k = jax.random.split(key)
    state = env.reset(k)
    (n0, n1), steps, updates = cfg.explore_noise, 0, 0
    t0 = time.perf_counter()
    while time.perf_counter() - t0 < seconds:
        if steps < cfg.warmup_env_steps:
            action = rng.uniform(-1, 1, (N_AGENTS, ACT_SIZE))
        else:
            sigma = n0 + min(1.0, steps / cfg.total_env_steps) * (n1 - n0)
            action = np.clip(agent.act(state.obs) + sigma * rng.standard_normal((N_AGENTS, ACT_SIZE)), -1, 1)
        nxt = env.step(state, action)
        replay.add(state.obs, action, nxt.reward, nxt.obs, nxt.done & nxt.was_active & ~state.done)
        steps += 1
        if steps >= cfg.warmup_env_steps and replay.size >= cfg.agent.batch_size:
            agent.update(*replay.sample(rng, cfg.agent.batch_size))
            updates += 1
        if bool(nxt.terminated) or bool(nxt.truncated):
            key, k = jax.random.split(key)
            state = env.reset(k)
        else:
            state = nxt
    wall = time.perf_counter() - t0
    return {"wall_s": round(wall, 1), "env_steps": steps, "updates": updates,
            "env_steps_per_s": steps / wall, "updates_per_s": updates / wall}


def main() -> None:
    from mjx_grasp import cli

    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--seconds", type=cli.finite_float(1.0, 86_400.0, "--seconds"), default=120.0,
                   help="wall time of the timed loop")
    p.add_argument("--threads", type=cli.bounded_int(1, 256, "--threads"), default=2, help="torch intra-op threads")
    p.add_argument("--paper-run", type=pathlib.Path, default=None, help="a finished `train.py --preset paper` run")
    p.add_argument("--ours", type=pathlib.Path, nargs="*", default=[], help="finished default-preset runs")
    args = p.parse_args()
    torch.set_num_threads(args.threads)
    loop = run_loop(args.seconds)
    per_step_s = 1.0 / loop["env_steps_per_s"]
    print(json.dumps({"loop": {k: round(v, 2) if isinstance(v, float) else v for k, v in loop.items()}}), flush=True)
    out = {"paper_style_env_steps_per_s": round(loop["env_steps_per_s"], 1),
           "paper_style_updates_per_s": round(loop["updates_per_s"], 1),
           "paper_style_minutes_paper_schedule": round(PAPER_ENV_STEPS * per_step_s / 60, 2),
           "paper_style_minutes_to_bar": None, "ours_minutes_to_bar": None}
    if args.paper_run is not None:
        hit = first_at_bar(args.paper_run)
        if hit is not None:
            out["paper_run_env_steps_to_bar"] = int(hit["env_steps"])
            out["paper_style_minutes_to_bar"] = round(int(hit["env_steps"]) * per_step_s / 60, 2)
        else:
            rows = evaluation_rows(args.paper_run)
            best = max(rows, key=lambda r: float(r["eval_single_success"]) + float(r["eval_dual_success"]))
            out["paper_run_best"] = {"env_steps": int(best["env_steps"]),
                                     "single": float(best["eval_single_success"]),
                                     "dual": float(best["eval_dual_success"]),
                                     "reached_bar": False}
    hits = [first_at_bar(r) for r in args.ours]
    if hits and all(h is not None for h in hits):
        out["ours_minutes_to_bar"] = round(float(np.median([float(h["wall_s"]) / 60 for h in hits])), 2)
        if out["paper_style_minutes_to_bar"] is not None:
            out["speedup_to_bar"] = round(out["paper_style_minutes_to_bar"] / out["ours_minutes_to_bar"], 1)
    print(json.dumps(out))


if __name__ == "__main__":
    main()
