"""The conveyor cell's capacity: the most objects any dispatcher could remove, against arrivals.

    python bench/cell_capacity.py POLICY [--rates 1 2 4] [--seeds 101 102 ...] [--minutes 10]
        [--belt-speed 0.1] [--placement chute|table] [--reach-hold STEPS] [--busy 6/7 5/6 4/5]

For each rate and stream seed, every arrival's pick windows are planned from its true box as it
lands (``Cell.true_windows``: a perfect camera; the picks are not run), and the exact best
schedule (``capacity.best_schedule``) is found with the busy times the dispatcher predicts
from each pick's planned motion ("predicted": ``dispatch.free_at``, where objects are dropped
into bins) and for each pair of constant busy times (block / rod, seconds an arm is held from a
pick's start until it is free again; by default the dispatcher's constants for the placement,
``CellConfig.block_busy_s`` / ``rod_busy_s``, then 5/6 and 4/5; docs/conveyor_cell.md has the
measured pick times). The placement and the reach's hold shape the
windows (a rod's band depends on where it is carried; the leads on the hold). One JSON line per
rate and seed, then one summary line per rate: the bound's share of the arrivals over all seeds,
predicted and at each busy pair. This says what a rate asks of the cell before any pick runs
(docs/conveyor_cell.md, "Capacity").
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
    p.add_argument("policy", type=cli.file_path, help="a conveyor policy (its env config sets the scene)")
    p.add_argument("--rates", type=cli.rate, nargs="+", default=[1.0, 2.0, 4.0])
    p.add_argument("--seeds", type=cli.seed, nargs="+", default=list(range(101, 109)))
    p.add_argument("--minutes", type=cli.minutes, default=10.0)
    p.add_argument("--belt-speed", type=cli.moving_belt_speed, default=0.1)
    cli.add_cell_options(p)
    p.add_argument("--busy", type=cli.busy_pair, nargs="+", default=None,
                   help="constant block/rod busy seconds to compare with the predicted "
                        "(default: the dispatcher's constants for the placement, then 5/6 4/5)")
    args = p.parse_args()
    import os

    os.environ.setdefault("MUJOCO_GL", "egl")
    from mjx_grasp.cell import Cell, capacity
    from mjx_grasp.config import CellConfig, ConfigError
    from mjx_grasp.rundir import RunDirError, load_trained

    placed = CellConfig(placement=args.placement, reach_hold_steps=args.reach_hold)
    busy = list(dict.fromkeys(args.busy or [(placed.block_busy_s, placed.rod_busy_s), (5.0, 6.0), (4.0, 5.0)]))

    try:
        policy, trained = load_trained(args.policy)
        cli.check_sees_belt(args.policy, trained, "the capacity study")
    except (cli.CliError, ConfigError, RunDirError, ValueError) as e:
        sys.exit(cli.error(str(e)))
    for rate in args.rates:
        total = {"predicted": 0, **{f"{b:g}/{r:g}": 0 for b, r in busy}}
        arrived = 0
        for seed in args.seeds:
            cfg = CellConfig(belt_speed=args.belt_speed, rate=rate, minutes=args.minutes, placement=args.placement,
                             reach_hold_steps=args.reach_hold)
            cell = Cell(policy, cfg, seed, trained.env)
            try:
                windows = cell.true_windows()
            finally:
                cell.camera.close()
            recs = cell.records
            row = {"rate_per_minute": rate, "seed": seed, "objects": len(recs),
                   "slender": sum(r.true_mode == "dual" for r in recs), "with_a_window": len(windows)}
            configs = {"predicted": cell.cfg, **{f"{b:g}/{r:g}": cell.cfg.with_busy(b, r) for b, r in busy}}
            for name, busy_cfg in configs.items():  # cell.cfg: its leads are the hold's
                most = capacity.best_schedule(windows, busy_cfg).most
                row[f"most_removable_{name}"] = most
                total[name] += most if most is not None else 0
            arrived += len(recs)
            print(json.dumps(row), flush=True)
        print(json.dumps({"rate_per_minute": rate, "belt_speed": args.belt_speed, "minutes": args.minutes,
                          "placement": args.placement, "reach_hold_steps": args.reach_hold,
                          "seeds": args.seeds, "objects": arrived,
                          "most_removable_share": {k: round(v / arrived, 4) for k, v in total.items()}}), flush=True)


if __name__ == "__main__":
    main()
