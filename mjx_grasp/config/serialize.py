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


def from_json(cls: type, text: str, where: str = "config", upgrade: Any = None) -> Any:
    """``from_dict`` of a JSON text, after ``upgrade(data)`` if given (``migrate``); invalid
    JSON is a ConfigError too."""
    try:
        data = read_json(text)
    except ValueError as e:
        raise ConfigError(f"{where} is not valid JSON ({e})") from None
    return from_dict(cls, data if upgrade is None else upgrade(data), where)


def migrate(data: dict[str, Any]) -> dict[str, Any]:
    """A TrainConfig dict written by an earlier mjx-grasp (a policy file's training_config),
    in today's fields: fields added since then get the value that reproduces the old behaviour,
    renamed ones move. Policy files and run directories (resume) are read through it."""
    d = json.loads(json.dumps(data))
    if isinstance(d, dict):
        d.setdefault("disturbance_start", 0.0)
        d.setdefault("eval_actor", "online")
        d.setdefault("belt_ramp", [0.0, 0.0])
        d.setdefault("select_noise", 0.0)  # before the tie-break: the first of the best evaluations
        d.setdefault("schedule_env_steps", 0)  # before it: the schedules spanned the whole run
    env = d.get("env", {}) if isinstance(d, dict) else {}
    if isinstance(env, dict):
        if "action_noise" in env and "disturbance" not in env:  # 0.1.0: one fixed action-noise level
            sigma = env.pop("action_noise")
            env["disturbance"] = {"action_noise": [sigma, sigma], "target_noise": [0.0, 0.0],
                                  "target_bias": [0.0, 0.0], "delay_prob": 0.0}
        env.setdefault("belt_speed", [0.0, 0.0])  # before the moving belt: a stopped one
        env.setdefault("observe_belt", False)
        env.setdefault("min_step_time", SERVO_CYCLE)
        env.setdefault("belt_lead_time", 1.0)
        env.setdefault("belt_tracking", False)  # before conveyor tracking: the policy chased the target
        env.setdefault("estimator", {"filter_camera": False, "predict_latency": False})  # raw sensors
        reward = env.get("reward", {})
        if isinstance(reward, dict):
            reward.setdefault("completion_rule", "hold")
            reward.setdefault("missed_penalty", 0.0)
    return d
