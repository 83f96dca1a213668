"""``mujoco.mjx``, imported without its backend probe's lines on stdout.

mujoco-mjx probes its GPU backend (warp) at import and prints on stdout when it is absent, as
on every CPU install; stdout is for the commands' results (``--json``), so those two lines are
dropped and anything else printed goes to stderr. Import mjx from here, first.
"""

from __future__ import annotations

import contextlib
import io
import sys

with contextlib.redirect_stdout(io.StringIO()) as _probe:
    from mujoco import mjx
for _line in _probe.getvalue().splitlines():
    if not _line.startswith(("Failed to import warp", "Failed to import mujoco_warp")):
        print(_line, file=sys.stderr)

__all__ = ["mjx"]
