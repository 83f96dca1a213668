"""Train both CR5 arms to reach their pre-grasp points with MATD3 / MADDPG.

    python train.py                                   # the cpu preset (about 15 minutes)
    python train.py --preset smoke --run-dir runs/smoke
    python train.py --resume runs/cpu
    python train.py --devices 4                       # data parallel over 4 local devices
    python train.py --coordinator host0:1234 --num-processes 2 --process-id 0   # on every host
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
    p.add_argument("--devices", type=int, default=None,
                   help="data-parallel devices (default: every device JAX sees, over all processes)")
    p.add_argument("--coordinator", default=None, metavar="HOST:PORT", help="multi-host: process 0's address")
    p.add_argument("--num-processes", type=int, default=None)
    p.add_argument("--process-id", type=int, default=None)
    return p.parse_args(argv)


def start_distributed(args: argparse.Namespace) -> None:
    """jax.distributed for a multi-host run: the same program on every host, one process each."""
    given = [args.coordinator is not None, args.num_processes is not None, args.process_id is not None]
    if not any(given):
        return
    if not all(given):
        raise ValueError("multi-host needs --coordinator, --num-processes and --process-id together")
    if not 0 <= args.process_id < args.num_processes:
        raise ValueError(f"--process-id must be in [0, {args.num_processes}), got {args.process_id}")
    import jax

    # CPU collectives across processes go through gloo (GPUs use NCCL regardless of this);
    # set before initialize, which must run before anything touches a JAX backend
    jax.config.update("jax_cpu_collectives_implementation", "gloo")
    jax.distributed.initialize(coordinator_address=args.coordinator, num_processes=args.num_processes,
                               process_id=args.process_id)
    # single-device work (building the env, evaluation) stays on this host's own device; only
    # the data-parallel iteration spans every host's devices
    jax.config.update("jax_default_device", jax.local_devices()[0])


def main(argv: list[str] | None = None) -> int:
    args = parse(argv)
    try:
        start_distributed(args)
    except (ValueError, RuntimeError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    import jax

    from mjx_grasp.config import ConfigError, preset
    from mjx_grasp.training import TrainingError, config_from_json, params_checksum, train

    try:
        if args.resume is not None:
            cfg_path = args.resume / "config.json"
            if not cfg_path.is_file():
                raise TrainingError(f"cannot resume: {cfg_path} not found")
            cfg = config_from_json(cfg_path.read_text())
            if args.devices is not None and args.devices != cfg.num_devices:
                raise TrainingError(f"{args.resume} was trained on {cfg.num_devices} device(s); resume it on as many")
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
            cfg = dataclasses.replace(cfg, num_devices=args.devices if args.devices is not None else jax.device_count())
            cfg.validate()
            run_dir = args.run_dir or pathlib.Path("runs") / f"{args.preset}-{cfg.agent.algo}-s{cfg.seed}"
            resume = False
        summary = train(cfg, run_dir, resume=resume, progress=not args.no_progress)
    except (ConfigError, TrainingError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    print(json.dumps({"run_dir": str(run_dir), "env_steps": summary["env_steps"], "updates": summary["updates"],
                      "best": summary["best"], "wall_s": round(summary["wall_s"], 1), "devices": cfg.num_devices,
                      "process": jax.process_index(), "params_sha256": params_checksum(summary["state"].agent)}))
    return 0


if __name__ == "__main__":
    sys.exit(main())
