"""What train.py and eval.py share: argument types with range checks, output checks made
before any work, and clean stdout (standard JSON only).

A bad value is refused by argparse with one line and exit 2, before anything is built; an
output that cannot be written is refused before anything is computed.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import pathlib
import sys
from typing import Any

SEED_MAX = 2**31 - 1  # seeds feed jax.random.PRNGKey and numpy's generators alike
EPISODES_MAX = 1_000_000  # evaluation episodes per call (they run in fixed-size batches)
ENV_STEPS_MAX = 2**31 - 2**20  # the env-step counter is int32, with room for the last iteration


class CliError(Exception):
    """A one-line reason why a command cannot run; the command exits with 2."""


def bounded_int(low: int, high: int, what: str = "value") -> Any:
    def parse(text: str) -> int:
        try:
            value = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{what} must be an integer, got {text!r}") from None
        if not low <= value <= high:
            raise argparse.ArgumentTypeError(f"{what} must be in [{low}, {high}], got {value}")
        return value
    return parse


def finite_float(low: float = 0.0, high: float = math.inf, what: str = "value") -> Any:
    def parse(text: str) -> float:
        try:
            value = float(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{what} must be a number, got {text!r}") from None
        if not math.isfinite(value) or not low <= value <= high:
            raise argparse.ArgumentTypeError(f"{what} must be a finite number in [{low}, {high}], got {text}")
        return value
    return parse


seed = bounded_int(0, SEED_MAX, "the seed")
episodes = bounded_int(1, EPISODES_MAX, "the episode count")
noise = finite_float(0.0, 1.0, "the noise sigma")
belt_speed = finite_float(0.0, 5.0, "the belt speed (m/s)")
moving_belt_speed = finite_float(0.01, 5.0, "the belt speed (m/s)")
rate = finite_float(0.01, 600.0, "the arrival rate (objects a minute)")
minutes = finite_float(0.01, 24 * 60.0, "the simulated minutes")


def folder(text: str) -> pathlib.Path:
    """A folder argument: an empty one (which would mean the current directory) is refused."""
    if not text.strip():
        raise argparse.ArgumentTypeError("an empty path; name the folder")
    return pathlib.Path(text)


def file_path(text: str) -> pathlib.Path:
    """A file argument (a policy, an output file): an empty one is refused, not taken for '.'."""
    if not text.strip():
        raise argparse.ArgumentTypeError("an empty path; name the file")
    return pathlib.Path(text)


def busy_pair(text: str) -> tuple[float, float]:
    """``BLOCK/ROD``: seconds a block's and a rod's pick hold their arms, each finite and > 0."""
    parts = text.split("/")
    if len(parts) != 2:
        raise argparse.ArgumentTypeError(f"a busy pair is BLOCK/ROD seconds, got {text!r}")
    block, rod = (finite_float(0.1, 600.0, "a busy time (s)")(p) for p in parts)
    return block, rod


def add_cell_options(p: argparse.ArgumentParser) -> None:
    """The conveyor cell's placement and reach hold flags, with ``CellConfig``'s defaults
    (``eval.py conveyor`` and ``conveyor-sweep``, ``bench/cell_capacity.py``)."""
    from mjx_grasp.config import PLACEMENTS, CellConfig

    default = CellConfig()
    p.add_argument("--placement", choices=PLACEMENTS, default=default.placement,
                   help="where objects go: chute (default), a chute beside the belt for each arm's blocks and a trough "
                        "in front of the platform for slender objects; table, the placement area behind the arms "
                        "(the paper's)")
    p.add_argument("--reach-hold", type=bounded_int(1, 1000, "--reach-hold"), default=default.reach_hold_steps,
                   metavar="STEPS", help=f"steps the reach holds its point before the approach (default "
                                         f"{default.reach_hold_steps}; the policy's own: 50)")


def check_sees_belt(source: pathlib.Path, cfg: Any, what: str) -> None:
    """A moving belt needs a policy that observes it (the conveyor preset's)."""
    if not cfg.env.observe_belt:
        raise CliError(f"{source} was trained on a stopped belt (it cannot see the belt's speed); "
                       f"{what} needs a policy of the conveyor preset")


def plain(obj: Any) -> Any:
    """``obj`` with NaN and infinities as null, numpy scalars as Python numbers: standard JSON."""
    if isinstance(obj, dict):
        return {str(k): plain(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [plain(v) for v in obj]
    if hasattr(obj, "item") and callable(obj.item) and getattr(obj, "ndim", 1) == 0:
        obj = obj.item()
    if isinstance(obj, float) and not math.isfinite(obj):
        return None
    return obj


def mix_entry(text: str) -> tuple[str, float]:
    """``KIND=WEIGHT`` of ``eval.py conveyor --mix`` (a kind alone weighs 1)."""
    from mjx_grasp.config import FOREIGN_KINDS

    kind, _, weight = text.partition("=")
    if kind not in FOREIGN_KINDS:
        raise argparse.ArgumentTypeError(f"unknown kind {kind!r} in --mix; choose from {', '.join(FOREIGN_KINDS)}")
    try:
        value = float(weight) if weight else 1.0
    except ValueError:
        raise argparse.ArgumentTypeError(f"--mix {text!r}: the weight must be a number") from None
    if not math.isfinite(value) or value < 0:
        raise argparse.ArgumentTypeError(f"--mix {text!r}: the weight must be >= 0")
    return kind, value


def print_json(obj: Any) -> None:
    print(json.dumps(plain(obj), allow_nan=False), flush=True)


def error(message: str) -> int:
    """Print the one-line error on stderr; the exit code of a refused command. A progress bar
    still open there (its line ends in a carriage return, not a newline) is ended first, so the
    error has a line of its own."""
    bars = getattr(getattr(sys.modules.get("tqdm"), "tqdm", None), "_instances", None)
    lead = "\n" if bars else ""
    print(f"{lead}error: {' '.join(str(message).split())}", file=sys.stderr, flush=True)
    return 2


def check_output_file(path: pathlib.Path, what: str) -> None:
    """``path`` can be written: its folder exists or can be made, and takes a new file."""
    from mjx_grasp.rundir import check_writable

    if path.is_dir():
        raise CliError(f"{what} {path} is a folder, not a file")
    check_writable(path.parent, f"the folder of {what}")
    if path.exists() and not os.access(path, os.W_OK):
        raise CliError(f"{what} {path} exists and is not writable")


def check_new_file(path: pathlib.Path, what: str, overwrite: bool, suffix: str | None = None) -> None:
    """``check_output_file``, and: ``path`` ends in ``suffix`` (the writer picks its format by
    it), and an existing file is replaced only with ``--overwrite``."""
    check_output_file(path, what)
    if suffix is not None and path.suffix.lower() != suffix:
        raise CliError(f"{what} {path} must end in {suffix}")
    if path.exists() and not overwrite:
        raise CliError(f"{path} exists; choose another {what} or pass --overwrite")


def write_error(e: OSError) -> str:
    """One line for a failed write: the file and the cause (disk full, read-only, permission...)."""
    where = f" {e.filename}" if e.filename else ""
    return f"could not write{where}: {e.strerror or e}; what was written before is left as it was"


def compile_cache_dir() -> pathlib.Path | None:
    """Where JAX keeps compiled programs between runs: $JAX_COMPILATION_CACHE_DIR if set, else
    $MJX_GRASP_COMPILE_CACHE ("off" turns it off), else ~/.cache/mjx-grasp/jax."""
    if os.environ.get("JAX_COMPILATION_CACHE_DIR"):
        return pathlib.Path(os.environ["JAX_COMPILATION_CACHE_DIR"])
    chosen = os.environ.get("MJX_GRASP_COMPILE_CACHE", "")
    if chosen.lower() == "off":
        return None
    if chosen:
        return pathlib.Path(chosen)
    base = os.environ.get("XDG_CACHE_HOME") or str(pathlib.Path.home() / ".cache")
    return pathlib.Path(base) / "mjx-grasp" / "jax"


def use_compile_cache() -> None:
    """Turn on JAX's persistent compilation cache, so a second run on this machine does not
    compile again; an unusable folder only leaves it off."""
    folder = compile_cache_dir()
    if folder is None:
        return
    try:
        folder.mkdir(parents=True, exist_ok=True)
    except OSError:
        return
    if "jax" in sys.modules:
        sys.modules["jax"].config.update("jax_compilation_cache_dir", str(folder))
    else:  # read when JAX is first imported: a command that never compiles does not import it
        os.environ["JAX_COMPILATION_CACHE_DIR"] = str(folder)


COMPILE_CACHE_HELP = ("Compiled programs are cached in $JAX_COMPILATION_CACHE_DIR, else $MJX_GRASP_COMPILE_CACHE "
                      "(off to disable), else ~/.cache/mjx-grasp/jax: a second run does not compile again.")
