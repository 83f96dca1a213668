"""Fault probe: every command run against bad flags, damaged files, symlinks out of the folder it
is given, a full disk and signals at random moments, each run checked the same way.

    python bench/fault_probe.py --work /tmp/fault-probe --table cases.md

The table of its last run, and what the cases are for, is docs/faults.md.

A case passes when its exit code is the documented one (0 done, 2 refused or failed with a
message, 130 / 143 stopped by SIGINT / SIGTERM), stderr holds no traceback, a refusal says
``error:`` in one line, every stdout line of ``--json`` is JSON, no temporary file is left, no
process of its group outlives it by more than 5 s (a pool worker polls its parent), no file
outside the folders the case names was touched (a sentinel file that the symlinks point at,
and every other file of the work folder), and what the case says is kept is whole (a run that
resumes to its end, outputs all there or all gone).

The full-disk cases need a small tmpfs, so root (they are reported as skipped otherwise). The
first step trains a short smoke run (about a minute) that the run-directory cases copy. Prints
a JSON line; ``--table`` writes the Markdown table of the cases.
"""

from __future__ import annotations

import argparse
import contextlib
import dataclasses
import hashlib
import json
import os
import pathlib
import random
import shutil
import signal
import subprocess
import sys
import time
from collections.abc import Callable

ROOT = pathlib.Path(__file__).resolve().parents[1]
POLICY = ROOT / "tests" / "fixtures" / "conveyor_policy.npz"
RUN_STEPS = 16_384  # smoke: 64 iterations, one evaluation and one checkpoint
SIGNAL_NAMES = {signal.SIGINT: "SIGINT", signal.SIGTERM: "SIGTERM"}


@dataclasses.dataclass
class Probe:
    """The folders a probe works in: ``work`` (every command's cwd), ``outside`` (what links
    point at, never to change), ``full`` (a small tmpfs, or None) and the finished smoke run."""

    work: pathlib.Path
    outside: pathlib.Path
    full: pathlib.Path | None
    run: pathlib.Path
    env: dict[str, str]
    rng: random.Random
    failed: pathlib.Path  # the stderr of each failed case


@dataclasses.dataclass
class Case:
    name: str
    command: Callable[[Probe], list[str]]  # arguments after ``python``
    expect: tuple[int, ...]
    kept: str  # what the table says was kept
    setup: Callable[[Probe], None] | None = None
    named: tuple[str, ...] = ()  # paths under work (or "full") the command may write
    signal: tuple[int, float, float] | None = None  # signal, and the window (s) it is sent in
    check: Callable[[Probe, int, str], None] | None = None  # (probe, exit, stderr): AssertionError if not kept
    needs_full: bool = False
    results_on_failure: bool = False  # a failed output still prints the results (JSON) on stdout


def _train(*args: str) -> list[str]:
    return [str(ROOT / "train.py"), *args]


def _eval(*args: str) -> list[str]:
    return [str(ROOT / "eval.py"), *args]


def _bench(script: str, *args: str) -> list[str]:
    return [str(ROOT / "bench" / script), *args]


# ------------------------------------------------------------------------- the folders ----
def _snapshot(folder: pathlib.Path, skip: tuple[pathlib.Path, ...]) -> dict[str, str]:
    """Every path under ``folder`` with a digest of its bytes (or link target), but ``skip``."""
    out: dict[str, str] = {}
    if not folder.exists():
        return out
    for p in sorted(folder.rglob("*")):
        if any(p == s or s in p.parents for s in skip):
            continue
        if p.is_symlink():
            out[str(p)] = "-> " + os.readlink(p)
        elif p.is_file():
            out[str(p)] = hashlib.sha256(p.read_bytes()).hexdigest()
        else:
            out[str(p)] = "dir"
    return out


def _leftovers(*folders: pathlib.Path) -> list[str]:
    """Temporary files of an atomic write (``.NAME.tmp-PID.EXT``) or of a video encoder."""
    found = []
    for folder in folders:
        if folder.exists():
            found += [str(p) for p in folder.rglob("*") if ".tmp-" in p.name or p.name.endswith(".tmp")]
    return found


def _is_mount(path: pathlib.Path) -> bool:
    return subprocess.run(["mountpoint", "-q", str(path)]).returncode == 0


def _mount_full(path: pathlib.Path, kib: int) -> bool:
    """A tmpfs of ``kib`` KiB at ``path`` (mounted again if it went away); False without root."""
    path.mkdir(parents=True, exist_ok=True)
    if _is_mount(path):
        _resize_full(path, kib)
        return True
    done = subprocess.run(["mount", "-t", "tmpfs", "-o", f"size={kib}k", "tmpfs", str(path)], capture_output=True)
    return done.returncode == 0 and _is_mount(path)


def _resize_full(path: pathlib.Path, kib: int) -> None:
    subprocess.run(["mount", "-o", f"remount,size={kib}k", str(path)], check=True, capture_output=True)


def _fill(path: pathlib.Path) -> None:
    """Fill the tmpfs up to its last few KiB (never a folder that is not a mount: that would fill
    the machine's own disk)."""
    if not _is_mount(path):
        raise OSError(f"{path} is not a mounted tmpfs")
    fd = os.open(path / "filler", os.O_WRONLY | os.O_CREAT | os.O_TRUNC)
    written = 1
    # ENOSPC ends it: the writes are unbuffered, so closing the file raises nothing more
    with contextlib.suppress(OSError):
        while written:
            written = os.write(fd, b"\0" * 4096)
    os.close(fd)


def _copy_run(probe: Probe, name: str) -> pathlib.Path:
    dest = probe.work / name
    shutil.copytree(probe.run, dest, symlinks=True)
    return dest


def _resumes_to_the_end(probe: Probe, run: pathlib.Path, again: tuple[str, ...] | None = None) -> None:
    """``--resume`` trains ``run`` to its end; a run stopped before it began (no config.json yet)
    is started with ``again``, the same command, as its message says."""
    if again is not None and not (run / "config.json").exists():
        command, what = [*again, "--json"], "the same command"
    else:
        command, what = _train("--resume", str(run), "--no-progress", "--json"), "the resume"
    done = subprocess.run([sys.executable, *command], cwd=probe.work, env=probe.env, capture_output=True, text=True,
                          timeout=900)
    assert done.returncode == 0, f"{what} failed: {done.stderr.strip().splitlines()[-1:]}"
    rows = (run / "metrics.csv").read_text().strip().splitlines()[1:]
    assert [int(r.split(",")[0]) for r in rows] == list(range(1, len(rows) + 1)), "metrics.csv has gaps"
    assert json.loads(done.stdout.strip().splitlines()[-1])["env_steps"] >= RUN_STEPS


# --------------------------------------------------------------------------- the cases ----
def _cases() -> list[Case]:
    cases: list[Case] = []
    add = cases.append
    outside_file = "outside/sentinel.txt"

    # bad flags
    for flags, why in ((["--total-env-steps", "-5"], "negative step count"), (["--preset", "nope"], "unknown preset"),
                       (["--seed", "1e400"], "seed not an integer"), (["--run-dir", ""], "empty path"),
                       (["--devices", "0"], "zero devices")):
        add(Case(f"train.py {' '.join(flags)} ({why})", lambda p, f=flags: _train(*f), (2,), "nothing written"))
    for args, why in ((["reach", "missing.npz"], "no such policy"),
                      (["reach", "policy.npz", "--episodes", "0"], "zero episodes"),
                      (["reach", "policy.npz", "--noise", "nan"], "NaN noise"),
                      (["conveyor", "policy.npz", "--rate", "-1"], "negative rate"),
                      (["conveyor", "policy.npz", "--minutes", "inf"], "infinite run"),
                      (["robustness", "policy.npz", "--noises", "inf"], "infinite noise"),
                      (["pick-place", "policy.npz", "--video", "v.txt"], "video not .mp4"),
                      (["belt", "policy.npz", "--out", ""], "empty output folder"),
                      (["export", "policy.npz", "--out", "policy.npz"], "export onto an existing file")):
        add(Case(f"eval.py {' '.join(args)} ({why})", lambda p, a=args: _eval(*a), (2,), "the policy file unchanged",
                 setup=lambda p: shutil.copy(POLICY, p.work / "policy.npz")))
    for args, why in ((["--rates", "nan"], "NaN rate"), (["--minutes", "inf"], "infinite run"),
                      (["--busy", "nan/nan"], "NaN pick times"), (["--belt-speed", "0"], "a stopped belt")):
        add(Case(f"bench/cell_capacity.py {' '.join(args)} ({why})",
                 lambda p, a=args: _bench("cell_capacity.py", "policy.npz", *a), (2,), "nothing written",
                 setup=lambda p: shutil.copy(POLICY, p.work / "policy.npz")))

    # damaged files
    def damaged_policy(kind: str) -> Callable[[Probe], None]:
        def setup(p: Probe) -> None:
            data = POLICY.read_bytes()
            bad = {"truncated": data[: len(data) // 2], "random bytes": os.urandom(4096),
                   "a pickle": b"\x80\x04\x95" + os.urandom(64),
                   "flipped weight": data[:-200] + bytes([data[-200] ^ 0xFF]) + data[-199:]}[kind]
            (p.work / "damaged.npz").write_bytes(bad)
        return setup

    for kind in ("truncated", "random bytes", "a pickle", "flipped weight"):
        for sub in ("reach", "conveyor", "export"):
            extra = ["--out", "copy.npz"] if sub == "export" else []
            add(Case(f"eval.py {sub} on a policy file: {kind}", lambda p, s=sub, e=extra: _eval(s, "damaged.npz", *e),
                     (2,), "no output file", setup=damaged_policy(kind)))

    def damaged_config(edit: Callable[[str], str]) -> Callable[[Probe], None]:
        def setup(p: Probe) -> None:
            run = _copy_run(p, "damaged-run")
            (run / "config.json").write_text(edit((run / "config.json").read_text()))
            (run / "best_policy.npz").unlink()  # nothing to take a removed field from
        return setup

    for edit, why in ((lambda t: t[: len(t) // 2], "cut in half"), (lambda t: t.replace("0.99", "NaN"), "NaN"),
                      (lambda t: t.replace('"estimator"', '"estimator_"'), "a field renamed"),
                      (_without_estimator, "the estimator removed (no policy file records it)"),
                      (lambda t: "[" * 100_000, "nested 1e5 deep")):
        add(Case(f"train.py --resume on a config.json: {why}", lambda p: _train("--resume", "damaged-run"), (2,),
                 "the run unchanged", setup=damaged_config(edit), named=()))

    def lost_checkpoint(p: Probe) -> None:
        shutil.rmtree(_copy_run(p, "lost") / "checkpoints")
    add(Case("train.py --resume on a run whose checkpoint is gone", lambda p: _train("--resume", "lost"), (2,),
             "metrics.csv and the policy file unchanged", setup=lost_checkpoint))

    def cut_metrics(p: Probe) -> None:
        run = _copy_run(p, "cut")
        text = (run / "metrics.csv").read_text()
        (run / "metrics.csv").write_text(text[: len(text) // 2])
    def names_the_lost_rows(p: Probe, rc: int, err: str) -> None:
        _assert("iterations are not in it" in err, "the warning does not say which iterations are gone")
        _resumes_to_the_end(p, p.work / "cut")
    add(Case("train.py --resume on a metrics.csv cut in half", lambda p: _train("--resume", "cut"), (0,),
             "the rows before the cut; a warning names the iterations lost", setup=cut_metrics, named=("cut",),
             check=names_the_lost_rows))

    # links out of the folder
    def linked(name: str) -> Callable[[Probe], None]:
        def setup(p: Probe) -> None:
            run = _copy_run(p, "linked")
            target = run / name
            if target.is_dir():
                shutil.rmtree(target)
            else:
                target.unlink(missing_ok=True)
            target.symlink_to(p.work.parent / (outside_file if name != "tb" else "outside"))
        return setup

    for name in (".lock", "tb", "metrics.csv", "checkpoints"):
        add(Case(f"train.py --resume on a run whose {name} links outside it", lambda p: _train("--resume", "linked"),
                 (2,), "the file it links to unchanged", setup=linked(name)))

    def not_a_run(p: Probe) -> None:
        (p.work / "mine").mkdir()
        (p.work / "mine" / "config.json").write_text('{"my": "settings"}')
        (p.work / "mine" / "tb").mkdir()
    add(Case("train.py --run-dir FOLDER --overwrite on a folder that holds no run",
             lambda p: _train("--preset", "smoke", "--run-dir", "mine", "--overwrite"), (2,), "the folder unchanged",
             setup=not_a_run))
    add(Case("eval.py export --out onto a link out of the folder, --overwrite",
             lambda p: _eval("export", "policy.npz", "--out", "link.npz", "--overwrite"),
             (0,), "the link replaced by the export; the file it linked to unchanged", named=("link.npz",),
             setup=lambda p: (shutil.copy(POLICY, p.work / "policy.npz"),
                              (p.work / "link.npz").symlink_to(p.work.parent / outside_file))))

    # a full disk
    smoke = lambda p: _train("--preset", "smoke", "--total-env-steps", str(RUN_STEPS), "--run-dir",  # noqa: E731
                             str(p.full / "run"), "--no-progress")

    def room_then(p: Probe, err: str, names: str, resume: bool) -> None:
        """The error names the file; with room again, --resume (or the same command) ends the run."""
        _assert(names in err, f"the error does not name {names}")
        _resize_full(p.full, 64 * 1024)
        (p.full / "filler").unlink(missing_ok=True)
        if resume:
            _resumes_to_the_end(p, p.full / "run")
            return
        done = subprocess.run([sys.executable, *smoke(p)], cwd=p.work, env=p.env, capture_output=True, text=True,
                              timeout=900)
        _assert(done.returncode == 0, f"the same command failed once there was room: {done.stderr.strip()[-200:]}")

    add(Case("train.py with its run directory on a full disk", smoke, (2,),
             "nothing cut short: the same command trains the run once there is room", named=("full",),
             setup=lambda p: _fill(p.full), needs_full=True,
             check=lambda p, rc, err: room_then(p, err, str(p.full / "run"), resume=False)))
    add(Case("train.py whose first checkpoint does not fit on the disk", smoke, (2,),
             "a run stopped before its checkpoint: --resume trains it to its end once there is room",
             named=("full",), needs_full=True,
             check=lambda p, rc, err: room_then(p, err, "checkpoint", resume=True)))
    for args, what in ((["export", "policy.npz", "--out", "{full}/p.npz", "--onnx", "{full}/p.onnx"], "export"),
                       (["conveyor", "policy.npz", "--minutes", "1", "--plots", "{full}/plots"], "conveyor --plots"),
                       (["pick-place", "policy.npz", "--episodes", "1", "--plots", "{full}/plots"],
                        "pick-place --plots")):
        add(Case(f"eval.py {what} onto a full disk", lambda p, a=args: _eval(*[x.format(full=p.full) for x in a]), (2,),
                 "no output file at all" + ("; the results printed" if what.startswith("conveyor") else ""),
                 named=("full",), needs_full=True, results_on_failure=what.startswith("conveyor"),
                 setup=lambda p: (shutil.copy(POLICY, p.work / "policy.npz"), _fill(p.full)),
                 check=lambda p, rc, err: _assert_only_filler(p)))

    # signals at random moments
    for sig in (signal.SIGINT, signal.SIGTERM):
        code = 128 + sig
        sig_run = _train("--preset", "smoke", "--total-env-steps", str(RUN_STEPS), "--run-dir", "sig-run", "--no-progress")
        add(Case(f"train.py, {SIGNAL_NAMES[sig]} at a random moment", lambda p, c=sig_run: c, (0, code),
                 "the run resumes to its end (stopped before it began: the same command trains it)", named=("sig-run",),
                 signal=(sig, 1.0, 45.0),
                 check=lambda p, rc, err, c=sig_run: _resumes_to_the_end(p, p.work / "sig-run", c) if rc != 0 else None))
        add(Case(f"eval.py conveyor --video, {SIGNAL_NAMES[sig]} at a random moment",
                 lambda p: _eval("conveyor", "policy.npz", "--minutes", "1", "--video", "cell.mp4", "--json"),
                 (0, code), "no video unless finished", named=("cell.mp4",), signal=(sig, 3.0, 20.0),
                 setup=lambda p: shutil.copy(POLICY, p.work / "policy.npz"),
                 check=lambda p, rc, err: _assert(rc == 0 or not (p.work / "cell.mp4").exists(), "a half video")))
        add(Case(f"eval.py belt --workers 2, {SIGNAL_NAMES[sig]} at a random moment",
                 lambda p: _eval("belt", "policy.npz", "--speeds", "0.1", "--episodes", "2", "--workers", "2",
                                 "--out", "sweep"),
                 (0, code), "no sweep files unless finished; no worker left", named=("sweep",), signal=(sig, 2.0, 15.0),
                 setup=lambda p: shutil.copy(POLICY, p.work / "policy.npz")))
        add(Case(f"eval.py reach, {SIGNAL_NAMES[sig]} at a random moment",
                 lambda p: _eval("reach", "policy.npz", "--episodes", "20", "--json"), (0, code), "nothing written",
                 signal=(sig, 1.0, 12.0), setup=lambda p: shutil.copy(POLICY, p.work / "policy.npz")))
    return cases


def _without_estimator(text: str) -> str:
    data = json.loads(text)
    del data["env"]["estimator"]
    return json.dumps(data)


def _assert(ok: bool, message: str) -> None:
    if not ok:
        raise AssertionError(message)


def _assert_only_filler(p: Probe) -> None:
    """No file but the filler (the empty output folder the command made may stay)."""
    left = sorted(str(x.relative_to(p.full)) for x in p.full.rglob("*") if x.name != "filler" and not x.is_dir())
    _assert(not left, f"left on the full disk: {left}")


# ---------------------------------------------------------------------------- running ----
def _group_alive(pgid: int) -> list[str]:
    return subprocess.run(["pgrep", "-g", str(pgid)], capture_output=True, text=True).stdout.split()


def _prepare(case: Case, probe: Probe) -> None:
    """An empty work folder (and an empty 1 MiB tmpfs), then the case's own setup."""
    for p in probe.work.iterdir():
        shutil.rmtree(p) if p.is_dir() and not p.is_symlink() else p.unlink()
    if probe.full is not None:
        if _is_mount(probe.full):  # emptied first: it may hold more than it is shrunk to
            for p in probe.full.iterdir():
                shutil.rmtree(p) if p.is_dir() and not p.is_symlink() else p.unlink()
        if not _mount_full(probe.full, 1024):
            raise OSError(f"could not mount the tmpfs at {probe.full} again")
    if case.setup is not None:
        case.setup(probe)


def run_case(case: Case, probe: Probe) -> dict:
    """One case; a signal case whose command ended before its moment came runs again, up to
    twice, with a moment inside the time it last took (else it would test nothing; a second
    run may be quicker, its programs compiled)."""
    result = _run_case_once(case, probe, case.signal[1:] if case.signal is not None else None)
    if case.signal is None:
        return result
    for _ in range(2):
        if result["signal_at_s"] is not None or not result["ok"]:
            return result
        lo = case.signal[1]
        result = _run_case_once(case, probe, (lo, max(lo, 0.8 * result["wall_s"])))
    if result["signal_at_s"] is None and result["ok"]:
        result["ok"] = False
        result["problems"].append("the command ended before its signal three times: the case tested nothing")
    return result


def _run_case_once(case: Case, probe: Probe, window: tuple[float, float] | None) -> dict:
    try:
        _prepare(case, probe)
    except (OSError, subprocess.SubprocessError) as e:
        return {"case": case.name, "exit": None, "signal_at_s": None, "kept": case.kept, "message": "",
                "ok": False, "problems": [f"the case could not be set up: {e}"], "wall_s": 0.0}
    named = tuple(probe.full if n == "full" else probe.work / n for n in case.named)
    outside_before = _snapshot(probe.outside, ())
    work_before = _snapshot(probe.work, named)
    start = time.monotonic()
    proc = subprocess.Popen([sys.executable, *case.command(probe)], cwd=probe.work, env=probe.env,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, start_new_session=True)
    sent = None
    if case.signal is not None:
        sig, (lo, hi) = case.signal[0], window
        try:
            proc.wait(timeout=probe.rng.uniform(lo, hi))
        except subprocess.TimeoutExpired:
            proc.send_signal(sig)
            sent = round(time.monotonic() - start, 1)
    out, err = proc.communicate(timeout=900)
    for _ in range(50):  # workers that watch their parent end within a poll of it
        if not _group_alive(proc.pid):
            break
        time.sleep(0.1)
    problems = []
    if proc.returncode not in case.expect:
        problems.append(f"exit {proc.returncode}, expected {case.expect}")
    if "Traceback" in err or "Exception ignored" in err:
        problems.append("a traceback on stderr")
    if proc.returncode == 2 and not any(line.startswith(("error:", "usage:")) or ": error:" in line
                                        for line in err.splitlines()):
        problems.append("exit 2 without an error line")
    if proc.returncode == 2 and len([x for x in err.splitlines() if "error:" in x]) != 1:
        problems.append("not one error line")
    if "--json" in case.command(probe):
        for line in out.splitlines():
            try:
                json.loads(line)
            except ValueError:
                problems.append(f"stdout not JSON: {line[:60]!r}")
                break
    elif proc.returncode != 0 and out.strip() and not case.results_on_failure:
        problems.append("stdout written by a refused command")
    if case.results_on_failure and proc.returncode != 0:
        try:
            json.loads(out.strip().splitlines()[-1])
        except (ValueError, IndexError):
            problems.append("the results were not printed")
    alive = _group_alive(proc.pid)
    if alive:
        problems.append(f"{len(alive)} process(es) of its group still running")
        for pid in alive:
            os.kill(int(pid), signal.SIGKILL)
    left = _leftovers(probe.work, *(() if probe.full is None else (probe.full,)))
    if left:
        problems.append(f"temporary files left: {left[:3]}")
    if _snapshot(probe.outside, ()) != outside_before:
        problems.append("a file outside the work folder changed")
    changed = sorted(set(_snapshot(probe.work, named).items()) ^ set(work_before.items()))
    if changed:
        problems.append(f"touched outside the named paths: {sorted({c[0] for c in changed})[:3]}")
    if case.check is not None and not problems:
        try:
            case.check(probe, proc.returncode, err)
        except (AssertionError, subprocess.SubprocessError, OSError) as e:
            problems.append(f"not kept: {e}")
    error = next((x.strip() for x in err.splitlines() if "error:" in x), "")
    if problems:  # the whole stderr of a failed case, to read
        probe.failed.mkdir(exist_ok=True)
        log = probe.failed / f"{len(list(probe.failed.iterdir())):02d}.stderr"
        log.write_text(f"{case.name}\n{' '.join(case.command(probe))}\n\n{err}")
        problems.append(f"stderr kept in {log}")
    return {"case": case.name, "exit": proc.returncode, "signal_at_s": sent, "kept": case.kept,
            "message": error[:160], "ok": not problems, "problems": problems,
            "wall_s": round(time.monotonic() - start, 1)}


def _train_reference(probe: Probe) -> None:
    done = subprocess.run([sys.executable, *_train("--preset", "smoke", "--total-env-steps", str(RUN_STEPS),
                                                   "--run-dir", str(probe.run), "--no-progress", "--json")],
                          cwd=probe.work, env=probe.env, capture_output=True, text=True, timeout=1800)
    if done.returncode != 0:
        raise SystemExit(f"error: the reference smoke run failed: {done.stderr.strip().splitlines()[-1:]}")


def table(results: list[dict]) -> str:
    lines = ["| case | exit | what was kept | message (first 100 characters) | ok |", "| --- | --- | --- | --- | --- |"]
    for r in results:
        exit_ = str(r["exit"]) + (f" (signal at {r['signal_at_s']} s)" if r["signal_at_s"] is not None else "")
        message = r["message"][:100].replace("|", "\\|")
        ok = "yes" if r["ok"] else "**no**: " + "; ".join(r["problems"]).replace("|", "\\|")
        lines.append(f"| {r['case'].replace('|', chr(92) + '|')} | {exit_} | {r['kept']} | {message} | {ok} |")
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--work", type=pathlib.Path, required=True, help="an empty (or absent) scratch folder")
    p.add_argument("--seed", type=int, default=0, help="the random moments of the signals")
    p.add_argument("--only", default=None, help="run the cases whose name holds this text")
    p.add_argument("--table", type=pathlib.Path, default=None, help="write the Markdown table here")
    args = p.parse_args(argv)
    if not str(args.work).strip():
        p.error("--work: an empty path")
    if args.work.exists() and any(args.work.iterdir()):
        p.error(f"--work: {args.work} is not empty")
    work, outside, full = args.work / "work", args.work / "outside", args.work / "full"
    for d in (work, outside):
        d.mkdir(parents=True, exist_ok=True)
    (outside / "sentinel.txt").write_text("must never change\n")
    has_full = _mount_full(full, 1024)
    env = dict(os.environ, JAX_COMPILATION_CACHE_DIR=str(args.work / "compile-cache"), PYTHONUNBUFFERED="1")
    probe = Probe(work, outside, full if has_full else None, args.work / "reference-run", env, random.Random(args.seed),
                  args.work / "failed")
    cases = [c for c in _cases() if args.only is None or args.only in c.name]
    results = []
    try:
        if any("--resume" in " ".join(c.command(probe)) or "linked" in c.name for c in cases):
            _train_reference(probe)
        for case in cases:
            if case.needs_full and probe.full is None:
                results.append({"case": case.name, "ok": None, "skipped": "no tmpfs (needs root)"})
                continue
            results.append(run_case(case, probe))
            r = results[-1]
            print(f"{'ok  ' if r['ok'] else 'FAIL'} exit {str(r['exit']):>4} {r['wall_s']:6.1f} s  {case.name}"
                  + ("" if r["ok"] else f"  {r['problems']}"), file=sys.stderr, flush=True)
    finally:
        if has_full:
            subprocess.run(["umount", str(full)], capture_output=True)
    ran = [r for r in results if r.get("ok") is not None]
    if args.table is not None:
        args.table.write_text(table(ran))
    print(json.dumps({"cases": len(ran), "passed": sum(bool(r["ok"]) for r in ran),
                      "skipped": len(results) - len(ran), "failed": [r["case"] for r in ran if not r["ok"]],
                      "results": results}))
    return 0 if all(r["ok"] for r in ran) else 1


if __name__ == "__main__":
    sys.exit(main())
