"""Configs to and from strict JSON, and the upgrade of a config an earlier version wrote."""

from __future__ import annotations

import dataclasses
import json
import math
import types
import typing
from typing import Any

from mjx_grasp.config.base import SERVO_CYCLE, ConfigError
from mjx_grasp.files import read_json


def to_dict(cfg: Any) -> dict[str, Any]:
    """Plain-JSON view of a config dataclass (tuples become lists)."""
    return json.loads(json.dumps(dataclasses.asdict(cfg)))


def to_json(cfg: Any) -> str:
    """The config as JSON: what run directories store and run names hash."""
    return json.dumps(dataclasses.asdict(cfg), indent=2)


def _coerce(value: Any, tp: Any, where: str) -> Any:
    """``value`` read from JSON as type ``tp``; a ConfigError naming ``where`` otherwise."""
    if dataclasses.is_dataclass(tp):
        return from_dict(tp, value, where)
    origin, args = typing.get_origin(tp), typing.get_args(tp)
    if origin is tuple:
        if not isinstance(value, (list, tuple)):
            raise ConfigError(f"{where} must be a list, got {value!r}")
        if len(args) == 2 and args[1] is Ellipsis:
            return tuple(_coerce(v, args[0], f"{where}[{i}]") for i, v in enumerate(value))
        if len(value) != len(args):
            raise ConfigError(f"{where} must have {len(args)} entries, got {len(value)}")
        return tuple(_coerce(v, t, f"{where}[{i}]") for i, (v, t) in enumerate(zip(value, args)))
    if origin in (typing.Union, types.UnionType):
        raise ConfigError(f"{where}: union types are not supported in configs")
    ok = {bool: lambda v: isinstance(v, bool), int: lambda v: isinstance(v, int) and not isinstance(v, bool),
          float: lambda v: isinstance(v, (int, float)) and not isinstance(v, bool), str: lambda v: isinstance(v, str)}
    if tp not in ok:
        raise ConfigError(f"{where}: unsupported field type {tp}")
    if not ok[tp](value):
        raise ConfigError(f"{where} must be {tp.__name__}, got {value!r}")
    if tp is float and not math.isfinite(value):
        raise ConfigError(f"{where} must be a finite number, got {value!r}")
    if tp is int and not -(2**31) <= value < 2**31:  # every count and seed of a config is a 32-bit integer
        raise ConfigError(f"{where} must be below 2^31 in size, got {value}")
    return float(value) if tp is float else value


def from_dict(cls: type, data: Any, where: str = "config") -> Any:
    """The config ``cls`` from a plain dict, strictly: every field present, no unknown key,
    every value of its type. The caller validates ranges (``validate()``)."""
    if not isinstance(data, dict):
        raise ConfigError(f"{where} must be a JSON object, got {type(data).__name__}")
    hints = typing.get_type_hints(cls)
    names = [f.name for f in dataclasses.fields(cls)]
    unknown = sorted(set(data) - set(names))
    if unknown:
        raise ConfigError(f"{where}: unknown field {unknown[0]!r}")
    missing = [n for n in names if n not in data]
    if missing:
        raise ConfigError(f"{where}: field {missing[0]!r} is missing")
    return cls(**{n: _coerce(data[n], hints[n], f"{where}.{n}") for n in names})


def parse_json(text: str, where: str = "config") -> Any:
    """Strict JSON (``files.read_json``: bounded depth and numbers); invalid JSON is a ConfigError."""
    try:
        return read_json(text)
    except ValueError as e:
        raise ConfigError(f"{where} is not valid JSON ({e})") from None


def from_json(cls: type, text: str, where: str = "config") -> Any:
    """``from_dict`` of a JSON text."""
    return from_dict(cls, parse_json(text, where), where)


# The fields mjx-grasp added to TrainConfig, a group per version in the order they came, each
# with the value that reproduces how the files written before it behave. The fields a file holds
# date it: one that lacks a field is a file of before that field only if it lacks every later one.
FIELD_HISTORY: tuple[dict[str, Any], ...] = (
    {"env.disturbance": None, "env.reward.completion_rule": "hold"},  # None: from 0.1.0's action_noise
    {"disturbance_start": 0.0},
    {"eval_actor": "online"},
    {"env.belt_speed": [0.0, 0.0], "env.observe_belt": False, "env.min_step_time": SERVO_CYCLE,
     "env.reward.missed_penalty": 0.0},  # before the moving belt: a stopped one
    {"env.belt_lead_time": 1.0},
    {"belt_ramp": [0.0, 0.0], "env.belt_tracking": False},  # before tracking: the policy chased the target
    {"env.estimator": {"filter_camera": False, "predict_latency": False}},  # raw sensors
    {"select_noise": 0.0},  # before the tie-break: the first of the best evaluations
    {"schedule_env_steps": 0},  # before it: the schedules spanned the whole run
    {"train_episode_length": 0},  # before it: training's episodes were as long as the evaluation's
)
# Fields whose value changes what a trained policy does when it runs: never filled in on a guess.
BEHAVIOUR_FIELDS = ("env.estimator", "env.belt_lead_time", "env.reward.completion_rule")
_MISSING = object()


def _get(d: Any, name: str) -> Any:
    for part in name.split("."):
        if not isinstance(d, dict) or part not in d:
            return _MISSING
        d = d[part]
    return d


def _put(d: dict[str, Any], name: str, value: Any) -> None:
    *parents, leaf = name.split(".")
    for part in parents:
        d = d.setdefault(part, {})
        if not isinstance(d, dict):
            return  # a malformed parent: from_dict names it
    d[leaf] = json.loads(json.dumps(value))


@dataclasses.dataclass(frozen=True)
class Migration:
    """A config dict in today's fields, and what was added to the file to get there."""

    data: dict[str, Any]
    filled: dict[str, Any]  # field -> the value of the version before it (the file predates it)
    from_record: dict[str, Any]  # field -> the value the policy file of the run records

    def note(self, where: str) -> str | None:
        """One line naming every field filled in and its value; None when the file had them all."""
        if not self.filled and not self.from_record:
            return None
        def listed(fields: dict[str, Any]) -> str:
            return ", ".join(f"{k}={json.dumps(v)}" for k, v in fields.items())

        parts = [f"filled in, as before they existed: {listed(self.filled)}"] if self.filled else []
        parts += [f"taken from the run's policy file: {listed(self.from_record)}"] if self.from_record else []
        return f"{where}: {'; '.join(parts)}"


def migrate(data: Any, record: Any = None) -> Migration:
    """A TrainConfig dict written by an earlier mjx-grasp (a run's config.json, a policy file's
    training_config) in today's fields. A field added after the file was written gets the value
    that reproduces the file's behaviour. A field missing from a file that holds later ones was
    removed: it is taken from ``record`` (the training_config of the run's policy file) when that
    has it, and is a ConfigError otherwise, so no policy runs with a behaviour it was not trained
    with."""
    d = json.loads(json.dumps(data))
    if not isinstance(d, dict):
        return Migration(d, {}, {})
    present = [g for g, fields in enumerate(FIELD_HISTORY) if any(_get(d, f) is not _MISSING for f in fields)]
    newest = max(present, default=-1)
    env = d.get("env")
    if isinstance(env, dict) and "action_noise" in env and "disturbance" not in env:
        sigma = env.pop("action_noise")  # 0.1.0: one fixed action-noise level
        env["disturbance"] = {"action_noise": [sigma, sigma], "target_noise": [0.0, 0.0],
                              "target_bias": [0.0, 0.0], "delay_prob": 0.0}
    filled: dict[str, Any] = {}
    from_record: dict[str, Any] = {}
    for g, fields in enumerate(FIELD_HISTORY):
        for name, old in fields.items():
            if _get(d, name) is not _MISSING or old is None:
                continue
            if g > newest:  # the file predates the field: its old behaviour is known
                _put(d, name, old)
                filled[name] = old
                continue
            recorded = _get(record, name)
            if recorded is not _MISSING:
                _put(d, name, recorded)
                from_record[name] = recorded
                continue
            later = next(f for f in FIELD_HISTORY[newest] if _get(d, f) is not _MISSING)
            what = ("it changes what the policy does, so it is not guessed" if name in BEHAVIOUR_FIELDS
                    else "its value is not known")
            raise ConfigError(f"field {name!r} is missing while {later!r}, added after it, is present: the file "
                              f"was edited and {what}; put it back (today's default: {json.dumps(_default(name))})")
    return Migration(d, filled, from_record)


def _default(name: str) -> Any:
    """Today's default of a dotted TrainConfig field, for the message that asks for it back."""
    from mjx_grasp.config.training import TrainConfig

    return _get(to_dict(TrainConfig()), name)
