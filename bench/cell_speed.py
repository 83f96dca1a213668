"""Wall time per simulated minute of the conveyor cell, this checkout and others side by side.

    python bench/cell_speed.py docs/belt_sweep/conveyor_s0.npz [--rate 4] [--minutes 10] [--seed 9191]
        [--repeats 1] [--placement chute|table] [--reach-hold STEPS] [--tree OTHER_CHECKOUT ...]

Each run is ``eval.py conveyor POLICY --rate R --minutes M --seed S --json`` (and the placement
and the hold when given: without them each checkout runs its own defaults) in a fresh process
of the checkout named (this one first, then each ``--tree``, for example ``git worktree add
/tmp/before REV``), one after the other so that none shares the cores with another. What is
timed is the cell's own loop (the summary's ``wall_s``: physics, camera, planning and the
picks' hand-over; imports and building the scene are not in it). Prints one JSON object: the
CPU, and per checkout the median seconds per simulated minute over the repeats, each run's
figure, and what the run removed (so a speed-up that changed the outcome shows).
"""

from __future__ import annotations

import argparse
import json
import pathlib
import statistics
import subprocess
import sys

HERE = pathlib.Path(__file__).resolve().parents[1]
sys.path.insert(0, str(HERE / "bench"))
sys.path.insert(0, str(HERE))

from startup import cpu_name  # noqa: E402  (the bench folder's own helper)

from mjx_grasp import cli  # noqa: E402  (the command lines' range-checked flag types)


def run_once(tree: pathlib.Path, policy: pathlib.Path, rate: float, minutes: float, seed: int,
             cell_args: list[str]) -> dict:
    """One conveyor run in ``tree`` (with ``cell_args`` added); its summary line."""
    argv = [sys.executable, str(tree / "eval.py"), "conveyor", str(policy), "--rate", str(rate), "--minutes", str(minutes),
            "--seed", str(seed), "--json", *cell_args]
    helps = subprocess.run(argv[:3] + ["--help"], capture_output=True, text=True, cwd=tree).stdout
    if "--no-progress" in helps:  # older checkouts have no bar with --json, newer ones put it on stderr
        argv.append("--no-progress")
    done = subprocess.run(argv, capture_output=True, text=True, cwd=tree)
    if done.returncode != 0:
        raise SystemExit(f"error: the run in {tree} failed: {done.stderr.strip().splitlines()[-1:]}")
    return json.loads(done.stdout.strip().splitlines()[-1])


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("policy", type=cli.file_path, help="a conveyor-preset policy (run directory or .npz)")
    p.add_argument("--rate", type=cli.rate, default=4.0)
    p.add_argument("--minutes", type=cli.minutes, default=10.0)
    p.add_argument("--seed", type=cli.seed, default=9191)
    p.add_argument("--repeats", type=cli.bounded_int(1, 100, "--repeats"), default=1)
    p.add_argument("--placement", choices=("table", "chute"), default=None)
    p.add_argument("--reach-hold", type=cli.bounded_int(1, 1000, "--reach-hold"), default=None, metavar="STEPS")
    p.add_argument("--tree", type=pathlib.Path, action="append", default=[], help="another checkout to time the same way")
    args = p.parse_args(argv)
    cell_args = ([] if args.placement is None else ["--placement", args.placement]) + (
        [] if args.reach_hold is None else ["--reach-hold", str(args.reach_hold)])
    if not args.policy.exists():
        raise SystemExit(f"error: {args.policy} does not exist")
    for tree in args.tree:
        if not (tree / "eval.py").is_file():
            raise SystemExit(f"error: --tree {tree} is not a checkout (no eval.py)")
    policy = args.policy.resolve()
    out = {"cpu": cpu_name(), "rate": args.rate, "minutes": args.minutes, "seed": args.seed, "cell_args": cell_args,
           "trees": {}}
    for tree in [HERE, *[t.resolve() for t in args.tree]]:
        runs = [run_once(tree, policy, args.rate, args.minutes, args.seed, cell_args) for _ in range(args.repeats)]
        per_minute = [r["wall_s_per_simulated_minute"] for r in runs]
        out["trees"][str(tree)] = {
            "wall_s_per_simulated_minute": round(statistics.median(per_minute), 2), "runs": per_minute,
            "objects": runs[0]["objects"], "removed": runs[0]["removed"], "camera_frames": runs[0]["camera_frames"],
            "arm_arm_contacts": runs[0]["arm_arm_contacts"]}
    first = next(iter(out["trees"].values()))
    for row in list(out["trees"].values())[1:]:
        row["times_this_checkout"] = round(row["wall_s_per_simulated_minute"] / first["wall_s_per_simulated_minute"], 2)
    print(json.dumps(out))
    return 0


if __name__ == "__main__":
    sys.exit(main())
