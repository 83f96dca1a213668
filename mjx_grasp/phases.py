"""Named moments of a command, for ``bench/startup.py``'s split of its wall time into import,
setup, compile and work. Off (one dictionary lookup) unless ``$MJX_GRASP_PHASES`` names a file;
then each moment is appended to it as a JSON line ``{"mark": NAME, "t": UNIX_SECONDS}``.

Imports nothing heavy: the numpy-only commands call it too."""

from __future__ import annotations

import json
import os
import time

ENV = "MJX_GRASP_PHASES"


def mark(name: str) -> None:
    """Record that the command has reached ``name`` (``work``: its setup is done and the
    evaluation or training proper starts; ``first_env_step``: training's first iteration ran)."""
    path = os.environ.get(ENV)
    if not path:
        return
    with open(path, "a") as f:
        f.write(json.dumps({"mark": name, "t": time.time()}) + "\n")
