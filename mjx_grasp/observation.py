"""The per-agent observation (SPEC 3): one layout for the MJX env, the classic twin and the
exported policy file. Works on numpy or jax.numpy arrays (``xp``).

Two layouts: the paper's 22 floats, and on a moving belt (``EnvConfig.observe_belt``) the same
22 followed by the target's velocity (3 floats, m/s, world frame), which a policy needs to
anticipate where the target will be. The exported file names every float.
"""

from __future__ import annotations

from typing import Any

N_AGENTS = 2
OBS_SIZE = 22  # the paper's layout: 6 joint positions (18) + target - TCP (3) + done flag (1)
ACT_SIZE = 6
OBS_NAMES = tuple(f"joint{j + 1}_{c}" for j in range(6) for c in "xyz") + ("dx", "dy", "dz", "done")
BELT_NAMES = ("target_vx", "target_vy", "target_vz")
DONE_INDEX = OBS_NAMES.index("done")  # the done flag's float, in both layouts (the belt's floats come after)


def obs_names(observe_belt: bool) -> tuple[str, ...]:
    """The name of every float of an agent's observation, in order."""
    return OBS_NAMES + (BELT_NAMES if observe_belt else ())


def obs_size(observe_belt: bool) -> int:
    return len(obs_names(observe_belt))


def observe(anchors: Any, tcp: Any, targets: Any, done: Any, xp: Any, target_velocity: Any = None) -> Any:
    """(2, 6, 3) joint anchors, (2, 3) TCPs and targets, (2,) done flags -> (2, 22); with
    ``target_velocity`` (3,) or (2, 3), m/s, -> (2, 25)."""
    flat = anchors.reshape(N_AGENTS, 18)
    parts = [flat, targets - tcp, done[:, None].astype(flat.dtype)]
    if target_velocity is not None:
        parts.append(xp.broadcast_to(xp.asarray(target_velocity, flat.dtype), (N_AGENTS, 3)))
    return xp.concatenate(parts, -1)
