"""Trained actors as a self-describing ``.npz`` (numpy runtime: ``mjx_grasp.policy``) and as
ONNX. Needs neither JAX nor MuJoCo."""

from __future__ import annotations

import json
import pathlib
from typing import Any

import numpy as np

from mjx_grasp import kinematics
from mjx_grasp.files import atomic_path, atomic_write
from mjx_grasp.observation import ACT_SIZE, N_AGENTS, obs_names, obs_size
from mjx_grasp.policy import FORMAT, FORMAT_VERSION, Policy, layer_key, meta_checksum, params_checksum

JOINT_NAMES = tuple(f"arm{a + 1}_joint{k + 1}" for a in range(N_AGENTS) for k in range(6))


class ExportError(ValueError):
    """The run directory or policy to export is missing or unusable; one-line message."""


def actor_layers(actor_params: dict) -> list[list[tuple[np.ndarray, np.ndarray]]]:
    """Per agent, the (kernel, bias) of each Dense layer, from the stacked flax parameters."""
    names = sorted(actor_params["params"], key=lambda n: int(n.split("_")[1]))
    return [[(np.asarray(actor_params["params"][n]["kernel"][j], np.float32),
              np.asarray(actor_params["params"][n]["bias"][j], np.float32)) for n in names]
            for j in range(N_AGENTS)]


def build_meta(layers, config: dict, info: dict, arrays: dict[str, np.ndarray]) -> dict[str, Any]:
    sizes = [layers[0][0][0].shape[0]] + [w.shape[1] for w, _ in layers[0]]
    env = config["env"]
    belt = bool(env.get("observe_belt", False))
    return {
        "format": FORMAT, "format_version": FORMAT_VERSION,
        "network": {"type": "mlp", "agents": N_AGENTS, "sizes": sizes, "hidden_activation": "relu",
                    "output_activation": "tanh", "dtype": "float32",
                    "forward": "x = relu(x @ kernel + bias) for each hidden layer; a = tanh(x @ kernel + bias)"},
        "observation": {"size": obs_size(belt), "names": list(obs_names(belt)), "units": "metres (m/s), world frame",
                        "description": "world positions of the arm's 6 joint anchors, target minus TCP, done flag (0/1)"
                                       + (", then the target's velocity on the moving belt" if belt else "")},
        "action": {"size": ACT_SIZE, "low": env["action_low"], "high": env["action_high"],
                   "step_size": config["step_size_schedule"][-1],
                   "meaning": "joint increments: q_next = clip(q + step_size * clip(a, low, high), joint limits), "
                              "then the pose constraint replaces joints 4 and 5 (their outputs are ignored)"},
        "joints": {"names": list(JOINT_NAMES), "limits": kinematics.JOINT_LIMITS.tolist(),
                   "max_speed_rad_s": kinematics.MAX_JOINT_SPEED},
        "pose_constraint": {"mode": "tool_down", "joint4": "wrap(-pi/2 - joint2 - joint3) to [-pi, pi)",
                            "joint5": "+pi/2"},
        "hold": {"radius_m": env["reward"]["done_radius"], "steps": env["reward"]["done_hold_steps"],
                 "note": "an arm is done once its TCP stayed within radius of the target for this many steps; "
                         "done arms hold still"},
        "training_config": config, "training_info": info,
        "checksum": {"algorithm": "sha256", "params": params_checksum(arrays)},
    }


def write_policy(out: str | pathlib.Path, actor: Any, config: dict, info: dict) -> pathlib.Path:
    """The policy file of the actors' flax parameters (stacked over agents), atomically, with
    ``config`` (the TrainConfig as a dict) and ``info`` (plain JSON data) in its metadata."""
    layers = actor_layers(actor)
    arrays = {layer_key(j, i, part): arr for j, agent in enumerate(layers) for i, (w, b) in enumerate(agent)
              for part, arr in (("kernel", w), ("bias", b))}
    meta = build_meta(layers, config, info, arrays)
    meta["checksum"]["meta"] = meta_checksum(meta)
    out = pathlib.Path(out)
    with atomic_path(out) as tmp, open(tmp, "wb") as f:
        np.savez(f, meta=np.array(json.dumps(meta)), **arrays)
    return out


def export_npz(source: str | pathlib.Path, out: str | pathlib.Path) -> pathlib.Path:
    """Copy the policy of ``source`` (a run directory or a policy file) to ``out``, after
    checking it in full (format, shapes, checksums)."""
    from mjx_grasp.rundir import load_trained, resolve_policy

    load_trained(source)
    return atomic_write(out, resolve_policy(source).read_bytes())


def actor_params(policy: Policy) -> dict:
    """The flax parameters of the actors (stacked over agents) from a loaded policy."""
    n_layers = len(policy.layers[0])
    return {"params": {f"Dense_{i}": {"kernel": np.stack([agent[i][0] for agent in policy.layers]),
                                      "bias": np.stack([agent[i][1] for agent in policy.layers])}
                       for i in range(n_layers)}}


def export_onnx(source: str | pathlib.Path, out: str | pathlib.Path) -> pathlib.Path:
    """One ONNX model with both actors: inputs obs_arm1 / obs_arm2 (batch, the policy's
    observation size: 22, or 25 on a moving belt), outputs action_arm1 / action_arm2 (batch, 6)."""
    from onnx import TensorProto, helper, numpy_helper

    from mjx_grasp.rundir import load_trained

    layers = load_trained(source)[0].layers
    nodes, inits, inputs, outputs = [], [], [], []
    for j, agent in enumerate(layers):
        x = f"obs_arm{j + 1}"
        inputs.append(helper.make_tensor_value_info(x, TensorProto.FLOAT, ["batch", agent[0][0].shape[0]]))
        for i, (w, b) in enumerate(agent):
            wn, bn, y = f"a{j}_w{i}", f"a{j}_b{i}", f"a{j}_h{i}"
            inits += [numpy_helper.from_array(w, wn), numpy_helper.from_array(b, bn)]
            nodes.append(helper.make_node("Gemm", [x, wn, bn], [y + "_lin"]))
            act = "Tanh" if i == len(agent) - 1 else "Relu"
            out_name = f"action_arm{j + 1}" if i == len(agent) - 1 else y
            nodes.append(helper.make_node(act, [y + "_lin"], [out_name]))
            x = out_name
        outputs.append(helper.make_tensor_value_info(x, TensorProto.FLOAT, ["batch", ACT_SIZE]))
    graph = helper.make_graph(nodes, "mjx_grasp_actors", inputs, outputs, inits)
    # IR version 10 (ONNX 1.16) so that older runtimes on robot controllers can read it too
    model = helper.make_model(graph, opset_imports=[helper.make_opsetid("", 17)], producer_name="mjx-grasp", ir_version=10)
    onnx_checker().check_model(model)
    return atomic_write(out, model.SerializeToString())


def onnx_checker() -> Any:
    """onnx's model checker; an ExportError saying how to install onnx if it is missing."""
    try:
        import onnx
    except ImportError:
        raise ExportError("ONNX export needs the onnx package: pip install -e '.[export]'") from None
    return onnx.checker
