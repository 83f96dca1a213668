"""Whether MuJoCo's offscreen renderer works here: the one check the rendering tests share.

A test that needs it skips on a machine without it, unless ``MJX_GRASP_REQUIRE_GL`` is set (as
on CI), where a missing renderer fails the test instead of hiding it.
"""

import functools
import os

import pytest

NO_GL = "offscreen rendering unavailable (install libegl1 libgl1-mesa-dri)"


@functools.cache
def rendering_works() -> bool:
    """One small frame of the scene through MuJoCo's offscreen renderer (once per process)."""
    try:
        import mujoco

        from mjx_grasp import scene

        mujoco.Renderer(scene.load_model(), 32, 32).close()
        return True
    except Exception:  # noqa: BLE001 - any failure means no rendering
        return False


def rendering_or_fail() -> bool:
    """Whether this machine renders; fails the calling test when it does not under MJX_GRASP_REQUIRE_GL."""
    if not rendering_works() and os.environ.get("MJX_GRASP_REQUIRE_GL"):
        pytest.fail(NO_GL)
    return rendering_works()


def require_rendering() -> None:
    """Skip the calling test (or fixture) on a machine that cannot render; fail under MJX_GRASP_REQUIRE_GL."""
    if not rendering_or_fail():
        pytest.skip("no offscreen rendering here")
