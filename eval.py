"""Evaluate, replay and export trained reaching policies.

    python eval.py reach RUN_DIR --episodes 50 --mode single --noise 0.01 --seed 0 --json
    python eval.py replay POLICY --object mixed --episodes 50 --seed 0 --json [--video out.mp4] [--plots DIR]
    python eval.py export RUN_DIR --out policy.npz [--onnx policy.onnx]
"""

from __future__ import annotations

import argparse
import json
import pathlib
import sys


from mjx_grasp.evaluation import wilson_interval  # noqa: E402  (the CLI's public helper)


def reach(args: argparse.Namespace) -> dict:
    import jax
    import jax.numpy as jnp
    import numpy as np

    from mjx_grasp import tasks
    from mjx_grasp.agents import MultiAgentTD3
    from mjx_grasp.env import ReachEnv
    from mjx_grasp.training import config_from_json, evaluate_actor

    from mjx_grasp.export import load_trained

    blob = load_trained(args.policy)
    cfg = config_from_json(json.dumps(blob["config"]))
    step = cfg.step_size_schedule[1]  # the policy's final step size
    env = ReachEnv(cfg.env)
    agent = MultiAgentTD3(cfg.agent)
    modes = jnp.full(args.episodes, tasks.SINGLE if args.mode == "single" else tasks.DUAL)
    out = jax.device_get(jax.jit(lambda a: evaluate_actor(env, agent, a, modes, args.seed, step, args.noise))(blob["actor"]))
    success = np.asarray(out["success"])
    k = int(success.sum())
    lo, hi = wilson_interval(k, args.episodes)
    mean_steps = float(np.asarray(out["steps"])[success].mean()) if k else None
    return {"success_rate": k / args.episodes, "ci95": [round(lo, 4), round(hi, 4)],
            "mean_steps": mean_steps, "episodes": args.episodes, "mode": args.mode, "noise": args.noise}


def export(args: argparse.Namespace) -> int:
    from mjx_grasp.export import ExportError, export_npz, export_onnx
    from mjx_grasp.policy import PolicyFileError, load_policy

    try:
        out = export_npz(args.run, args.out)
        load_policy(out)  # read back what was written
        written = [str(out)]
        if args.onnx is not None:
            try:
                written.append(str(export_onnx(args.run, args.onnx)))
            except ImportError:
                raise ExportError("ONNX export needs the onnx package: pip install -e '.[export]'") from None
    except (ExportError, PolicyFileError, OSError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    print(json.dumps({"written": written}))
    return 0


def resolve_policy_file(path: pathlib.Path) -> pathlib.Path:
    """A policy file, or a run directory's exported best policy."""
    if path.is_dir():
        candidate = path / "best_policy.npz"
        if not candidate.is_file():
            raise ValueError(f"{path} holds no best_policy.npz: export one with `python eval.py export {path} --out FILE`")
        return candidate
    return path


def replay(args: argparse.Namespace) -> int:
    import os

    if args.video is not None:
        os.environ.setdefault("MUJOCO_GL", "egl")  # before mujoco creates a GL context
    from mjx_grasp import evaluation
    from mjx_grasp.media import VideoRecorder
    from mjx_grasp.policy import PolicyFileError, load_policy

    try:
        if args.episodes < 1 or args.noise < 0:
            raise ValueError("--episodes must be >= 1 and --noise >= 0")
        if args.policy is None and args.reach == "policy":
            raise ValueError("give a POLICY file or run directory (or --reach ik for the scripted diagnostic)")
        policy = load_policy(resolve_policy_file(args.policy)) if args.policy is not None else None
    except (ValueError, PolicyFileError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    video = VideoRecorder(args.video, width=args.video_size[0], height=args.video_size[1]) if args.video else None

    def show(i: int, summary: dict) -> None:
        if args.json:
            print(json.dumps({"episode": i, **summary}), flush=True)
        else:
            print(f"episode {i:3d} {summary['kind']:<9} {summary['grasp']:<6} {summary['outcome']:<16} "
                  f"reach {summary['reach_steps']:3d} steps  {summary['detail']}", flush=True)

    try:
        result = evaluation.replay_suite(policy, args.object, args.episodes, args.seed, args.noise, video=video,
                                         plots_dir=args.plots, on_episode=show, progress=not args.json,
                                         reach=args.reach)
    finally:
        if video is not None:
            try:
                written = video.close()
            except Exception as e:  # a missing codec or GL library must not cost the results
                print(f"error: could not write the video: {e}", file=sys.stderr)
            else:
                if written is not None and not args.json:
                    print(f"video: {written}")
    if not args.json:
        print(f"success {result['success_rate']:.1%} (95% CI {result['ci95'][0]:.1%}-{result['ci95'][1]:.1%}) "
              f"over {result['episodes']} episodes; failures {result['failures']}")
    print(json.dumps(result))
    return 0


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = p.add_subparsers(dest="cmd", required=True)
    r = sub.add_parser("reach", help="success rate and completion steps of the reaching policy")
    r.add_argument("policy", type=pathlib.Path, help="a run directory or its best_policy.pkl")
    r.add_argument("--episodes", type=int, default=50)
    r.add_argument("--mode", choices=["single", "dual"], default="single")
    r.add_argument("--noise", type=float, default=0.0)
    r.add_argument("--seed", type=int, default=0)
    r.add_argument("--json", action="store_true", help="print only the JSON line")
    rp = sub.add_parser("replay", help="pick and place in classic MuJoCo: policy reach, scripted grasp sequence")
    rp.add_argument("policy", type=pathlib.Path, nargs="?", help="an exported policy .npz, or a run directory")
    rp.add_argument("--reach", choices=["policy", "ik"], default="policy",
                    help="ik: a diagnostic that reaches the pre-grasp points by IK instead of the policy")
    rp.add_argument("--object", choices=["gangue", "wood", "long_wood", "rod", "mixed"], default="mixed")
    rp.add_argument("--episodes", type=int, default=50)
    rp.add_argument("--seed", type=int, default=0)
    rp.add_argument("--noise", type=float, default=0.0, help="sigma of Gaussian noise on the policy's actions")
    rp.add_argument("--json", action="store_true", help="one JSON line per episode, then the summary")
    rp.add_argument("--video", type=pathlib.Path, default=None, help="MP4 of the first episode (needs EGL or OSMesa)")
    rp.add_argument("--video-size", type=int, nargs=2, default=(640, 480), metavar=("W", "H"))
    rp.add_argument("--plots", type=pathlib.Path, default=None, help="joint-angle and TCP-path PNGs per object kind")
    x = sub.add_parser("export", help="write the self-describing numpy policy file (and ONNX)")
    x.add_argument("run", type=pathlib.Path, help="a run directory or its best_policy.pkl")
    x.add_argument("--out", type=pathlib.Path, required=True)
    x.add_argument("--onnx", type=pathlib.Path, default=None)
    args = p.parse_args(argv)
    if args.cmd == "export":
        return export(args)
    if args.cmd == "replay":
        return replay(args)
    try:
        if args.episodes < 1 or args.noise < 0:
            raise ValueError("--episodes must be >= 1 and --noise >= 0")
        result = reach(args)
    except ValueError as e:  # ExportError (missing or unreadable policy) is a ValueError
        print(f"error: {e}", file=sys.stderr)
        return 2
    if not args.json:
        print(f"{args.mode}: success {result['success_rate']:.1%} (95% CI {result['ci95'][0]:.1%}-{result['ci95'][1]:.1%}), "
              f"mean steps {result['mean_steps']:.1f} over {args.episodes} episodes")
    print(json.dumps(result))
    return 0


if __name__ == "__main__":
    sys.exit(main())
