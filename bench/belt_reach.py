"""Reaching success against belt speed: a conveyor policy beside the IK oracle's ceiling.

    python bench/belt_reach.py POLICY [--speeds 0 0.05 0.1 0.2 0.3 0.4] [--episodes 50] [--seed 777]

The same fixed episodes per mode at every speed (action noise 0.01, the paper's), in the MJX
env: the policy, and the oracle that every step commands the tool-down IK solution of the true
target (``evaluation.oracle_act``), so each rate stands beside the best any policy can do. This
is how the conveyor preset's top speed was found (docs/moving_belt.md). One JSON line per speed,
then a JSON summary line.
"""

from __future__ import annotations

import argparse
import json
import pathlib
import sys

ROOT = pathlib.Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))


def main() -> None:
    from mjx_grasp import cli

    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("policy", type=cli.file_path, help="a conveyor-preset run directory or policy file")
    p.add_argument("--speeds", type=cli.belt_speed, nargs="+", default=[0.0, 0.05, 0.1, 0.2, 0.3, 0.4])
    p.add_argument("--episodes", type=cli.episodes, default=50)
    p.add_argument("--seed", type=cli.seed, default=777)
    args = p.parse_args()
    from mjx_grasp.config import ConfigError
    from mjx_grasp.evaluation import ReachEvaluator
    from mjx_grasp.export import actor_params
    from mjx_grasp.reach import Spec
    from mjx_grasp.rundir import RunDirError, load_trained

    try:
        policy, cfg = load_trained(args.policy)
        if any(v > 0 for v in args.speeds):
            cli.check_sees_belt(args.policy, cfg, "a moving belt")
    except (cli.CliError, ConfigError, RunDirError, ValueError) as e:
        sys.exit(cli.error(str(e)))
    actor = actor_params(policy)
    ours, oracle = ReachEvaluator(cfg, args.episodes, args.seed), ReachEvaluator(cfg, args.episodes, args.seed, oracle=True)
    rows = []
    for v in args.speeds:
        spec = Spec(action_noise=0.01, belt_speed=v)
        a, b = ours(actor, spec), oracle(None, spec)
        row = {"belt_speed": v, **{f"policy_{m}": a[m]["success_rate"] for m in a},
               **{f"oracle_{m}": b[m]["success_rate"] for m in b}}
        rows.append(row)
        print(json.dumps(row), flush=True)
    print(json.dumps({"policy": str(args.policy), "episodes": args.episodes, "seed": args.seed, "rows": rows}))


if __name__ == "__main__":
    main()
