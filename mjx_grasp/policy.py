"""Run an exported policy with numpy alone (no JAX, no MuJoCo): for robot controllers.

    from mjx_grasp.policy import load_policy
    policy = load_policy("policy.npz")
    a1, a2 = policy(obs_arm1, obs_arm2)      # (22,) or (B, 22) each -> (6,) or (B, 6)

The file is a numpy ``.npz`` (no pickles): one array per layer and agent, and ``meta``, a JSON
document that says everything needed to use the weights (see ``mjx_grasp.export``). Loading
checks the format version, the layout, the shapes, finiteness and a SHA-256 of the weights,
and raises ``PolicyFileError`` with a one-line reason otherwise.
"""

from __future__ import annotations

import hashlib
import json
import pathlib
import zipfile
from typing import Any

import numpy as np

from mjx_grasp.files import read_json

FORMAT = "mjx-grasp-policy"
FORMAT_VERSION = 1


class PolicyFileError(ValueError):
    """The policy file is missing, damaged, of a newer format or inconsistent."""


def layer_key(agent: int, layer: int, part: str) -> str:
    return f"agent{agent}.layer{layer}.{part}"


def params_checksum(arrays: dict[str, np.ndarray]) -> str:
    """SHA-256 over the parameter arrays in key order (names, shapes and float32 bytes)."""
    h = hashlib.sha256()
    for key in sorted(arrays):
        a = np.ascontiguousarray(arrays[key], dtype=np.float32)
        h.update(key.encode())
        h.update(str(a.shape).encode())
        h.update(a.tobytes())
    return h.hexdigest()


def meta_checksum(meta: dict[str, Any]) -> str:
    """SHA-256 of the metadata's canonical JSON, its own checksum entry left out."""
    rest = {k: v for k, v in meta.items() if k != "checksum"}
    rest["checksum"] = {k: v for k, v in meta.get("checksum", {}).items() if k != "meta"}
    return hashlib.sha256(json.dumps(rest, sort_keys=True).encode()).hexdigest()


class Policy:
    """Both actors as plain numpy layers: ReLU hidden layers, tanh output."""

    def __init__(self, layers: list[list[tuple[np.ndarray, np.ndarray]]], meta: dict[str, Any]) -> None:
        self.layers = layers
        self.meta = meta
        self.obs_size = meta["observation"]["size"]
        self.act_size = meta["action"]["size"]

    def act(self, agent: int, obs: np.ndarray) -> np.ndarray:
        x = np.asarray(obs, dtype=np.float32)
        if x.shape[-1] != self.obs_size:
            raise ValueError(f"observation of agent {agent} has {x.shape[-1]} floats, the policy expects {self.obs_size}")
        last = len(self.layers[agent]) - 1
        for i, (w, b) in enumerate(self.layers[agent]):
            x = x @ w
            x += b  # in place: a single observation costs a few microseconds per layer
            if i == last:
                np.tanh(x, out=x)
            else:
                np.maximum(x, 0.0, out=x)
        return x

    def __call__(self, obs_arm1: np.ndarray, obs_arm2: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        return self.act(0, obs_arm1), self.act(1, obs_arm2)

    @property
    def step_size(self) -> float:
        return float(self.meta["action"]["step_size"])


def _checked_layers(path: pathlib.Path, meta: dict[str, Any], arrays: dict[str, np.ndarray]
                    ) -> list[list[tuple[np.ndarray, np.ndarray]]]:
    """Every layer of every agent, checked against the layout, finiteness and the checksums."""
    net = meta["network"]
    sizes, agents = net["sizes"], net["agents"]
    layers = []
    for j in range(agents):
        agent_layers = []
        for i, (n_in, n_out) in enumerate(zip(sizes[:-1], sizes[1:])):
            w, b = arrays.get(layer_key(j, i, "kernel")), arrays.get(layer_key(j, i, "bias"))
            if w is None or b is None:
                raise PolicyFileError(f"{path}: layer {i} of agent {j} is missing")
            if w.shape != (n_in, n_out) or b.shape != (n_out,):
                raise PolicyFileError(f"{path}: layer {i} of agent {j} has shapes {w.shape}, {b.shape}; "
                                      f"the layout says ({n_in}, {n_out}), ({n_out},)")
            if not (np.isfinite(w).all() and np.isfinite(b).all()):
                raise PolicyFileError(f"{path}: layer {i} of agent {j} holds NaN or infinite weights")
            agent_layers.append((w.astype(np.float32), b.astype(np.float32)))
        layers.append(agent_layers)
    if sizes[0] != meta["observation"]["size"] or sizes[-1] != meta["action"]["size"]:
        raise PolicyFileError(f"{path}: network sizes {sizes} disagree with the observation/action sizes")
    expected = meta.get("checksum", {}).get("params")
    if params_checksum(arrays) != expected:
        raise PolicyFileError(f"{path}: parameter checksum mismatch (the weights were altered or damaged)")
    expected_meta = meta["checksum"].get("meta")  # files of mjx-grasp 0.1.0 have none
    if expected_meta is not None and meta_checksum(meta) != expected_meta:
        raise PolicyFileError(f"{path}: metadata checksum mismatch (the description was altered or damaged)")
    return layers


def load_policy(path: str | pathlib.Path) -> Policy:
    path = pathlib.Path(path)
    if not path.is_file():
        raise PolicyFileError(f"policy file not found: {path}")
    if not zipfile.is_zipfile(path):  # else numpy would take it for a pickle and suggest loading it unsafely
        raise PolicyFileError(f"{path} is not a policy file: not an .npz archive (truncated, or another format)")
    try:
        with np.load(path, allow_pickle=False) as f:
            arrays = {k: f[k] for k in f.files}
    except (zipfile.BadZipFile, OSError, ValueError, EOFError) as e:
        raise PolicyFileError(f"{path} is not a readable policy file (truncated or corrupted: {e})") from e
    if "meta" not in arrays:
        raise PolicyFileError(f"{path} has no 'meta' entry: not an mjx-grasp policy file")
    try:
        meta = read_json(str(arrays.pop("meta")))
    except ValueError as e:
        raise PolicyFileError(f"{path}: its metadata is not valid JSON ({e})") from e
    if not isinstance(meta, dict) or meta.get("format") != FORMAT:
        raise PolicyFileError(f"{path} is not an mjx-grasp policy file")
    version = meta.get("format_version")
    if not isinstance(version, int) or version > FORMAT_VERSION:
        raise PolicyFileError(f"{path} has format version {version}; this runtime reads up to {FORMAT_VERSION}: "
                              "upgrade mjx-grasp")
    try:
        layers = _checked_layers(path, meta, arrays)
    except (AttributeError, KeyError, TypeError, ValueError) as e:
        raise PolicyFileError(f"{path}: its metadata is malformed ({type(e).__name__}: {e})") from None
    return Policy(layers, meta)
