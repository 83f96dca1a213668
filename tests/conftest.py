"""Test-session setup, before any test module imports mujoco or jax, and the rendering fixtures.

- MuJoCo reads MUJOCO_GL once, when it is first imported: the headless renderer (Mesa EGL).
- JAX's persistent compilation cache (and XLA's backend optimisation off), shared by the xdist
  workers and the subprocesses the scale-out tests start: several files build the same environment and trainer programs, and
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
# The tests' programs are small and run briefly, so XLA's backend optimisation costs more than it
# saves: at level 0 a compile-bound test file runs about a fifth faster. The numbers stay within
# every tolerance the tests state; bitwise comparisons are between programs compiled alike.
if "xla_backend_optimization_level" not in os.environ.get("XLA_FLAGS", ""):
    os.environ["XLA_FLAGS"] = (os.environ.get("XLA_FLAGS", "") + " --xla_backend_optimization_level=0").strip()


from _rendering import rendering_or_fail, require_rendering  # noqa: E402 - after MUJOCO_GL is set


@pytest.fixture
def rendering() -> bool:
    """Whether this machine renders; fails the test when it does not under MJX_GRASP_REQUIRE_GL."""
    return rendering_or_fail()


@pytest.fixture
def needs_rendering() -> None:
    """Skip the test on a machine that cannot render (fail under MJX_GRASP_REQUIRE_GL)."""
    require_rendering()


# The files whose tests take longest (most of it compiling), first: the two xdist workers take
# whole files in this order, so the long ones start early and none is left to run alone at the end.
LONGEST_FIRST = ("test_robustness.py", "test_evaluation.py", "test_cell.py", "test_training.py", "test_belt.py",
                 "test_multihost.py", "test_env.py", "test_multidevice.py", "test_sequence.py", "test_replay.py")


def pytest_collection_modifyitems(items: list) -> None:
    rank = {name: i for i, name in enumerate(LONGEST_FIRST)}
    items.sort(key=lambda item: rank.get(item.path.name, len(rank)))  # stable: each file keeps its own order

