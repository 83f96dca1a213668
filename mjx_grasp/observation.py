"""The per-agent observation (SPEC 3): one layout for the MJX env, the classic twin and the
exported policy file. Works on numpy or jax.numpy arrays (``xp``)."""

from __future__ import annotations

from typing import Any

N_AGENTS = 2
OBS_SIZE = 22  # 6 joint positions (18) + target - TCP (3) + done flag (1)
ACT_SIZE = 6
OBS_NAMES = tuple(f"joint{j + 1}_{c}" for j in range(6) for c in "xyz") + ("dx", "dy", "dz", "done")


def observe(anchors: Any, tcp: Any, targets: Any, done: Any, xp: Any) -> Any:
    """(2, 6, 3) joint anchors, (2, 3) TCPs and targets, (2,) done flags -> (2, 22)."""
    flat = anchors.reshape(N_AGENTS, 18)
    return xp.concatenate([flat, targets - tcp, done[:, None].astype(flat.dtype)], -1)
