"""Test-session setup: MuJoCo reads MUJOCO_GL once, when it is first imported, so the headless
renderer (Mesa EGL) is chosen here, before any test module imports mujoco."""

import os

os.environ.setdefault("MUJOCO_GL", "egl")
