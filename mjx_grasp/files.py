"""Atomic file writes: the one writer every file of the project goes through.

A file is first written to a temporary name beside its target, flushed to disk, renamed over
the target, and the folder is synced, so a reader (or a run that was killed mid-write) sees
the old file or the new one, never half of one.
"""

from __future__ import annotations

import contextlib
import json
import math
import os
import pathlib
from collections.abc import Iterator


def _fsync_path(path: pathlib.Path, directory: bool = False) -> None:
    fd = os.open(path, os.O_RDONLY | (os.O_DIRECTORY if directory else 0))
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


@contextlib.contextmanager
def atomic_path(path: str | pathlib.Path) -> Iterator[pathlib.Path]:
    """A temporary path to write ``path`` through; it replaces ``path`` when the block ends
    without an error and is removed otherwise. It keeps the target's suffix, for writers
    that choose a format by it (matplotlib, imageio, numpy)."""
    path = pathlib.Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.stem}.tmp-{os.getpid()}{path.suffix}")
    try:
        yield tmp
        _fsync_path(tmp)
        os.replace(tmp, path)
        _fsync_path(path.parent, directory=True)
    except OSError as e:
        raise named(e, path) from None
    finally:
        tmp.unlink(missing_ok=True)


def named(error: OSError, path: str | pathlib.Path) -> OSError:
    """``error`` with the file it concerns: a failed write (a full disk) names none, and the
    message must say which file could not be written."""
    if error.filename and ".tmp-" not in os.path.basename(str(error.filename)):
        return error
    return type(error)(error.errno, error.strerror or str(error), str(path))


def atomic_write(path: str | pathlib.Path, payload: bytes | str) -> pathlib.Path:
    """Write ``payload`` (text is UTF-8) to ``path`` atomically; returns the path."""
    data = payload.encode() if isinstance(payload, str) else payload
    with atomic_path(path) as tmp:
        tmp.write_bytes(data)
    return pathlib.Path(path)


JSON_MAX_CHARS = 4_000_000  # a config or a policy's description is a few KB
JSON_MAX_DIGITS = 40  # the longest number a config or description holds is a float's 17 digits


def _json_number(text: str, kind: type) -> int | float:
    if len(text) > JSON_MAX_DIGITS:
        raise ValueError(f"a number of {len(text)} characters")
    value = kind(text)
    if kind is float and not math.isfinite(value):
        raise ValueError(f"a number out of range ({text})")
    return value


def _json_constant(name: str) -> float:
    raise ValueError(f"{name} is not a number JSON allows")


def read_json(text: str) -> object:
    """Strict JSON from a file of someone else's: no NaN or Infinity, no number of more than
    ``JSON_MAX_DIGITS`` characters, bounded size and nesting. A ``ValueError`` (``json``'s
    own decode errors included) says what is wrong."""
    if len(text) > JSON_MAX_CHARS:
        raise ValueError(f"{len(text)} characters, more than the {JSON_MAX_CHARS} allowed")
    try:
        return json.loads(text, parse_int=lambda t: _json_number(t, int), parse_float=lambda t: _json_number(t, float),
                          parse_constant=_json_constant)
    except RecursionError:
        raise ValueError("nested too deeply") from None


def fresh_processes():
    """The multiprocessing context for worker pools: "spawn", so a worker starts a fresh
    interpreter instead of a fork of one that may hold JAX's threads or an OpenGL context
    (the conveyor sweep's parent checks rendering first; forked workers then hung, never
    running a step)."""
    import multiprocessing

    return multiprocessing.get_context("spawn")


def _exit_with_parent(parent: int) -> None:
    """A worker's watch: once its parent is gone (killed, even with SIGKILL), it exits too,
    instead of finishing its task (minutes of a sweep, hundreds of MB) for no one."""
    import threading
    import time

    def watch() -> None:
        while os.getppid() == parent:
            time.sleep(0.2)
        os._exit(1)

    threading.Thread(target=watch, daemon=True, name="exit-with-parent").start()


@contextlib.contextmanager
def worker_pool(workers: int) -> Iterator[object]:
    """A process pool of fresh (spawned) workers that end with their parent: on an interrupt or
    an error the workers are stopped at once, and a worker whose parent died exits by itself."""
    import concurrent.futures

    pool = concurrent.futures.ProcessPoolExecutor(max_workers=workers, mp_context=fresh_processes(),
                                                  initializer=_exit_with_parent, initargs=(os.getpid(),))
    try:
        yield pool
    except BaseException:
        for process in list((getattr(pool, "_processes", None) or {}).values()):
            process.terminate()
        pool.shutdown(wait=False, cancel_futures=True)
        raise
    pool.shutdown(wait=True)

