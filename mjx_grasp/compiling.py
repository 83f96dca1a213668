"""``jax.jit`` with the XLA options this package's programs compile with: the one place for them.

On the CPU, XLA's default code generation spends most of a cold start in LLVM: the MJX
kinematics and collision of one env step alone are ~800 k characters of HLO, cut into
hundreds of small kernels, each optimised at LLVM's top level. The older elemental emitters
(``xla_cpu_use_fusion_emitters`` off) at LLVM level 1 compile the same programs in 55-65 % of
the time, and run them as fast (docs/benchmarks.md, "Start-up": the training iteration 12.8 s
against 20.5 s, the training-time evaluation 4.2 s against 9.1 s, 84-100 ms an iteration either
way). Other backends keep XLA's defaults, and an option that ``$XLA_FLAGS`` sets is left to
it (the user's choice wins). The options are part of the compile cache's key, so a program
compiled with other options is never taken for one of these.
"""

from __future__ import annotations

import os
from collections.abc import Callable
from typing import Any

import jax

CPU_COMPILER_OPTIONS: dict[str, Any] = {"xla_cpu_use_fusion_emitters": False, "xla_backend_optimization_level": 1}
# A program that runs once per process (the training state's initialisation) compiles at LLVM
# level 0: it compiles in about half the time, and a slower single run costs next to nothing
# (docs/benchmarks.md, "Start-up").
ONCE_CPU_COMPILER_OPTIONS: dict[str, Any] = {**CPU_COMPILER_OPTIONS, "xla_backend_optimization_level": 0}


def compiler_options(once: bool = False) -> dict[str, Any] | None:
    """The options for the default backend, less those ``$XLA_FLAGS`` names (None: XLA's own);
    ``once``: those of a program that runs once."""
    if jax.default_backend() != "cpu":
        return None
    flags = os.environ.get("XLA_FLAGS", "")
    chosen = ONCE_CPU_COMPILER_OPTIONS if once else CPU_COMPILER_OPTIONS
    return {k: v for k, v in chosen.items() if f"--{k}" not in flags} or None


def jit(fn: Callable[..., Any], once: bool = False, **kwargs: Any) -> Any:
    """``jax.jit(fn, **kwargs)`` compiling with ``compiler_options(once)``."""
    return jax.jit(fn, compiler_options=compiler_options(once), **kwargs)
