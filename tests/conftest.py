"""Test-session setup, before any test module imports mujoco or jax.

- MuJoCo reads MUJOCO_GL once, when it is first imported: the headless renderer (Mesa EGL).
- JAX's persistent compilation cache, shared by the xdist workers and the subprocesses the
  scale-out tests start: several files build the same environment and trainer programs, and
  compiling is most of the suite's time (a cached ReachEnv reset compiles in 8 s, not 20 s).
"""

import os
import pathlib
import tempfile

os.environ.setdefault("MUJOCO_GL", "egl")
os.environ.setdefault("JAX_COMPILATION_CACHE_DIR", str(pathlib.Path(tempfile.gettempdir()) / "mjx-grasp-jax-cache"))
os.environ.setdefault("JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS", "1")
