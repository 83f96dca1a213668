"""Evaluate and export trained reaching policies.

    python eval.py reach RUN_DIR --episodes 50 --mode single --noise 0.01 --seed 0 --json
    python eval.py export RUN_DIR --out policy.npz [--onnx policy.onnx]
"""

from __future__ import annotations

import argparse
import json
import math
import pathlib
import sys


def wilson_interval(successes: int, n: int, z: float = 1.959964) -> tuple[float, float]:
    """95 % Wilson score interval of a binomial proportion."""
    if n == 0:
        return 0.0, 1.0
    p = successes / n
    centre = (p + z * z / (2 * n)) / (1 + z * z / n)
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / (1 + z * z / n)
    return max(0.0, centre - half), min(1.0, centre + half)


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
    x = sub.add_parser("export", help="write the self-describing numpy policy file (and ONNX)")
    x.add_argument("run", type=pathlib.Path, help="a run directory or its best_policy.pkl")
    x.add_argument("--out", type=pathlib.Path, required=True)
    x.add_argument("--onnx", type=pathlib.Path, default=None)
    args = p.parse_args(argv)
    if args.cmd == "export":
        return export(args)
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
