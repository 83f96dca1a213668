"""Train both CR5 arms to reach their pre-grasp points with MATD3 / MADDPG.

    python train.py                                   # the cpu preset (about 3.5 minutes on 2 cores)
    python train.py --preset conveyor                 # the same on a moving belt (0 to 0.2 m/s)
    python train.py --preset smoke --run-dir runs/smoke
    python train.py --resume runs/cpu                 # continue a run (also after Ctrl-C or a kill)
    python train.py --run-dir runs/cpu --overwrite    # delete the run there and start over
    python train.py --devices 4                       # data parallel over 4 local devices
    python train.py --coordinator host0:1234 --num-processes 2 --process-id 0   # on every host

A folder that holds a run is never replaced without --overwrite; one trainer at a time may
write a run. Ctrl-C (or SIGTERM) stops at the next iteration with a checkpoint, exit 130.
"""

from __future__ import annotations

import argparse
import dataclasses
import pathlib


def parse(argv: list[str] | None = None) -> argparse.Namespace:
    from mjx_grasp import cli
    from mjx_grasp.config import PRESETS

    p = argparse.ArgumentParser(description=__doc__, epilog=cli.COMPILE_CACHE_HELP,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--preset", choices=PRESETS, default="cpu")
    p.add_argument("--run-dir", type=cli.folder, default=None, help="default: runs/<preset>-<algo>-s<seed>")
    p.add_argument("--overwrite", action="store_true", help="delete the run already in --run-dir and start over")
    p.add_argument("--seed", type=cli.seed, default=None)
    p.add_argument("--algo", choices=["matd3", "maddpg"], default=None)
    p.add_argument("--per", action=argparse.BooleanOptionalAction, default=None, help="prioritized replay")
    p.add_argument("--guidance", action=argparse.BooleanOptionalAction, default=None, help="guidance reward term")
    p.add_argument("--disturbance", action=argparse.BooleanOptionalAction, default=None,
                   help="train under randomised action noise, camera jitter and latency (config.TRAINING_DISTURBANCE); "
                        "default: the preset's (none)")
    p.add_argument("--total-env-steps", type=cli.bounded_int(1, cli.ENV_STEPS_MAX, "--total-env-steps"), default=None)
    p.add_argument("--resume", type=cli.folder, default=None, metavar="RUN_DIR")
    p.add_argument("--no-progress", action="store_true")
    p.add_argument("--json", action="store_true", help="end with one JSON line (every figure of the run) instead of the summary")
    p.add_argument("--devices", type=cli.bounded_int(1, 4096, "--devices"), default=None,
                   help="data-parallel devices (default: every device JAX sees, over all processes)")
    p.add_argument("--coordinator", default=None, metavar="HOST:PORT", help="multi-host: process 0's address")
    p.add_argument("--num-processes", type=cli.bounded_int(1, 4096, "--num-processes"), default=None)
    p.add_argument("--process-id", type=cli.bounded_int(0, 4095, "--process-id"), default=None)
    args = p.parse_args(argv)
    if args.resume is not None and (args.overwrite or args.run_dir is not None):
        p.error("--resume continues the run in its own folder: it takes neither --run-dir nor --overwrite")
    return args


def summary_text(run_dir: pathlib.Path, cfg, result: dict) -> str:
    """What a person wants at the end of a run: how good the policy got and when, where it is,
    and what to run next (``--json`` has every figure)."""
    from mjx_grasp.evaluation import SUCCESS_BAR, first_at_bar
    from mjx_grasp.rundir import RunDir

    run = RunDir(run_dir)
    lines = [f"trained {run_dir}: {result['env_steps']:,} env steps, {result['updates']:,} updates "
             f"in {result['wall_s'] / 60:.1f} min"]
    best = result["best"].get("eval")
    if best is not None:
        lines.append(f"best evaluation (action noise {cfg.eval_noise}): single-arm {100 * best['eval_single_success']:.0f} %, "
                     f"dual-arm {100 * best['eval_dual_success']:.0f} %, at {result['best']['env_steps']:,} env steps")
    bar = first_at_bar(run_dir) if run.metrics.is_file() else None
    target = f"{100 * SUCCESS_BAR['single']:.2f} / {100 * SUCCESS_BAR['dual']:.2f} %"
    lines.append(f"paper's bar ({target}): " + ("not reached" if bar is None else
                 f"first reached at {int(bar['env_steps']):,} env steps, {float(bar['wall_s']) / 60:.1f} min"))
    lines.append(f"policy: {run.best_policy}   curve: {run.learning_curve}   metrics: {run.metrics}")
    lines.append(f"next:   python eval.py reach {run_dir} --episodes 50 --mode dual")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    args = parse(argv)
    from mjx_grasp.cli import error
    from mjx_grasp.signals import outcome, stop_on_signals

    stop_on_signals()
    try:
        return _train(args)
    except KeyboardInterrupt as e:  # while starting up, before the run directory is known
        how, code = outcome(e)
        error(f"{how} before training started")
        return code


def _train(args: argparse.Namespace) -> int:
    from mjx_grasp.cli import error, print_json, write_error
    from mjx_grasp.signals import outcome, raise_if_pending

    multihost = [args.coordinator is not None, args.num_processes is not None, args.process_id is not None]
    try:
        if any(multihost):
            if not all(multihost):
                raise ValueError("multi-host needs --coordinator, --num-processes and --process-id together")
            from mjx_grasp.distributed import initialize

            initialize(args.coordinator, args.num_processes, args.process_id)
    except (ValueError, RuntimeError) as e:
        return error(str(e))
    from mjx_grasp.cli import use_compile_cache

    use_compile_cache()
    import jax

    from mjx_grasp.config import ConfigError, preset, with_variant
    from mjx_grasp.distributed import state_checksum
    from mjx_grasp.errors import TrainingError
    from mjx_grasp.rundir import RunDir, RunDirError, check_writable, read_config, removed_if_failed
    from mjx_grasp.training import Interrupted, train

    run_dir = args.resume if args.resume is not None else args.run_dir
    try:
        if args.resume is not None:
            run = RunDir(args.resume)
            if not run.config.is_file():
                raise TrainingError(f"cannot resume: {run.config} not found")
            cfg = read_config(run)
            if args.devices is not None and args.devices != cfg.num_devices:
                raise TrainingError(f"{args.resume} was trained on {cfg.num_devices} device(s); resume it on as many")
            run_dir, resume = args.resume, True
        else:
            cfg = with_variant(preset(args.preset), algo=args.algo, per=args.per, guidance=args.guidance,
                               seed=args.seed, total_env_steps=args.total_env_steps, disturbance=args.disturbance)
            cfg = dataclasses.replace(cfg, num_devices=args.devices if args.devices is not None else jax.device_count())
            cfg.validate()
            run_dir = args.run_dir or pathlib.Path("runs") / f"{args.preset}-{cfg.agent.algo}-s{cfg.seed}"
            resume = False
        with removed_if_failed():  # a run folder made here goes again if the run fails before writing to it
            check_writable(run_dir, "the run directory")
            raise_if_pending()  # a stop whose exception was lost while starting up
            summary = train(cfg, run_dir, resume=resume, progress=not args.no_progress, overwrite=args.overwrite)
    except Interrupted as e:
        error(str(e))
        return e.exit_code
    except KeyboardInterrupt as e:
        how, code = outcome(e)
        if run_dir is None:
            error(f"{how} before training started")
        elif (pathlib.Path(run_dir) / RunDir.CONFIG).is_file():
            error(f"{how}; {run_dir} is intact: continue with  python train.py --resume {run_dir}")
        else:
            error(f"{how} before the run in {run_dir} began: nothing to resume; start it again with the same command")
        return code
    except (ConfigError, TrainingError, RunDirError) as e:
        return error(str(e))
    except OSError as e:
        return error(write_error(e))
    result = {"run_dir": str(run_dir), "env_steps": summary["env_steps"], "updates": summary["updates"],
              "best": summary["best"], "wall_s": round(summary["wall_s"], 1), "timing_s": summary["timing_s"],
              "devices": cfg.num_devices, "process": jax.process_index(),
              "params_sha256": state_checksum(summary["state"].agent)}
    if args.json:
        print_json(result)
    elif jax.process_index() == 0:
        print(summary_text(pathlib.Path(run_dir), cfg, result))
    return 0


if __name__ == "__main__":
    from mjx_grasp.signals import exit_process

    exit_process(main())
