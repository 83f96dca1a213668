"""Traced programs kept on disk, so that a warm start neither traces nor lowers them again.

JAX's persistent compilation cache spares a warm start XLA's compile, but every process still
traces the Python function and lowers it to MLIR: for the reach evaluation that is most of a
warm ``eval.py reach`` (tracing MJX's kinematics and collision alone takes seconds). A function
whose arguments and results are arrays in dicts, lists and tuples is exported once
(``jax.export``: the lowered program with its shapes) and read back by later processes, whose
call then goes straight to the compile cache (``cached``). A function of other pytrees is kept
as a function of their leaves (``path_for``, ``load``, ``save``): the training iteration's two
programs are, their state rebuilt around the leaves by the caller (``Trainer``).

The file's name is a digest of everything the trace depends on: this package's source and its
models (every file), the versions of Python, jax, jaxlib, mujoco, mujoco-mjx and flax, the
backend, the caller's description of what the function closes over, and the arguments' tree,
shapes and dtypes; anything else gets another file. The programs live beside JAX's compile
cache (``<its folder>/exported``) and only when that cache is on. A file that cannot be read
is exported again.
"""

from __future__ import annotations

import contextlib
import functools
import hashlib
import pathlib
import re
import sys
from collections.abc import Callable
from typing import Any

import jax

from mjx_grasp import compiling
from mjx_grasp.files import atomic_write

PACKAGE = pathlib.Path(__file__).resolve().parent
MODELS = PACKAGE.parent / "models"


@functools.cache
def _source_digest() -> str:
    """A digest of this package's files and its models (read once per process)."""
    from importlib import metadata

    h = hashlib.sha256()
    for root in (PACKAGE, MODELS):
        if not root.is_dir():
            continue
        for path in sorted(p for p in root.rglob("*") if p.is_file() and "__pycache__" not in p.parts):
            h.update(str(path.relative_to(root.parent)).encode())
            h.update(hashlib.sha256(path.read_bytes()).digest())
    for dist in ("jax", "jaxlib", "mujoco", "mujoco-mjx", "flax"):
        try:
            h.update(f"{dist}={metadata.version(dist)};".encode())
        except metadata.PackageNotFoundError:
            h.update(f"{dist}=none;".encode())
    h.update(sys.version.encode())
    return h.hexdigest()


def folder() -> pathlib.Path | None:
    """Where exported programs are kept: beside JAX's persistent compile cache, if it is on."""
    cache = jax.config.jax_compilation_cache_dir
    return pathlib.Path(cache) / "exported" if cache else None


def _key(what: str, leaves: list[Any], tree: Any) -> str:
    shapes = ";".join(f"{tuple(x.shape)}:{x.dtype}" for x in leaves)
    # a static field's object may print its address (MJX's contact arrays do): the same tree
    # in every process without it; what such objects hold follows from the models and code
    tree_text = re.sub(r" at 0x[0-9a-fA-F]+", "", str(tree))
    text = f"{_source_digest()}|{jax.default_backend()}|{what}|{tree_text}|{shapes}"
    return hashlib.sha256(text.encode()).hexdigest()[:32]


def path_for(what: str, leaves: list[Any], tree: Any) -> pathlib.Path | None:
    """The file of the program ``what`` for arguments of this tree and these leaves' shapes
    (None without a compile cache)."""
    where = folder()
    return None if where is None else where / f"{_key(what, leaves, tree)}.bin"


def load(path: pathlib.Path) -> jax.export.Exported | None:
    """The program a process before this one exported to ``path``, or None (none, or damaged)."""
    if not path.is_file():
        return None
    try:
        return jax.export.deserialize(bytearray(path.read_bytes()))
    except Exception:  # noqa: BLE001 - a damaged or foreign file: export again
        return None


def save(path: pathlib.Path, flat: Callable[..., Any], leaves: list[Any]) -> jax.export.Exported | None:
    """``flat`` (a function of these leaves) exported and written to ``path`` for later
    processes; None when its results are not plain containers of arrays."""
    try:
        program = jax.export.export(jax.jit(flat))(*[jax.ShapeDtypeStruct(x.shape, x.dtype) for x in leaves])
        payload = program.serialize()
    except (TypeError, ValueError, ImportError):  # results it cannot describe, or no serializer
        return None
    with contextlib.suppress(OSError):  # a full or read-only cache only costs the next start its trace
        atomic_write(path, bytes(payload))
    return program


def cached(fn: Callable[..., Any], what: str, *args: Any) -> Callable[..., Any]:
    """A callable equal to ``compiling.jit(fn)`` for arguments shaped like ``args``, read from disk
    when a process before this one exported it (else exported now, for the next). ``what``
    must name everything ``fn`` closes over (its configs, as their repr). Without a compile
    cache, or for a function whose results are not plain containers of arrays, it is
    ``compiling.jit(fn)`` itself."""
    jitted = compiling.jit(fn)
    leaves, tree = jax.tree_util.tree_flatten(args)
    path = path_for(what, leaves, tree)
    if path is None:
        return jitted

    def flat(*xs: Any) -> Any:
        return fn(*jax.tree_util.tree_unflatten(tree, xs))

    program = load(path) or save(path, flat, leaves)
    if program is None:
        return jitted
    call = compiling.jit(program.call)

    def run(*xs: Any) -> Any:
        got, got_tree = jax.tree_util.tree_flatten(xs)
        if got_tree != tree or any(a.shape != b.shape or a.dtype != b.dtype for a, b in zip(got, leaves, strict=True)):
            return jitted(*xs)
        return call(*got)

    return run
