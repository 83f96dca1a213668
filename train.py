"""Train both CR5 arms to reach their pre-grasp points with MATD3 / MADDPG.

    python train.py                                   # the cpu preset (about 15 minutes)
    python train.py --preset smoke --run-dir runs/smoke
    python train.py --resume runs/cpu
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import pathlib
import sys


def parse(argv: list[str] | None = None) -> argparse.Namespace:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--preset", choices=["cpu", "paper", "smoke"], default="cpu")
    p.add_argument("--run-dir", type=pathlib.Path, default=None, help="default: runs/<preset>-<algo>-s<seed>")
    p.add_argument("--seed", type=int, default=None)
    p.add_argument("--algo", choices=["matd3", "maddpg"], default=None)
    p.add_argument("--per", action=argparse.BooleanOptionalAction, default=None, help="prioritized replay")
    p.add_argument("--guidance", action=argparse.BooleanOptionalAction, default=None, help="guidance reward term")
    p.add_argument("--total-env-steps", type=int, default=None)
    p.add_argument("--resume", type=pathlib.Path, default=None, metavar="RUN_DIR")
    p.add_argument("--no-progress", action="store_true")
    return p.parse_args(argv)


def main(argv: list[str] | None = None) -> int:
    args = parse(argv)
    from mjx_grasp.config import ConfigError, preset
    from mjx_grasp.training import TrainingError, config_from_json, train

    try:
        if args.resume is not None:
            cfg_path = args.resume / "config.json"
            if not cfg_path.is_file():
                raise TrainingError(f"cannot resume: {cfg_path} not found")
            cfg = config_from_json(cfg_path.read_text())
            run_dir, resume = args.resume, True
        else:
            cfg = preset(args.preset)
            agent = cfg.agent
            if args.algo is not None:
                agent = dataclasses.replace(agent, algo=args.algo)
            if args.per is not None:
                agent = dataclasses.replace(agent, per=args.per)
            env = cfg.env
            if args.guidance is not None:
                env = dataclasses.replace(env, reward=dataclasses.replace(env.reward, use_guidance=args.guidance))
            cfg = dataclasses.replace(cfg, agent=agent, env=env)
            if args.seed is not None:
                cfg = dataclasses.replace(cfg, seed=args.seed)
            if args.total_env_steps is not None:
                cfg = dataclasses.replace(cfg, total_env_steps=args.total_env_steps)
            cfg.validate()
            run_dir = args.run_dir or pathlib.Path("runs") / f"{args.preset}-{cfg.agent.algo}-s{cfg.seed}"
            resume = False
        summary = train(cfg, run_dir, resume=resume, progress=not args.no_progress)
    except (ConfigError, TrainingError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    print(json.dumps({"run_dir": str(run_dir), "env_steps": summary["env_steps"], "updates": summary["updates"],
                      "best": summary["best"], "wall_s": round(summary["wall_s"], 1)}))
    return 0


if __name__ == "__main__":
    sys.exit(main())
