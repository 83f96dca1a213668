"""A training run on disk: the run directory's file names and how each file is read and written.

    config.json                 the TrainConfig (strict JSON, see config.from_dict)
    metrics.csv                 one row per iteration (training.metric_fields)
    tb/                         TensorBoard events
    checkpoints/checkpoint.pkl  the whole training state, replaced atomically
    best_policy.pkl             the actors at the best evaluation, with the config
    best_policy.npz             the same in the exported format (mjx_grasp.policy)
    learning_curve.png          evaluation success and per-arm return
    result.json                 the test of a finished experiment run (mjx_grasp.experiments)

Every file goes through ``files.atomic_write``. JAX is imported only where a checkpoint is
restored, so the export path needs numpy alone.
"""

from __future__ import annotations

import csv
import io
import json
import pathlib
import pickle
from typing import Any

from mjx_grasp.config import ConfigError, TrainConfig, from_json, to_json
from mjx_grasp.files import atomic_path, atomic_write


class RunDirError(ValueError):
    """A run directory or one of its files is missing or unusable; one-line message."""


class RunDir:
    """The paths of one run directory."""

    CONFIG = "config.json"
    METRICS = "metrics.csv"
    TENSORBOARD = "tb"
    CHECKPOINT = "checkpoints/checkpoint.pkl"
    BEST_POLICY = "best_policy.pkl"
    BEST_POLICY_EXPORT = "best_policy.npz"
    LEARNING_CURVE = "learning_curve.png"
    RESULT = "result.json"  # a finished experiment run's test (mjx_grasp.experiments)

    def __init__(self, path: str | pathlib.Path) -> None:
        self.path = pathlib.Path(path)
        self.config = self.path / self.CONFIG
        self.metrics = self.path / self.METRICS
        self.tensorboard = self.path / self.TENSORBOARD
        self.checkpoint = self.path / self.CHECKPOINT
        self.best_policy = self.path / self.BEST_POLICY
        self.best_policy_export = self.path / self.BEST_POLICY_EXPORT
        self.learning_curve = self.path / self.LEARNING_CURVE
        self.result = self.path / self.RESULT


# ------------------------------------------------------------------------------ config ----
def write_config(run: RunDir, cfg: TrainConfig) -> None:
    atomic_write(run.config, to_json(cfg))


def read_config(run: RunDir) -> TrainConfig:
    """The run's config, checked like one built in code (every field, its type and range)."""
    if not run.config.is_file():
        raise RunDirError(f"{run.config} not found")
    cfg = from_json(TrainConfig, run.config.read_text(), where=str(run.config))
    try:
        cfg.validate()
    except ConfigError as e:
        raise ConfigError(f"{run.config}: {e}") from None
    return cfg


# -------------------------------------------------------------------------- checkpoint ----
def save_checkpoint(run: RunDir, host_leaves: list, extra: dict) -> None:
    """The whole training state as host arrays (``distributed.to_host`` leaves), atomically."""
    atomic_write(run.checkpoint, pickle.dumps({"leaves": host_leaves, "extra": extra}))


def load_checkpoint(run: RunDir, template: Any) -> tuple[Any, dict]:
    """The state saved in ``run`` as host arrays in the structure of ``template``, and extras."""
    import jax
    import numpy as np

    path = run.checkpoint
    if not path.is_file():
        raise RunDirError(f"no checkpoint to resume in {run.path}")
    try:
        blob = pickle.loads(path.read_bytes())
    except Exception as e:  # noqa: BLE001 - any unreadable file is the same problem to the user
        raise RunDirError(f"checkpoint {path} is unreadable: {e}") from e
    treedef = jax.tree_util.tree_structure(template)
    tmpl = jax.tree_util.tree_leaves(template)
    if len(blob["leaves"]) != len(tmpl) or any(a.shape != np.shape(b) for a, b in zip(blob["leaves"], tmpl)):
        raise RunDirError(f"checkpoint {path} does not match this configuration")
    return jax.tree_util.tree_unflatten(treedef, [np.asarray(x) for x in blob["leaves"]]), blob["extra"]


# ------------------------------------------------------------------------------ policy ----
def _numpy_tree(tree: Any) -> Any:
    import numpy as np

    if isinstance(tree, dict):
        return {k: _numpy_tree(v) for k, v in tree.items()}
    return np.asarray(tree)


def save_policy(path: pathlib.Path, actor: Any, cfg: TrainConfig, info: dict) -> None:
    """The actors' parameters (as numpy arrays) with the config that made them."""
    atomic_write(path, pickle.dumps({"actor": _numpy_tree(actor), "config": json.loads(to_json(cfg)), "info": info}))


def load_trained(source: str | pathlib.Path) -> dict[str, Any]:
    """The policy saved by training (a run directory or its best_policy.pkl)."""
    path = pathlib.Path(source)
    if path.is_dir():
        path = RunDir(path).best_policy
    if not path.is_file():
        raise RunDirError(f"no trained policy at {path}")
    try:
        blob = pickle.loads(path.read_bytes())
        blob["actor"]["params"], blob["config"]
    except Exception as e:  # noqa: BLE001 - any unreadable file is one problem to the user
        raise RunDirError(f"{path} is not a policy written by train.py ({e})") from e
    return blob


def trained_config(blob: dict[str, Any]) -> TrainConfig:
    """The TrainConfig stored with a trained policy."""
    return from_json(TrainConfig, json.dumps(blob["config"]), where="the policy's config")


# ----------------------------------------------------------------------------- metrics ----
def start_metrics(run: RunDir, fields: list[str]) -> None:
    text = io.StringIO()
    csv.writer(text).writerow(fields)
    atomic_write(run.metrics, text.getvalue())


def append_metrics(run: RunDir, fields: list[str], row: dict) -> None:
    with open(run.metrics, "a", newline="") as f:
        csv.writer(f).writerow([row.get(k, "") for k in fields])


def truncate_metrics(run: RunDir, last_iteration: int) -> None:
    """Drop rows written after the checkpoint we resume from (they will be redone)."""
    with open(run.metrics, newline="") as f:
        rows = list(csv.reader(f))
    keep = [rows[0]] + [r for r in rows[1:] if r and int(r[0]) <= last_iteration]
    with atomic_path(run.metrics) as tmp, open(tmp, "w", newline="") as f:
        csv.writer(f).writerows(keep)


def read_metrics(run: RunDir | pathlib.Path | str) -> list[dict[str, str]]:
    run = run if isinstance(run, RunDir) else RunDir(run)
    with open(run.metrics, newline="") as f:
        return list(csv.DictReader(f))
