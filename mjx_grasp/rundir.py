"""A training run on disk: the run directory's file names and how each file is read and written.

    config.json                       the TrainConfig (strict JSON, see config.from_dict)
    metrics.csv                       one row per iteration (training.metric_fields)
    tb/                               TensorBoard events
    checkpoints/checkpoint.msgpack    the whole training state, replaced atomically
    best_policy.npz                   the actors at the best evaluation (mjx_grasp.policy format)
    learning_curve.png                evaluation success and per-arm return
    .lock                             held by the one trainer writing the run

Nothing here runs code from a file: the checkpoint is msgpack (flax.serialization) holding
only named arrays and plain data, the policy is a numpy ``.npz`` read without pickle, and both
carry a SHA-256 of their contents. A state is restored by name, so a field that differs from
what this version expects is refused with its name. Every file goes through
``files.atomic_write``. JAX is imported only where a checkpoint is restored.
"""

from __future__ import annotations

import contextlib
import csv
import hashlib
import io
import json
import os
import pathlib
import shutil
import socket
import sys
import tempfile
from collections.abc import Iterator
from typing import Any

import numpy as np

from mjx_grasp.config import ConfigError, TrainConfig, from_dict, migrate, parse_json, to_json
from mjx_grasp.files import atomic_path, atomic_write, named, read_json

CHECKPOINT_FORMAT = "mjx-grasp-checkpoint"
CHECKPOINT_VERSION = 1
PICKLE_REFUSED = ("is a pickle written by an older mjx-grasp; it is not loaded, since a pickle can run code. "
                  "{what}")


class RunDirError(ValueError):
    """A run directory or one of its files is missing, damaged or in use; one-line message."""


class RunDir:
    """The paths of one run directory."""

    CONFIG = "config.json"
    METRICS = "metrics.csv"
    TENSORBOARD = "tb"
    CHECKPOINT = "checkpoints/checkpoint.msgpack"
    BEST_POLICY = "best_policy.npz"
    LEARNING_CURVE = "learning_curve.png"
    RESULT = "result.json"  # a finished experiment run's test (mjx_grasp.experiments)
    LOCK = ".lock"
    OLD_CHECKPOINT = "checkpoints/checkpoint.pkl"  # written by versions before the msgpack format
    OLD_POLICY = "best_policy.pkl"

    def __init__(self, path: str | pathlib.Path) -> None:
        self.path = pathlib.Path(path)
        self.config = self.path / self.CONFIG
        self.metrics = self.path / self.METRICS
        self.tensorboard = self.path / self.TENSORBOARD
        self.checkpoint = self.path / self.CHECKPOINT
        self.best_policy = self.path / self.BEST_POLICY
        self.learning_curve = self.path / self.LEARNING_CURVE
        self.result = self.path / self.RESULT
        self.lock = self.path / self.LOCK

    RUN_FILES = (CONFIG, METRICS, TENSORBOARD, "checkpoints", BEST_POLICY, LEARNING_CURVE, RESULT, OLD_POLICY)

    def run_files(self) -> list[pathlib.Path]:
        """What a training run leaves here (what starting over replaces); links count as there."""
        return [self.path / n for n in self.RUN_FILES if os.path.lexists(self.path / n)]

    def written_paths(self) -> list[pathlib.Path]:
        """Every path a trainer writes in the run (files, and the folders it writes into)."""
        return [self.path / n for n in (*self.RUN_FILES, self.CHECKPOINT, self.LOCK)]


# --------------------------------------------------------------------------- the folder ----
# the folders check_writable made, one list per open ``removed_if_failed`` (innermost last)
_made_folders: list[list[pathlib.Path]] = []


def _remove_empty(folders: list[pathlib.Path]) -> None:
    """Remove those of ``folders`` (outermost first) that are empty, the deepest first."""
    for path in reversed(folders):
        with contextlib.suppress(OSError):
            path.rmdir()  # only an empty folder goes


@contextlib.contextmanager
def removed_if_failed() -> Iterator[None]:
    """Folders that ``check_writable`` creates inside this block are removed again if the block
    fails and they are still empty: a refused or failed command leaves no trace of itself."""
    made: list[pathlib.Path] = []
    _made_folders.append(made)
    try:
        yield
    except BaseException:
        _remove_empty(made)
        raise
    finally:
        _made_folders.remove(made)


def check_writable(folder: pathlib.Path, what: str) -> None:
    """``folder`` exists (created if needed) and takes a new file; a RunDirError otherwise. The
    folders it creates are removed again if that fails, or if a ``removed_if_failed`` block
    around it fails while they are empty."""
    missing = [p for p in (folder, *folder.parents) if not p.exists()][::-1]  # the outermost first
    try:
        folder.mkdir(parents=True, exist_ok=True)
        tempfile.TemporaryFile(dir=folder).close()  # a new file can be created there
    except OSError as e:
        _remove_empty([p for p in missing if p.is_dir()])
        raise RunDirError(f"{what} {folder} is not writable ({e.strerror or e})") from None
    if _made_folders:
        _made_folders[-1].extend(missing)


def check_inside(run: RunDir) -> None:
    """No path the trainer writes is a symbolic link: a run directory from someone else must not
    make the trainer write (or delete) anywhere but inside it."""
    for p in run.written_paths():
        if p.is_symlink():
            raise RunDirError(f"{p} is a symbolic link: a run directory's files must lie inside it (remove the link)")


def is_our_run(run: RunDir) -> bool:
    """Whether ``run`` holds a training run of mjx-grasp: a config.json that reads as a TrainConfig."""
    try:
        read_config(run)
    except (RunDirError, ConfigError):
        return False
    return True


def check_new_run(run: RunDir, overwrite: bool) -> list[pathlib.Path]:
    """Whether a new run may start in ``run``: refused if it holds a run, unless ``overwrite``;
    refused with ``overwrite`` too if what it holds is not a run of ours (``is_our_run``).
    Returns the old run's files that starting over removes."""
    check_inside(run)
    old = run.run_files()
    if old and not overwrite:
        names = ", ".join(p.name for p in old)
        raise RunDirError(f"{run.path} already holds a run ({names}): continue it with --resume {run.path}, "
                          f"or start over with --overwrite (which deletes them)")
    if old and not is_our_run(run):
        names = ", ".join(p.name for p in old)
        raise RunDirError(f"{run.path} holds {names} but no mjx-grasp run (no readable {run.CONFIG} of ours): "
                          "--overwrite deletes only a run; move those files away yourself")
    return old


def prepare_new_run(run: RunDir, overwrite: bool) -> list[pathlib.Path]:
    """Make ``run`` ready for a new run (``check_new_run``): the old run is first moved aside in
    one folder, then deleted, so an error leaves it whole. Returns what was removed."""
    old = check_new_run(run, overwrite)
    if not old:
        return old
    aside = pathlib.Path(tempfile.mkdtemp(prefix=".overwritten-", dir=run.path))
    moved: list[pathlib.Path] = []
    try:
        for p in old:
            os.rename(p, aside / p.name)
            moved.append(p)
    except OSError as e:
        for p in reversed(moved):  # put back what was moved: the old run stays whole
            os.rename(aside / p.name, p)
        aside.rmdir()
        raise RunDirError(f"--overwrite could not move {run.path}'s run aside ({e.strerror or e}); "
                          "it is left as it was") from None
    shutil.rmtree(aside)
    return old


def remove_leftovers(run: RunDir) -> list[pathlib.Path]:
    """Remove the temporary files of atomic writes that a killed trainer left in ``run`` (a
    checkpoint is MBs); only the lock's holder calls this, so no writer of them is alive."""
    gone = []
    for folder in (run.path, run.checkpoint.parent):
        if folder.is_dir() and not folder.is_symlink():
            for p in folder.glob(".*.tmp-*"):
                if p.is_file() and not p.is_symlink():
                    p.unlink()
                    gone.append(p)
    return gone


def lost_checkpoint(run: RunDir, cfg: TrainConfig) -> str | None:
    """Why resuming ``run`` without a checkpoint would lose work, or None: its metrics show that
    it got past the first checkpoint (or finished), so one was written and is gone."""
    if has_checkpoint(run) or not run.metrics.is_file():
        return None
    last = max((int(r[0]) for r in _metric_rows(run) if r and r[0].isdigit()), default=0)
    if last < min(cfg.checkpoint_every_iters, cfg.iterations):
        return None  # stopped before its first checkpoint: starting again loses nothing that was kept
    return (f"{run.path} has no checkpoint ({run.checkpoint} is gone) but logged {last} iterations: --resume would "
            f"start it again from zero; to do that, start over with  python train.py --run-dir {run.path} --overwrite")


@contextlib.contextmanager
def run_lock(run: RunDir) -> Iterator[None]:
    """Held while one trainer writes ``run``: a second one is refused. The operating system
    releases the lock when the holder exits in any way, so a lock left by a killed trainer is
    stale and taken over."""
    import fcntl

    check_inside(run)
    run.path.mkdir(parents=True, exist_ok=True)
    try:  # never through a link: the lock's text would land in whatever file it points to
        fd = os.open(run.lock, os.O_RDWR | os.O_CREAT | os.O_NOFOLLOW, 0o644)
    except OSError as e:
        raise RunDirError(f"cannot open the run's lock {run.lock} ({e.strerror or e})") from None
    try:
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            holder = os.pread(fd, 200, 0).decode(errors="replace").strip() or "another process"
            raise RunDirError(f"{run.path} is in use by another trainer ({holder}); wait for it or stop it") from None
        try:
            os.ftruncate(fd, 0)
            os.pwrite(fd, f"pid {os.getpid()} on {socket.gethostname()}".encode(), 0)
        except OSError as e:
            raise named(e, run.lock) from None
        remove_leftovers(run)
        yield
    finally:
        os.close(fd)  # closing releases the lock


# ------------------------------------------------------------------------------ config ----
def write_config(run: RunDir, cfg: TrainConfig) -> None:
    atomic_write(run.config, to_json(cfg))


_said: set[str] = set()


def _say(note: str | None) -> None:
    """A note for the person at the terminal (stderr), that the command goes on after; once per
    process, however often the file is read."""
    if note and note not in _said:
        _said.add(note)
        print(f"note: {note}", file=sys.stderr, flush=True)


def _recorded_config(run: RunDir) -> Any:
    """The training_config that the run's best policy file records (checked), or None: what a
    field removed from config.json is taken from."""
    from mjx_grasp.policy import PolicyFileError, load_policy

    if not run.best_policy.is_file():
        return None
    try:
        return load_policy(run.best_policy).meta.get("training_config")
    except PolicyFileError:
        return None


def read_config(run: RunDir) -> TrainConfig:
    """The run's config, checked like one built in code (every field, its type and range);
    a run of an earlier version reads with the fields added since at their old behaviour."""
    if not run.config.is_file():
        raise RunDirError(f"{run.config} not found")
    try:
        text = run.config.read_text()
    except (OSError, UnicodeDecodeError) as e:
        raise RunDirError(f"{run.config} is unreadable ({e})") from None
    # fields added since the run began get the value that reproduces how it was trained
    try:
        migration = migrate(parse_json(text, str(run.config)), record=_recorded_config(run))
    except ConfigError as e:
        raise ConfigError(f"{run.config}: {e}") from None
    cfg = from_dict(TrainConfig, migration.data, where=str(run.config))
    _say(migration.note(str(run.config)))
    try:
        cfg.validate()
    except ConfigError as e:
        raise ConfigError(f"{run.config}: {e}") from None
    return cfg


# -------------------------------------------------------------------------- checkpoint ----
def state_dict(tree: Any) -> dict[str, np.ndarray]:
    """Every leaf of a pytree by its path (``.agent.actor['params']['Dense_0']['kernel']``)."""
    import jax

    leaves = jax.tree_util.tree_flatten_with_path(tree)[0]
    return {jax.tree_util.keystr(path): np.asarray(leaf) for path, leaf in leaves}


def _digest(extra: str, arrays: dict[str, np.ndarray]) -> str:
    h = hashlib.sha256(extra.encode())
    for name in sorted(arrays):
        a = np.ascontiguousarray(arrays[name])
        h.update(f"{name}|{a.dtype.str}|{a.shape}".encode())
        h.update(a.tobytes())
    return h.hexdigest()


def save_checkpoint(run: RunDir, host_state: Any, extra: dict) -> None:
    """The whole training state (host arrays, ``distributed.to_host``) and ``extra`` (plain
    JSON data), atomically."""
    from flax import serialization

    arrays = state_dict(host_state)
    extra_json = json.dumps(extra)
    blob = {"format": CHECKPOINT_FORMAT, "version": CHECKPOINT_VERSION, "extra": extra_json, "state": arrays,
            "sha256": _digest(extra_json, arrays)}
    atomic_write(run.checkpoint, serialization.msgpack_serialize(blob))


def has_checkpoint(run: RunDir) -> bool:
    """A checkpoint is there (an older version's pickle counts: resuming it is refused)."""
    return run.checkpoint.is_file() or (run.path / RunDir.OLD_CHECKPOINT).is_file()


def read_checkpoint(run: RunDir) -> tuple[dict[str, np.ndarray], dict]:
    """The named arrays and extras of ``run``'s checkpoint, its format, version and checksum
    checked (before anything is built from it)."""
    from flax import serialization

    path = run.checkpoint
    if not path.is_file():
        if (run.path / RunDir.OLD_CHECKPOINT).is_file():
            raise RunDirError(f"{run.path / RunDir.OLD_CHECKPOINT} " + PICKLE_REFUSED.format(
                what="Finish the run with the version that wrote it, or start over with --overwrite."))
        raise RunDirError(f"no checkpoint to resume in {run.path}")
    try:
        blob = serialization.msgpack_restore(path.read_bytes())
        fmt, version, extra, arrays, digest = (blob["format"], blob["version"], blob["extra"], blob["state"],
                                               blob["sha256"])
    except Exception as e:  # noqa: BLE001 - every unreadable file is the same problem to the user
        raise RunDirError(f"checkpoint {path} is unreadable (truncated or not a checkpoint: {e})") from None
    if fmt != CHECKPOINT_FORMAT:
        raise RunDirError(f"{path} is not an mjx-grasp checkpoint (format {fmt!r})")
    if not isinstance(version, int) or version > CHECKPOINT_VERSION:
        raise RunDirError(f"{path} has checkpoint version {version}; this mjx-grasp reads up to "
                          f"{CHECKPOINT_VERSION}: upgrade mjx-grasp")
    if not isinstance(arrays, dict) or not all(isinstance(v, np.ndarray) for v in arrays.values()):
        raise RunDirError(f"{path}: its state is not a table of named arrays")
    if not isinstance(extra, str) or _digest(extra, arrays) != digest:
        raise RunDirError(f"{path}: checksum mismatch (the file was altered or damaged)")
    try:
        meta = read_json(extra)
    except ValueError as e:
        raise RunDirError(f"{path}: its record of the run is not valid JSON ({e})") from None
    if not _valid_extra(meta):
        raise RunDirError(f"{path}: its record of the run (the best evaluation) is not one this mjx-grasp writes")
    return arrays, meta


def _valid_extra(meta: Any) -> bool:
    """A checkpoint's record as ``training`` writes it: ``{"best": {"score": x, "eval": None or
    {name: number}, "env_steps": n (once there is an evaluation)}}``."""
    number = lambda v: isinstance(v, (int, float)) and not isinstance(v, bool)
    best = meta.get("best") if isinstance(meta, dict) else None
    if not isinstance(best, dict) or not number(best.get("score")):
        return False
    ev = best.get("eval")
    if ev is None:
        return True
    return (isinstance(ev, dict) and all(isinstance(k, str) and number(v) for k, v in ev.items())
            and number(best.get("env_steps")))


# Fields of the environments' state added since checkpoint version 1 was written (the moving
# belt, the camera filter): a checkpoint without them is from a stopped belt and raw sensors,
# where zeros (no target missed or entered, the belt at rest, no belt speeds to draw, no
# camera error averaged) are their values.
ADDED_STATE_FIELDS = frozenset({".env.failed", ".env.entered", ".env.belt", ".env.belt_cap", ".env.camera_mean"})


def restore(arrays: dict[str, np.ndarray], template: Any, path: pathlib.Path) -> Any:
    """``arrays`` (by name) in the structure of ``template``; every field of the template must
    be there with its shape and dtype, and nothing else (``ADDED_STATE_FIELDS`` missing from an
    older checkpoint are zeros)."""
    import jax

    leaves, treedef = jax.tree_util.tree_flatten_with_path(template)
    # names, shapes and dtypes only: the template's arrays may live on other hosts
    want = {jax.tree_util.keystr(p): (tuple(x.shape), np.dtype(x.dtype)) for p, x in leaves}
    arrays = dict(arrays)
    for name, (shape, dtype) in want.items():
        if name in ADDED_STATE_FIELDS and name not in arrays:
            arrays[name] = np.zeros(shape, dtype)
    for name, (shape, dtype) in want.items():
        if name not in arrays:
            raise RunDirError(f"{path} does not match this configuration: field {name} is missing")
        got = arrays[name]
        if got.shape != shape or got.dtype != dtype:
            raise RunDirError(f"{path} does not match this configuration: field {name} is "
                              f"{got.dtype}{list(got.shape)}, expected {dtype}{list(shape)}")
    unknown = sorted(set(arrays) - set(want))
    if unknown:
        raise RunDirError(f"{path} does not match this configuration: unknown field {unknown[0]}")
    return jax.tree_util.tree_unflatten(treedef, [arrays[jax.tree_util.keystr(p)] for p, _ in leaves])


def load_checkpoint(run: RunDir, template: Any) -> tuple[Any, dict]:
    """The state saved in ``run`` as host arrays in the structure of ``template``, and its extras."""
    arrays, extra = read_checkpoint(run)
    return restore(arrays, template, run.checkpoint), extra


# ----------------------------------------------------------------------------- metrics ----
def start_metrics(run: RunDir, fields: list[str]) -> None:
    text = io.StringIO()
    csv.writer(text).writerow(fields)
    atomic_write(run.metrics, text.getvalue())


def append_metrics(run: RunDir, fields: list[str], row: dict) -> None:
    try:
        with open(run.metrics, "a", newline="") as f:
            csv.writer(f).writerow([row.get(k, "") for k in fields])
    except OSError as e:
        raise named(e, run.metrics) from None


def _row_ok(row: list[str], width: int) -> bool:
    """A complete row: every column, and numbers where numbers belong."""
    if len(row) != width:
        return False
    try:
        int(row[0])
        [float(x) for x in row[1:] if x != ""]
    except ValueError:
        return False
    return True


def _metric_rows(run: RunDir) -> list[list[str]]:
    """metrics.csv's rows as text, however damaged; a field past the csv module's limit (the
    file is not one we wrote) is a RunDirError."""
    try:
        with open(run.metrics, newline="", errors="replace") as f:
            return list(csv.reader(f))
    except csv.Error as e:
        raise RunDirError(f"{run.metrics} is damaged ({e}): move it aside to resume (a new one is then started)") from None


def repair_metrics(run: RunDir, fields: list[str], last_iteration: int) -> str | None:
    """metrics.csv made to end at ``last_iteration`` (the checkpoint being resumed: later rows
    are redone). A row cut by a kill is dropped; a missing file is started again. Returns a
    one-line note of what was repaired, or None; a file of other columns is refused."""
    if not run.metrics.is_file():
        start_metrics(run, fields)
        return (f"{run.metrics} was missing: started a new one" +
                (f" (iterations 1-{last_iteration} are not in it)" if last_iteration else ""))
    rows = _metric_rows(run)
    if not rows or rows[0] != fields:
        raise RunDirError(f"{run.metrics} does not hold this version's columns: move it aside to resume "
                          "(a new one is then started)")
    good = [r for r in rows[1:] if _row_ok(r, len(fields))]
    keep = [r for r in good if int(r[0]) <= last_iteration]
    damaged = len(rows) - 1 - len(good)
    with atomic_path(run.metrics) as tmp, open(tmp, "w", newline="") as f:
        csv.writer(f).writerows([fields, *keep])
    kept = {int(r[0]) for r in keep}
    missing = [i for i in range(1, last_iteration + 1) if i not in kept]
    notes = [f"dropped {damaged} incomplete row(s)"] if damaged else []
    if missing:
        notes.append(f"{len(missing)} of the checkpoint's {last_iteration} iterations are not in it "
                     f"(first missing: {missing[0]}, last: {missing[-1]})")
    return f"{run.metrics}: {'; '.join(notes)}" if notes else None


def read_metrics(run: RunDir | pathlib.Path | str) -> list[dict[str, str]]:
    run = run if isinstance(run, RunDir) else RunDir(run)
    with open(run.metrics, newline="") as f:
        return list(csv.DictReader(f))


# ------------------------------------------------------------------------------ policy ----
def resolve_policy(source: str | pathlib.Path) -> pathlib.Path:
    """The policy file of ``source``: an exported ``.npz``, or a run directory's best policy."""
    path = pathlib.Path(source)
    if path.is_dir():
        run = RunDir(path)
        if not run.best_policy.is_file() and (path / RunDir.OLD_POLICY).is_file():
            path = path / RunDir.OLD_POLICY
        else:
            path = run.best_policy
    if path.suffix == ".pkl" and path.is_file():
        raise RunDirError(f"{path} " + PICKLE_REFUSED.format(
            what="Export it with the version that wrote it (python eval.py export RUN --out policy.npz) "
                 "and use the .npz."))
    if not path.is_file():
        raise RunDirError(f"no trained policy at {path}")
    return path


def load_trained(source: str | pathlib.Path) -> tuple[Any, TrainConfig]:
    """The policy of ``source`` (checked: format, shapes, checksum) and the config that trained it."""
    from mjx_grasp.policy import PolicyFileError, load_policy

    path = resolve_policy(source)
    try:
        policy = load_policy(path)
    except PolicyFileError as e:
        raise RunDirError(str(e)) from None
    cfg = policy.meta.get("training_config")
    if cfg is None:
        raise RunDirError(f"{path} holds no training config: it was not written by train.py")
    where = f"{path}: training_config"
    try:
        migration = migrate(cfg)
    except ConfigError as e:
        raise ConfigError(f"{where}: {e}") from None
    trained = from_dict(TrainConfig, migration.data, where=where)
    _say(migration.note(str(path)))
    return policy, trained
