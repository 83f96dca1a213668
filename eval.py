"""Evaluate, replay and export trained reaching policies.

    python eval.py reach RUN_DIR --episodes 50 --mode single --noise 0.01 --seed 0 --json
    python eval.py robustness RUN_DIR                 # the paper's Table 3
    python eval.py experiments --suite compare --seeds 5 --out results/compare
    python eval.py replay POLICY --object mixed --episodes 50 --seed 0 --json [--video out.mp4] [--plots DIR]
    python eval.py export RUN_DIR --out policy.npz [--onnx policy.onnx]
"""

from __future__ import annotations

import argparse
import json
import pathlib
import sys


def _load(source: pathlib.Path):
    from mjx_grasp.rundir import load_trained, trained_config

    blob = load_trained(source)
    return trained_config(blob), blob["actor"]


def reach(args: argparse.Namespace) -> dict:
    from mjx_grasp.evaluation import ReachEvaluator

    cfg, actor = _load(args.policy)
    res = ReachEvaluator(cfg, args.episodes, args.seed, modes=(args.mode,))(actor, args.noise)[args.mode]
    return {"success_rate": res["success_rate"], "ci95": res["ci95"], "mean_steps": res["mean_steps"],
            "episodes": args.episodes, "mode": args.mode, "noise": args.noise, "seed": args.seed}


def robustness(args: argparse.Namespace) -> dict:
    from mjx_grasp.evaluation import robustness as table

    cfg, actor = _load(args.policy)
    rows = table(cfg, actor, args.episodes, args.seed, tuple(args.noises))
    if not args.json:
        print(f"{'noise':>6} | {'single-arm success':>26} | {'steps':>6} | {'dual-arm success':>26} | {'steps':>6} | paper (s/d)")
        for r in rows:
            s, d, paper = r["single"], r["dual"], r["paper_success_pct"]
            cell = lambda e: f"{e['success_rate']:6.1%} [{e['ci95'][0]:.1%}, {e['ci95'][1]:.1%}]"
            steps = lambda e: f"{e['mean_steps']:6.1f}" if e["mean_steps"] is not None else "     -"
            ref = f"{paper['single']:.2f} / {paper['dual']:.2f}" if paper else "-"
            print(f"{r['noise']:>6} | {cell(s):>26} | {steps(s)} | {cell(d):>26} | {steps(d)} | {ref}")
    return {"episodes": args.episodes, "seed": args.seed, "table": rows}


def experiments(args: argparse.Namespace) -> dict:
    from mjx_grasp.experiments import run_suite

    result = run_suite(args.suite, args.seeds, args.out, quick=args.quick, total_env_steps=args.total_env_steps,
                       progress=not args.no_progress, runs_dir=args.runs)
    if not args.no_progress:
        print((args.out / "report.md").read_text())
    return {"suite": args.suite, "out": str(args.out), "summary": result["summary"]}


def export(args: argparse.Namespace) -> int:
    from mjx_grasp.export import ExportError, export_npz, export_onnx
    from mjx_grasp.policy import PolicyFileError, load_policy
    from mjx_grasp.rundir import RunDirError

    try:
        out = export_npz(args.run, args.out)
        load_policy(out)  # read back what was written
        written = [str(out)]
        if args.onnx is not None:
            try:
                written.append(str(export_onnx(args.run, args.onnx)))
            except ImportError:
                raise ExportError("ONNX export needs the onnx package: pip install -e '.[export]'") from None
    except (ExportError, RunDirError, PolicyFileError, OSError) as e:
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
    from mjx_grasp.media import VideoRecorder
    from mjx_grasp.pick_place.suite import replay_suite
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
        result = replay_suite(policy, args.object, args.episodes, args.seed, args.noise, video=video,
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
    from mjx_grasp.evaluation import ROBUSTNESS_NOISES
    from mjx_grasp.modes import MODE_LABELS, Mode
    from mjx_grasp.objects import FOREIGN_KINDS

    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = p.add_subparsers(dest="cmd", required=True)
    r = sub.add_parser("reach", help="success rate and completion steps of the reaching policy")
    r.add_argument("policy", type=pathlib.Path, help="a run directory or its best_policy.pkl")
    r.add_argument("--episodes", type=int, default=50)
    r.add_argument("--mode", choices=MODE_LABELS, default=Mode.SINGLE.label)
    r.add_argument("--noise", type=float, default=0.0)
    r.add_argument("--seed", type=int, default=0)
    r.add_argument("--json", action="store_true", help="print only the JSON line")
    rp = sub.add_parser("replay", help="pick and place in classic MuJoCo: policy reach, scripted grasp sequence")
    rp.add_argument("policy", type=pathlib.Path, nargs="?", help="an exported policy .npz, or a run directory")
    rp.add_argument("--reach", choices=["policy", "ik"], default="policy",
                    help="ik: a diagnostic that reaches the pre-grasp points by IK instead of the policy")
    rp.add_argument("--object", choices=[*FOREIGN_KINDS, "mixed"], default="mixed")
    rp.add_argument("--episodes", type=int, default=50)
    rp.add_argument("--seed", type=int, default=0)
    rp.add_argument("--noise", type=float, default=0.0, help="sigma of Gaussian noise on the policy's actions")
    rp.add_argument("--json", action="store_true", help="one JSON line per episode, then the summary")
    rp.add_argument("--video", type=pathlib.Path, default=None, help="MP4 of the first episode (needs EGL or OSMesa)")
    rp.add_argument("--video-size", type=int, nargs=2, default=(640, 480), metavar=("W", "H"))
    rp.add_argument("--plots", type=pathlib.Path, default=None, help="joint-angle and TCP-path PNGs per object kind")
    rb = sub.add_parser("robustness", help="the paper's Table 3: success under action noise, both modes")
    rb.add_argument("policy", type=pathlib.Path, help="a run directory or its best_policy.pkl")
    rb.add_argument("--episodes", type=int, default=50)
    rb.add_argument("--seed", type=int, default=0)
    rb.add_argument("--noises", type=float, nargs="+", default=list(ROBUSTNESS_NOISES))
    rb.add_argument("--json", action="store_true", help="print only the JSON line")
    ex = sub.add_parser("experiments", help="train and test the comparison or the ablation over several seeds")
    ex.add_argument("--suite", choices=["compare", "ablation"], required=True)
    ex.add_argument("--seeds", type=int, default=5)
    ex.add_argument("--out", type=pathlib.Path, required=True)
    ex.add_argument("--runs", type=pathlib.Path, default=None,
                    help="the run pool (default OUT/runs); give both suites one pool to share their common runs")
    ex.add_argument("--quick", action="store_true", help="tiny runs that only exercise the machinery")
    ex.add_argument("--total-env-steps", type=int, default=None, help="override the cpu preset's 1.2 M per run")
    ex.add_argument("--no-progress", action="store_true")
    x = sub.add_parser("export", help="write the self-describing numpy policy file (and ONNX)")
    x.add_argument("run", type=pathlib.Path, help="a run directory or its best_policy.pkl")
    x.add_argument("--out", type=pathlib.Path, required=True)
    x.add_argument("--onnx", type=pathlib.Path, default=None)
    args = p.parse_args(argv)
    if args.cmd == "export":
        return export(args)
    if args.cmd == "replay":
        return replay(args)
    from mjx_grasp.config import ConfigError
    from mjx_grasp.trainer import TrainingError

    try:
        if getattr(args, "episodes", 1) < 1 or getattr(args, "noise", 0.0) < 0 or min(getattr(args, "noises", [0.0])) < 0:
            raise ValueError("--episodes must be >= 1 and noise levels >= 0")
        result = {"reach": reach, "robustness": robustness, "experiments": experiments}[args.cmd](args)
    except (ValueError, ConfigError, TrainingError) as e:  # ExportError (missing or unreadable policy) is a ValueError
        print(f"error: {e}", file=sys.stderr)
        return 2
    if args.cmd == "reach" and not args.json:
        steps = f"{result['mean_steps']:.1f}" if result["mean_steps"] is not None else "-"
        print(f"{args.mode}: success {result['success_rate']:.1%} (95% CI {result['ci95'][0]:.1%}-{result['ci95'][1]:.1%}), "
              f"mean steps {steps} over {args.episodes} episodes")
    print(json.dumps(result))
    return 0


if __name__ == "__main__":
    sys.exit(main())
