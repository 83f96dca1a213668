"""Multi-device and multi-host plumbing on JAX's own machinery (jax.distributed, shardings).

Every process runs the same program; process 0 alone writes files. These helpers move
state between hosts and devices, and keep the processes in step.
"""

from __future__ import annotations

import hashlib
from typing import Any

import jax
import numpy as np

DATA_AXIS = "data"  # the data-parallel mesh axis: envs, replay slices and minibatch slices


def initialize(coordinator: str, num_processes: int, process_id: int) -> None:
    """Join a multi-host run (one process per host); call before anything touches a backend."""
    if not 0 <= process_id < num_processes:
        raise ValueError(f"--process-id must be in [0, {num_processes}), got {process_id}")
    # CPU collectives across processes go through gloo (GPUs use NCCL regardless of this)
    jax.config.update("jax_cpu_collectives_implementation", "gloo")
    jax.distributed.initialize(coordinator_address=coordinator, num_processes=num_processes, process_id=process_id)
    # single-device work (building the env, evaluation) stays on this host's own device; only
    # the data-parallel iteration spans every host's devices
    jax.config.update("jax_default_device", jax.local_devices()[0])


def is_writer() -> bool:
    """Only process 0 writes files (logs, checkpoints, policies) in a multi-process run."""
    return jax.process_index() == 0


def to_host(tree: Any) -> Any:
    """numpy copies of every leaf, on every process: a leaf that lives on other hosts is
    gathered (a collective: every process must call this at the same point)."""
    def get(x: Any) -> np.ndarray:
        if not isinstance(x, jax.Array) or x.is_fully_addressable:
            return np.asarray(x)
        if x.is_fully_replicated:
            return np.asarray(x.addressable_data(0))
        from jax.experimental import multihost_utils

        return np.asarray(multihost_utils.process_allgather(x, tiled=True))
    return jax.tree_util.tree_map(get, tree)


def any_process(flag: bool) -> bool:
    """Whether ``flag`` is set on any process (a collective: every process must call it)."""
    from jax.experimental import multihost_utils

    return bool(np.any(multihost_utils.process_allgather(np.asarray(flag))))


def host_barrier(name: str, timeout_s: float = 1800.0) -> None:
    """Wait until every process reaches ``name``; nothing to wait for in a one-process run.

    Goes through the jax.distributed coordination service (as JAX's own checkpointing does),
    not a device collective: gloo gives a process only 30 s to join its first collective, and
    on a loaded machine one host can still be compiling the iteration long after that."""
    from jax._src import distributed

    client = distributed.global_state.client
    if client is not None and jax.process_count() > 1:
        client.wait_at_barrier(f"mjx-grasp/{name}", timeout_in_ms=int(timeout_s * 1000))


def state_checksum(tree: Any) -> str:
    """SHA-256 of every leaf's bytes in tree order: equal on every process iff the state is."""
    h = hashlib.sha256()
    for leaf in jax.tree_util.tree_leaves(to_host(tree)):
        h.update(np.ascontiguousarray(leaf).tobytes())
    return h.hexdigest()


def place(tree: Any, shardings: Any) -> Any:
    """Global arrays with the given shardings from the same full host values on every process."""
    def put(x: Any, sharding: Any) -> jax.Array:
        x = np.asarray(x)
        return jax.make_array_from_callback(x.shape, sharding, lambda idx: np.array(x[idx], copy=True))
    return jax.tree_util.tree_map(put, tree, shardings)


def commit(tree: Any) -> Any:
    """Give every leaf its own buffer, committed to the default device.

    Own buffers, because the iteration donates the state (targets start equal to the nets).
    Committed, because jit keys its cache on it: an uncommitted first input and committed
    outputs would compile the whole iteration twice. Copied on the host: a copy on the device
    is a program per leaf shape to compile (1.2 s of a cold start)."""
    device = jax.devices()[0]
    return jax.tree_util.tree_map(lambda x: jax.device_put(np.array(x, copy=True), device), tree)
