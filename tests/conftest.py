"""Test-session setup, before any test module imports mujoco or jax, and the rendering fixtures.

- MuJoCo reads MUJOCO_GL once, when it is first imported: the headless renderer (Mesa EGL).
- JAX's persistent compilation cache, shared by the xdist workers and the subprocesses the
  scale-out tests start: several files build the same environment and trainer programs, and
  compiling is most of the suite's time (a cached ReachEnv reset compiles in 8 s, not 20 s).
- ``rendering`` / ``needs_rendering``: whether MuJoCo's offscreen renderer works here. A test
  without it skips (or leaves its video out), unless ``MJX_GRASP_REQUIRE_GL`` is set, as on CI,
  where a missing renderer fails the test instead of hiding it.
"""

import os
import pathlib
import tempfile

import pytest

os.environ.setdefault("MUJOCO_GL", "egl")
os.environ.setdefault("JAX_COMPILATION_CACHE_DIR", str(pathlib.Path(tempfile.gettempdir()) / "mjx-grasp-jax-cache"))
os.environ.setdefault("JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS", "1")


from _rendering import rendering_or_fail, require_rendering  # noqa: E402 - after MUJOCO_GL is set


@pytest.fixture
def rendering() -> bool:
    """Whether this machine renders; fails the test when it does not under MJX_GRASP_REQUIRE_GL."""
    return rendering_or_fail()


@pytest.fixture
def needs_rendering() -> None:
    """Skip the test on a machine that cannot render (fail under MJX_GRASP_REQUIRE_GL)."""
    require_rendering()
