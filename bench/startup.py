"""Where each command's seconds go before and while it answers: import, setup, compile, work,
with an empty compile cache (cold) and then the same cache again (warm).

    python bench/startup.py --policy runs/cpu-matd3-s0 [--tree OTHER_CHECKOUT] [--only reach]

Every command runs as a fresh process (``python bench/startup.py --child ...``, which times
it from inside) and its wall time is taken from outside. The parts:

- import: seconds inside outermost ``import`` statements (JAX, MuJoCo, flax, ... and ours);
- compile: the union of JAX's own compile spans (tracing, lowering to MLIR, XLA's compile or
  its load from the persistent cache), from ``jax.monitoring``, less what overlaps an import;
- setup: the rest of the time before the command's ``work`` mark (``mjx_grasp.phases``);
- work: the rest after it (episodes, training iterations, files).

``train.py`` runs the cpu preset for two iterations (its evaluation compiled and run at the
end); ``first_env_step_s`` is the wall time to its first iteration's end. ``--tree`` runs the
same commands from another checkout (for example ``git worktree add /tmp/before REV``), cold
and warm, in the same run: before and after side by side. Last line: JSON, with the CPU.
"""

from __future__ import annotations

import argparse
import builtins
import json
import os
import pathlib
import platform
import runpy
import shutil
import subprocess
import sys
import tempfile
import threading
import time

ROOT = pathlib.Path(__file__).resolve().parents[1]
COMPILE_EVENTS = ("/jax/core/compile/jaxpr_trace_duration", "/jax/core/compile/jaxpr_to_mlir_module_duration",
                  "/jax/core/compile/backend_compile_duration")
PHASES_ENV = "MJX_GRASP_PHASES"  # mjx_grasp.phases.ENV, not imported here: the child must start bare


def commands(policy: pathlib.Path, scratch: pathlib.Path) -> dict[str, list[str]]:
    """Each command of the issue's list, as a user would type it (paths into ``scratch``)."""
    return {
        "train": ["train.py", "--total-env-steps", "2048", "--run-dir", str(scratch / "run"), "--no-progress",
                  "--json"],
        "reach": ["eval.py", "reach", str(policy), "--episodes", "50", "--json"],
        "robustness": ["eval.py", "robustness", str(policy), "--episodes", "50", "--noises", "0.01", "--json"],
        "replay": ["eval.py", "replay", str(policy), "--episodes", "2", "--json"],
        "conveyor": ["eval.py", "conveyor", str(policy), "--minutes", "1", "--json"],
        "export": ["eval.py", "export", str(policy), "--out", str(scratch / "export.npz")],
    }


# ------------------------------------------------------------------------------ child ----
def _union(spans: list[tuple[float, float]]) -> list[tuple[float, float]]:
    out: list[list[float]] = []
    for a, b in sorted(spans):
        if out and a <= out[-1][1]:
            out[-1][1] = max(out[-1][1], b)
        else:
            out.append([a, b])
    return [(a, b) for a, b in out]


def _length(spans: list[tuple[float, float]], lo: float = float("-inf"), hi: float = float("inf")) -> float:
    return sum((max(0.0, min(b, hi) - max(a, lo)) for a, b in spans), 0.0)


def _minus(spans: list[tuple[float, float]], cut: list[tuple[float, float]]) -> list[tuple[float, float]]:
    """``spans`` without the parts that ``cut`` covers (both unions)."""
    out = []
    for a, b in spans:
        pieces = [(a, b)]
        for c, d in cut:
            pieces = [p for x, y in pieces for p in ((x, min(y, c)), (max(x, d), y)) if p[1] > p[0]]
        out += pieces
    return out


def _rounded(x: object) -> object:
    if isinstance(x, dict):
        return {k: _rounded(v) for k, v in x.items()}
    return round(x, 3) if isinstance(x, float) else x


def child(result: pathlib.Path, script: str, args: list[str], launched: float) -> None:
    """Run ``script`` as ``python script args`` would, timing its imports and JAX's compiles."""
    imports: list[tuple[float, float]] = []
    compiles: list[tuple[float, float]] = []
    hits = [0]
    by_kind: dict[str, float] = {}  # summed seconds of each compile stage (they overlap across threads)
    local = threading.local()
    real_import = builtins.__import__
    listening = [False]

    def listen() -> None:
        from jax import monitoring

        def span(event: str, start: float, end: float, **_: object) -> None:
            if event in COMPILE_EVENTS:
                compiles.append((start, end))
                kind = event.rsplit("/", 1)[1].removesuffix("_duration")
                by_kind[kind] = by_kind.get(kind, 0.0) + end - start

        def event(name: str, **_: object) -> None:
            if name == "/jax/compilation_cache/cache_hits":
                hits[0] += 1

        monitoring.register_event_time_span_listener(span)
        monitoring.register_event_listener(event)

    def timed_import(name, globals=None, locals=None, fromlist=(), level=0):
        if getattr(local, "depth", 0):
            return real_import(name, globals, locals, fromlist, level)
        local.depth = 1
        t = time.time()
        try:
            return real_import(name, globals, locals, fromlist, level)
        finally:
            local.depth = 0
            end = time.time()
            if end - t > 1e-3:
                imports.append((t, end))
            if not listening[0] and "jax.monitoring" in sys.modules:
                listening[0] = True
                listen()

    def write() -> None:
        marks = {}
        marks_file = os.environ.get(PHASES_ENV)
        if marks_file and os.path.exists(marks_file):
            for line in pathlib.Path(marks_file).read_text().splitlines():
                m = json.loads(line)
                marks.setdefault(m["mark"], m["t"])
        end = time.time()
        imp = _union(imports)
        comp = _minus(_union(compiles), imp)
        work_at = marks.get("work", end)
        parts = {"import_s": _length(imp, launched, end), "compile_s": _length(comp, launched, end),
                 "setup_s": max(0.0, work_at - launched) - _length(imp, launched, work_at) - _length(comp, launched, work_at),
                 "work_s": max(0.0, end - work_at) - _length(imp, work_at, end) - _length(comp, work_at, end),
                 "inside_s": end - launched, "cache_hits": hits[0], "work_mark": "work" in marks,
                 "compile_stages_s": by_kind}
        if "first_env_step" in marks:
            t = marks["first_env_step"]
            parts["first_env_step"] = {"wall_s": t - launched, "import_s": _length(imp, launched, t),
                                       "compile_s": _length(comp, launched, t)}
        result.write_text(json.dumps(_rounded(parts)))

    builtins.__import__ = timed_import
    sys.argv = [script, *args]
    sys.path[0] = str(pathlib.Path(script).resolve().parent)
    code = 0
    try:
        runpy.run_path(script, run_name="__main__")
    except SystemExit as e:
        code = e.code if isinstance(e.code, int) else (0 if e.code is None else 1)
    finally:
        builtins.__import__ = real_import
        write()
    sys.stdout.flush()
    sys.stderr.flush()
    os._exit(code)  # no interpreter teardown to time


# ----------------------------------------------------------------------------- parent ----
def run_one(tree: pathlib.Path, argv: list[str], cache: pathlib.Path, scratch: pathlib.Path) -> dict:
    """One command in a fresh process; its parts and its wall time from outside."""
    for p in scratch.iterdir():
        shutil.rmtree(p) if p.is_dir() else p.unlink()
    marks, result = scratch.parent / "marks.jsonl", scratch.parent / "parts.json"
    for f in (marks, result):
        f.unlink(missing_ok=True)
    env = {k: v for k, v in os.environ.items() if k not in ("JAX_COMPILATION_CACHE_DIR", "MJX_GRASP_COMPILE_CACHE")}
    env |= {"JAX_COMPILATION_CACHE_DIR": str(cache), PHASES_ENV: str(marks), "PYTHONDONTWRITEBYTECODE": "0"}
    launched = time.time()
    done = subprocess.run([sys.executable, __file__, "--child", str(result), str(launched), str(tree / argv[0]),
                           *argv[1:]], cwd=scratch, env=env, capture_output=True, text=True)
    wall = time.time() - launched
    if done.returncode != 0:
        tail = (done.stderr.strip().splitlines() or ["(no message)"])[-1]
        raise SystemExit(f"error: {' '.join(argv)} failed (exit {done.returncode}): {tail}")
    parts = json.loads(result.read_text())
    return {"wall_s": round(wall, 3), **parts}


def cpu_name() -> str:
    try:
        out = subprocess.run(["lscpu"], capture_output=True, text=True).stdout
        return next(line.split(":", 1)[1].strip() for line in out.splitlines() if line.startswith("Model name"))
    except (OSError, StopIteration):
        return platform.processor() or "unknown"


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    if argv[:1] == ["--child"]:
        child(pathlib.Path(argv[1]), argv[3], argv[4:], float(argv[2]))
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--policy", type=pathlib.Path, required=True,
                   help="a run directory or policy file of the cpu preset (reach, robustness, replay, export)")
    p.add_argument("--conveyor-policy", type=pathlib.Path, default=ROOT / "tests" / "fixtures" / "conveyor_policy.npz",
                   help="a policy trained on the moving belt, for the conveyor")
    p.add_argument("--tree", type=pathlib.Path, action="append", default=[],
                   help="another checkout whose commands run the same way (repeatable); this one runs last")
    p.add_argument("--only", nargs="+", default=None, help="these commands only (train reach robustness replay conveyor export)")
    args = p.parse_args(argv)
    for path, flag in ((args.policy, "--policy"), (args.conveyor_policy, "--conveyor-policy")):
        if not path.exists():
            p.error(f"{flag}: {path} does not exist")
    for tree in args.tree:
        if not (tree / "train.py").is_file():
            p.error(f"--tree: {tree} holds no train.py")
    policy, conveyor_policy = args.policy.resolve(), args.conveyor_policy.resolve()
    out: dict = {"cpu": cpu_name(), "cores": os.cpu_count(), "python": platform.python_version(), "trees": {}}
    with tempfile.TemporaryDirectory(prefix="mjx-grasp-startup-") as tmp:
        scratch = pathlib.Path(tmp) / "cwd"
        scratch.mkdir()
        for tree in [*args.tree, ROOT]:
            tree = tree.resolve()
            table = commands(policy, scratch)
            table["conveyor"][2] = str(conveyor_policy)
            by_command = {}
            for name, cmd in table.items():
                if args.only and name not in args.only:
                    continue
                cache = pathlib.Path(tmp) / f"cache-{len(out['trees'])}-{name}"
                cold = run_one(tree, cmd, cache, scratch)
                warm = run_one(tree, cmd, cache, scratch)
                by_command[name] = {"cold": cold, "warm": warm}
                print(f"{tree.name:>12} {name:>10}: cold {cold['wall_s']:6.1f} s (compile {cold['compile_s']:5.1f}), "
                      f"warm {warm['wall_s']:6.1f} s (compile {warm['compile_s']:5.1f}, {warm['cache_hits']} cache hits)",
                      file=sys.stderr, flush=True)
            out["trees"][str(tree)] = by_command
    print(json.dumps(out))
    return 0


if __name__ == "__main__":
    sys.exit(main())
