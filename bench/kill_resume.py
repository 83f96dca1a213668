"""Kill test: a smoke-preset training killed with SIGKILL again and again, resumed each time,
must end exactly where an uninterrupted run ends.

    python bench/kill_resume.py --kills 20 --work /tmp/kill-test

Runs ``python train.py --preset smoke`` once without interruption (the reference), then the
same run killed ``--kills`` times: every other kill at a random moment (setup, compile,
training), the others the instant a checkpoint's temporary file appears (in the middle of
a checkpoint write). After each kill the run is resumed with ``--resume``; after the last one
it runs to the end. Compared with the reference: the exported best policy (weights and
metadata), the final checkpoint's every array, and metrics.csv (all columns but the clock).
The last line is JSON.
"""

from __future__ import annotations

import argparse
import csv
import json
import os
import pathlib
import random
import signal
import subprocess
import sys
import time

ROOT = pathlib.Path(__file__).resolve().parents[1]
CLOCK_COLUMNS = ("wall_s", "updates_per_s")


def _command(run: pathlib.Path) -> list[str]:
    if (run / "config.json").is_file():
        return [sys.executable, "train.py", "--resume", str(run), "--no-progress"]
    return [sys.executable, "train.py", "--preset", "smoke", "--run-dir", str(run), "--no-progress", "--overwrite"]


def _run_to_end(run: pathlib.Path, env: dict) -> None:
    out = subprocess.run(_command(run), cwd=ROOT, env=env, capture_output=True, text=True)
    if out.returncode != 0:
        raise SystemExit(f"training failed: {out.stderr.strip().splitlines()[-1:]}")


def _kill_once(run: pathlib.Path, env: dict, during_write: bool, rng: random.Random, limit_s: float) -> str:
    """Start (or resume) the run and SIGKILL it; what happened: killed, killed_in_write, finished."""
    proc = subprocess.Popen(_command(run), cwd=ROOT, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE,
                            text=True)
    deadline = time.monotonic() + (limit_s if during_write else rng.uniform(2.0, limit_s))
    ckpt_dir = run / "checkpoints"
    while time.monotonic() < deadline:
        if proc.poll() is not None:
            err = proc.stderr.read()
            if proc.returncode != 0:
                raise SystemExit(f"a resume failed (exit {proc.returncode}): {err.strip().splitlines()[-1:]}")
            return "finished"
        if during_write and ckpt_dir.is_dir() and any(ckpt_dir.glob(".checkpoint.tmp-*")):
            proc.send_signal(signal.SIGKILL)
            proc.wait()
            return "killed_in_write"
        time.sleep(0.001 if during_write else 0.05)
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    return "killed"


def _policy(path: pathlib.Path) -> tuple[dict, dict]:
    import numpy as np

    with np.load(path, allow_pickle=False) as f:
        arrays = {k: f[k] for k in f.files}
    return json.loads(str(arrays.pop("meta"))), arrays


def _same_policy(a: pathlib.Path, b: pathlib.Path) -> bool:
    import numpy as np

    (ma, wa), (mb, wb) = _policy(a), _policy(b)
    return ma == mb and wa.keys() == wb.keys() and all(np.array_equal(wa[k], wb[k]) for k in wa)


def _same_checkpoint(a: pathlib.Path, b: pathlib.Path) -> bool:
    import numpy as np
    from flax import serialization

    sa, sb = (serialization.msgpack_restore(p.read_bytes())["state"] for p in (a, b))
    return sa.keys() == sb.keys() and all(np.array_equal(sa[k], sb[k]) for k in sa)


def _metrics(path: pathlib.Path) -> list[dict]:
    with open(path, newline="") as f:
        return [{k: v for k, v in r.items() if k not in CLOCK_COLUMNS} for r in csv.DictReader(f)]


def main() -> None:
    from mjx_grasp import cli

    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--kills", type=cli.bounded_int(1, 1000, "--kills"), default=20)
    p.add_argument("--work", type=pathlib.Path, default=pathlib.Path("runs/kill-test"))
    p.add_argument("--seed", type=cli.seed, default=0, help="of the kill times (the training seed is the preset's)")
    p.add_argument("--max-wait", type=cli.finite_float(1.0, 3600.0, "--max-wait"), default=60.0,
                   help="seconds a run may live before its kill")
    args = p.parse_args()
    rng = random.Random(args.seed)
    env = {**os.environ, "JAX_COMPILATION_CACHE_DIR": os.environ.get("JAX_COMPILATION_CACHE_DIR",
                                                                    str(args.work / "jax-cache"))}
    ref, killed = args.work / "reference", args.work / "killed"
    t0 = time.perf_counter()
    if not (ref / "checkpoints" / "checkpoint.msgpack").is_file() or not (ref / "best_policy.npz").is_file():
        _run_to_end(ref, env)
    outcomes = []
    while len([o for o in outcomes if o != "finished"]) < args.kills:
        outcome = _kill_once(killed, env, during_write=len(outcomes) % 2 == 1, rng=rng, limit_s=args.max_wait)
        outcomes.append(outcome)
        print(f"{len(outcomes):3d}: {outcome}", file=sys.stderr, flush=True)
        if outcome == "finished":  # the run got to its end between kills: start it again from scratch
            import shutil

            shutil.rmtree(killed)
    _run_to_end(killed, env)
    result = {"kills": sum(o != "finished" for o in outcomes),
              "kills_during_checkpoint_write": outcomes.count("killed_in_write"),
              "runs_finished_between_kills": outcomes.count("finished"),
              "policy_equal": _same_policy(ref / "best_policy.npz", killed / "best_policy.npz"),
              "checkpoint_equal": _same_checkpoint(ref / "checkpoints/checkpoint.msgpack",
                                                   killed / "checkpoints/checkpoint.msgpack"),
              "metrics_equal": _metrics(ref / "metrics.csv") == _metrics(killed / "metrics.csv"),
              "wall_s": round(time.perf_counter() - t0, 1)}
    print(json.dumps(result))


if __name__ == "__main__":
    main()
