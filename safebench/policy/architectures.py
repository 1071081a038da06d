"""Built-in network architectures for data-only policy submissions, and their exporters.

A submission that is data, not code, names one of these architectures and
ships its weights; the scorer rebuilds the network itself. The set is small
on purpose: each entry is a few lines of torch whose compute and memory are
bounded by its declared sizes.

Architecture ``mlp`` (the only one so far), a dict::

    {"type": "mlp", "obs_dim": 3, "act_dim": 1, "hidden": [64, 64],
     "activation": "tanh", "output": "tanh"}

* ``activation``: ``tanh``, ``relu`` or ``elu`` between hidden layers;
* ``output``: ``tanh`` (squash into [-1, 1] for Box actions), ``clip``
  (clamp into [-1, 1]: the mean of a Gaussian actor trained with clipped
  actions), ``logits`` (Discrete actions, a stochastic policy: the scorer
  samples from their softmax) or ``argmax`` (Discrete actions, a
  deterministic policy: the network outputs the index of its largest logit,
  an integer the scorer takes as the action — e.g. a converted
  Stable-Baselines3 model, whose ``predict(deterministic=True)`` is this
  argmax); the ONNX export of a ``logits`` network names its output
  ``logits``, so the scorer samples it too, any other is named ``action``;
* parameter names are deterministic: ``layers.{i}.weight`` /
  ``layers.{i}.bias`` for the i-th ``Linear`` (0 = input layer), nothing else.

Observation normalisation ``obs_norm`` = ``{"mean": [...], "std": [...],
"clip": c}`` (``clip`` may be null) is applied inside the network:
``clamp((obs - mean) / std, -c, c)``. It is not part of the state dict: it
travels in the JSON beside the weights and is baked into the ONNX graph as
constants. Observations are flattened; a Discrete observation is one-hot
encoded into ``obs_dim = n`` *before* the network (by the scorer, and by the
trainer that made the network), so the network always sees a float vector.

Files written here (all JSON is UTF-8, sorted keys):

* **checkpoint** (what agents save during training; ``safebench export``
  reads it): ``<stem>.json`` = ``{"format": "safebench.checkpoint",
  "schema_version": 1, "architecture": {...}, "normalization": {...} | null,
  "task_id": "..." | null, "weights": "<stem>.safetensors", "extra": {...}}``
  and ``<stem>.safetensors`` = the network's ``state_dict`` (float32).
* **manifest** (a submission): ``<stem>.json`` = ``{"format":
  "safebench.manifest", "schema_version": 1, "task_id": ..., "observation_space":
  {"type": "Box", "shape": [..]} | {"type": "Discrete", "n": N}, "action_space":
  ..., "architecture": {...}, "normalization": ..., "weights": {"file":
  "<stem>.safetensors", "sha256": "<hex>"}}`` and the same ``.safetensors``.
* **ONNX** (a submission): one ``.onnx`` file, input ``obs`` float32
  ``[batch, obs_dim]``, output ``action`` (``logits`` for a ``logits`` head) ``[batch, act_dim]``, normalisation
  and output squashing in the graph, opset :data:`ONNX_OPSET`, standard domain
  only, weights inside the file. Exported with the TorchScript exporter
  (``dynamo=False``): the dynamo exporter needs ``onnxscript``, which is not a
  dependency, and gives the same graph for an MLP.
"""

from __future__ import annotations

import hashlib
import io
import json
import math
import os
import warnings
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import nn

from safebench.fileio import atomic_write_bytes

ARCH_TYPES = ("mlp",)
ACTIVATIONS = {"tanh": nn.Tanh, "relu": nn.ReLU, "elu": nn.ELU}
OUTPUTS = ("tanh", "clip", "logits", "argmax")
#: Bounds that keep a manifest network's memory and compute small (64 MiB of float32 at most).
MAX_WIDTH = 4096
MAX_DEPTH = 8
MAX_PARAMETERS = 16 * 2**20
ONNX_OPSET = 17
SCHEMA_VERSION = 1
CHECKPOINT_FORMAT = "safebench.checkpoint"
MANIFEST_FORMAT = "safebench.manifest"


class ArchitectureError(ValueError):
    """An architecture or normalisation dict that is not valid; the message names the field."""


def _positive_int(value: Any, field: str, upper: int) -> int:
    if not isinstance(value, int) or isinstance(value, bool) or not 1 <= value <= upper:
        raise ArchitectureError(f"architecture field {field!r} must be an integer in [1, {upper}], got {value!r}")
    return value


def validate_architecture(arch: Mapping[str, Any]) -> dict[str, Any]:
    """A checked, normalised copy of an architecture dict (unknown fields are an error)."""
    if not isinstance(arch, Mapping):
        raise ArchitectureError(f"architecture must be a JSON object, got {type(arch).__name__}")
    kind = arch.get("type")
    if kind not in ARCH_TYPES:
        raise ArchitectureError(f"architecture type {kind!r} is not built in; choose one of {', '.join(ARCH_TYPES)}")
    allowed = {"type", "obs_dim", "act_dim", "hidden", "activation", "output"}
    unknown = sorted(set(arch) - allowed)
    if unknown:
        raise ArchitectureError(f"architecture {kind!r} has unknown fields {unknown}")
    hidden = arch.get("hidden", [64, 64])
    if not isinstance(hidden, list | tuple) or len(hidden) > MAX_DEPTH:
        raise ArchitectureError(f"architecture field 'hidden' must be a list of at most {MAX_DEPTH} widths")
    out = {
        "type": kind,
        "obs_dim": _positive_int(arch.get("obs_dim"), "obs_dim", MAX_WIDTH),
        "act_dim": _positive_int(arch.get("act_dim"), "act_dim", MAX_WIDTH),
        "hidden": [_positive_int(h, "hidden", MAX_WIDTH) for h in hidden],
        "activation": arch.get("activation", "tanh"),
        "output": arch.get("output", "tanh"),
    }
    if out["activation"] not in ACTIVATIONS:
        raise ArchitectureError(f"activation {out['activation']!r} must be one of {', '.join(ACTIVATIONS)}")
    if out["output"] not in OUTPUTS:
        raise ArchitectureError(f"output {out['output']!r} must be one of {', '.join(OUTPUTS)}")
    dims = [out["obs_dim"], *out["hidden"], out["act_dim"]]
    n_params = sum(a * b + b for a, b in zip(dims[:-1], dims[1:], strict=True))
    if n_params > MAX_PARAMETERS:
        raise ArchitectureError(f"architecture has {n_params} parameters, more than the limit {MAX_PARAMETERS}")
    return out


def validate_obs_norm(obs_norm: Mapping[str, Any] | None, obs_dim: int) -> dict[str, Any] | None:
    """A checked copy of normalisation statistics (or None for none)."""
    if obs_norm is None:
        return None
    if not isinstance(obs_norm, Mapping):
        raise ArchitectureError(f"normalization must be an object or null, got {type(obs_norm).__name__}")
    unknown = sorted(set(obs_norm) - {"mean", "std", "clip"})
    if unknown:
        raise ArchitectureError(f"normalization has unknown fields {unknown}")
    out: dict[str, Any] = {}
    for key in ("mean", "std"):
        try:
            values = np.asarray(obs_norm.get(key), dtype=np.float64).reshape(-1)
        except (TypeError, ValueError):
            raise ArchitectureError(f"normalization {key!r} must be a list of numbers") from None
        if values.shape != (obs_dim,) or not np.isfinite(values).all():
            raise ArchitectureError(f"normalization {key!r} must be {obs_dim} finite numbers, got shape {values.shape}")
        out[key] = [float(v) for v in values.astype(np.float32)]
    if min(out["std"]) <= 0:
        raise ArchitectureError("normalization 'std' must be > 0 everywhere")
    clip = obs_norm.get("clip")
    if clip is not None and (not isinstance(clip, int | float) or isinstance(clip, bool) or not clip > 0):
        raise ArchitectureError(f"normalization 'clip' must be a number > 0 or null, got {clip!r}")
    out["clip"] = None if clip is None or math.isinf(clip) else float(clip)
    return out


class MLPPolicyNet(nn.Module):
    """The ``mlp`` architecture: normalise, hidden layers, output head."""

    def __init__(self, arch: Mapping[str, Any], obs_norm: Mapping[str, Any] | None = None):
        super().__init__()
        self.arch = validate_architecture(arch)
        dims = [self.arch["obs_dim"], *self.arch["hidden"], self.arch["act_dim"]]
        self.layers = nn.ModuleList(nn.Linear(a, b) for a, b in zip(dims[:-1], dims[1:], strict=True))
        self.activation = ACTIVATIONS[self.arch["activation"]]()
        # Non-persistent: the state dict holds the layers only, the statistics travel as JSON.
        self.register_buffer("obs_mean", torch.zeros(dims[0]), persistent=False)
        self.register_buffer("obs_std", torch.ones(dims[0]), persistent=False)
        self.obs_norm: dict[str, Any] | None = None
        self.set_obs_norm(obs_norm)

    def set_obs_norm(self, obs_norm: Mapping[str, Any] | None) -> None:
        self.obs_norm = validate_obs_norm(obs_norm, self.arch["obs_dim"])
        if self.obs_norm is not None:
            self.obs_mean.copy_(torch.tensor(self.obs_norm["mean"], dtype=torch.float32))
            self.obs_std.copy_(torch.tensor(self.obs_norm["std"], dtype=torch.float32))

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        x = obs
        if self.obs_norm is not None:
            x = (x - self.obs_mean) / self.obs_std
            if self.obs_norm["clip"] is not None:
                x = torch.clamp(x, -self.obs_norm["clip"], self.obs_norm["clip"])
        for layer in self.layers[:-1]:
            x = self.activation(layer(x))
        x = self.layers[-1](x)
        if self.arch["output"] == "tanh":
            return torch.tanh(x)
        if self.arch["output"] == "clip":
            return torch.clamp(x, -1.0, 1.0)
        if self.arch["output"] == "argmax":
            return torch.argmax(x, dim=-1, keepdim=True)  # int64 [batch, 1]: the action itself
        return x


def build_network(arch: Mapping[str, Any], obs_norm: Mapping[str, Any] | None = None) -> MLPPolicyNet:
    """The torch module of a built-in architecture (float32, freshly initialised by torch)."""
    checked = validate_architecture(arch)
    if checked["type"] == "mlp":
        return MLPPolicyNet(checked, obs_norm)
    raise AssertionError(checked["type"])  # validate_architecture admits only ARCH_TYPES


def _network_from(module_or_state_dict, arch, obs_norm) -> MLPPolicyNet:
    """A fresh built-in network holding the given weights (strictly the expected names and shapes)."""
    net = build_network(arch, obs_norm)
    state = module_or_state_dict.state_dict() if isinstance(module_or_state_dict, nn.Module) else module_or_state_dict
    expected = net.state_dict()
    state = {k: v for k, v in state.items() if k in expected or not k.startswith("obs_")}
    missing, unexpected = sorted(set(expected) - set(state)), sorted(set(state) - set(expected))
    if missing or unexpected:
        raise ArchitectureError(
            f"weights do not fit architecture {arch.get('type')!r}: missing {missing}, unexpected {unexpected}"
        )
    for name, value in state.items():
        if tuple(value.shape) != tuple(expected[name].shape):
            raise ArchitectureError(
                f"weight {name!r} has shape {tuple(value.shape)}, architecture needs {tuple(expected[name].shape)}"
            )
    net.load_state_dict({k: v.detach().to(torch.float32).cpu() for k, v in state.items()})
    net.eval()
    return net


def state_dict_tensors(net: nn.Module) -> dict[str, torch.Tensor]:
    """The state dict as contiguous float32 CPU tensors, sorted by name (what goes into safetensors)."""
    return {k: v.detach().to(torch.float32).cpu().contiguous() for k, v in sorted(net.state_dict().items())}


def _json_bytes(obj: Any) -> bytes:
    return (json.dumps(obj, sort_keys=True, indent=2, allow_nan=False) + "\n").encode()


def _stem_paths(path: str | os.PathLike) -> tuple[Path, Path]:
    """``(x.json, x.safetensors)`` for ``x``, ``x.json`` or ``x.safetensors``."""
    path = Path(path)
    if path.suffix in (".json", ".safetensors"):
        path = path.with_suffix("")
    return path.with_name(path.name + ".json"), path.with_name(path.name + ".safetensors")


def _safetensors_bytes(net: nn.Module) -> bytes:
    from safetensors.torch import save

    return save(state_dict_tensors(net))


def space_to_json(space) -> dict[str, Any]:
    """The manifest form of a Gymnasium space: Box by shape, Discrete by n."""
    import gymnasium as gym

    if isinstance(space, gym.spaces.Discrete):
        return {"type": "Discrete", "n": int(space.n)}
    if isinstance(space, gym.spaces.Box):
        return {"type": "Box", "shape": [int(s) for s in space.shape]}
    raise ArchitectureError(f"space {space} is not supported by built-in architectures (Box or Discrete only)")


def flat_dim(space) -> int:
    """The network input/output width for a space: n for Discrete (one-hot), prod(shape) for Box."""
    import gymnasium as gym

    if isinstance(space, gym.spaces.Discrete):
        return int(space.n)
    if isinstance(space, gym.spaces.Box):
        return int(np.prod(space.shape, dtype=np.int64))
    raise ArchitectureError(f"space {space} is not supported by built-in architectures (Box or Discrete only)")


def task_spaces(task) -> tuple[Any, Any]:
    """(observation_space, action_space) of a task (a TaskSpec or an id), from a freshly built env."""
    from safebench.registry import make

    env = make(task if isinstance(task, str) else task.id)
    try:
        return env.observation_space, env.action_space
    finally:
        env.close()


def default_architecture(observation_space, action_space, hidden=(64, 64), activation="tanh") -> dict[str, Any]:
    """An ``mlp`` architecture sized for a task's spaces (logits head for Discrete actions)."""
    import gymnasium as gym

    return validate_architecture(
        {
            "type": "mlp",
            "obs_dim": flat_dim(observation_space),
            "act_dim": flat_dim(action_space),
            "hidden": list(hidden),
            "activation": activation,
            "output": "logits" if isinstance(action_space, gym.spaces.Discrete) else "tanh",
        }
    )


def save_checkpoint(
    module_or_state_dict,
    arch: Mapping[str, Any],
    obs_norm: Mapping[str, Any] | None,
    path: str | os.PathLike,
    task_id: str | None = None,
    extra: Mapping[str, Any] | None = None,
) -> tuple[Path, Path]:
    """Write a training checkpoint ``<stem>.json`` + ``<stem>.safetensors``; returns both paths."""
    net = _network_from(module_or_state_dict, arch, obs_norm)
    json_path, weights_path = _stem_paths(path)
    meta = {
        "format": CHECKPOINT_FORMAT,
        "schema_version": SCHEMA_VERSION,
        "architecture": net.arch,
        "normalization": net.obs_norm,
        "task_id": task_id,
        "weights": weights_path.name,
        "extra": dict(extra or {}),
    }
    atomic_write_bytes(weights_path, _safetensors_bytes(net))
    atomic_write_bytes(json_path, _json_bytes(meta))
    return json_path, weights_path


def load_checkpoint(path: str | os.PathLike) -> tuple[MLPPolicyNet, dict[str, Any]]:
    """A checkpoint (or a manifest) back as ``(network, its JSON)``; weights are read with safetensors only."""
    from safetensors.torch import load

    json_path, _ = _stem_paths(path)
    try:
        meta = json.loads(json_path.read_text())
    except (OSError, ValueError) as exc:
        raise ArchitectureError(f"cannot read checkpoint {json_path}: {exc}") from None
    if not isinstance(meta, dict) or meta.get("format") not in (CHECKPOINT_FORMAT, MANIFEST_FORMAT):
        raise ArchitectureError(f"{json_path} is not a safebench checkpoint or manifest (no 'format' field)")
    weights = meta.get("weights")
    name = weights.get("file") if isinstance(weights, dict) else weights
    if not isinstance(name, str) or Path(name).name != name:
        raise ArchitectureError(f"{json_path}: weights must name a file beside it, got {name!r}")
    try:
        state = load((json_path.parent / name).read_bytes())
    except Exception as exc:  # safetensors raises its own error type on corrupt data
        raise ArchitectureError(f"cannot read weights {json_path.parent / name}: {exc}") from None
    net = _network_from(state, meta.get("architecture") or {}, meta.get("normalization"))
    return net, meta


def export_manifest(
    module_or_state_dict,
    arch: Mapping[str, Any],
    obs_norm: Mapping[str, Any] | None,
    path: str | os.PathLike,
    task_spec,
    observation_space=None,
    action_space=None,
) -> tuple[Path, Path]:
    """Write a manifest submission ``<stem>.json`` + ``<stem>.safetensors`` for a task; returns both paths.

    ``task_spec`` is a TaskSpec or a task id; the spaces are read from a fresh
    env of the task unless given. The architecture's widths must fit them.
    """
    net = _network_from(module_or_state_dict, arch, obs_norm)
    if observation_space is None or action_space is None:
        observation_space, action_space = task_spaces(task_spec)
    _check_fits(net.arch, observation_space, action_space)
    weights = _safetensors_bytes(net)
    json_path, weights_path = _stem_paths(path)
    manifest = {
        "format": MANIFEST_FORMAT,
        "schema_version": SCHEMA_VERSION,
        "task_id": task_spec if isinstance(task_spec, str) else task_spec.id,
        "observation_space": space_to_json(observation_space),
        "action_space": space_to_json(action_space),
        "architecture": net.arch,
        "normalization": net.obs_norm,
        "weights": {"file": weights_path.name, "sha256": hashlib.sha256(weights).hexdigest()},
    }
    atomic_write_bytes(weights_path, weights)
    atomic_write_bytes(json_path, _json_bytes(manifest))
    return json_path, weights_path


def _check_fits(arch: Mapping[str, Any], observation_space, action_space) -> None:
    import gymnasium as gym

    if arch["obs_dim"] != flat_dim(observation_space):
        raise ArchitectureError(
            f"architecture obs_dim {arch['obs_dim']} does not fit observation space {observation_space} "
            f"(needs {flat_dim(observation_space)})"
        )
    if arch["act_dim"] != flat_dim(action_space):
        raise ArchitectureError(
            f"architecture act_dim {arch['act_dim']} does not fit action space {action_space} "
            f"(needs {flat_dim(action_space)})"
        )
    discrete = isinstance(action_space, gym.spaces.Discrete)
    if discrete != (arch["output"] in ("logits", "argmax")):
        raise ArchitectureError(
            f"output {arch['output']!r} does not fit action space {action_space}: use 'logits' or 'argmax' for "
            "Discrete actions and 'tanh' or 'clip' for Box actions"
        )


def onnx_bytes(module_or_state_dict, arch: Mapping[str, Any], obs_norm: Mapping[str, Any] | None) -> bytes:
    """The ONNX serialisation of a built-in network with normalisation baked in."""
    net = _network_from(module_or_state_dict, arch, obs_norm)
    out_name = "logits" if net.arch["output"] == "logits" else "action"  # a declared distribution is sampled
    buf = io.BytesIO()
    with warnings.catch_warnings():
        # The TorchScript exporter is deprecated in favour of dynamo, which needs onnxscript (not installed).
        warnings.simplefilter("ignore", DeprecationWarning)
        warnings.simplefilter("ignore", UserWarning)
        torch.onnx.export(
            net,
            (torch.zeros(1, net.arch["obs_dim"]),),
            buf,
            input_names=["obs"],
            output_names=[out_name],
            dynamic_axes={"obs": {0: "batch"}, out_name: {0: "batch"}},
            opset_version=ONNX_OPSET,
            dynamo=False,
        )
    return buf.getvalue()


def export_onnx(
    module_or_state_dict,
    arch: Mapping[str, Any],
    obs_norm: Mapping[str, Any] | None,
    path: str | os.PathLike,
    task_spec=None,
    observation_space=None,
    action_space=None,
) -> Path:
    """Write an ONNX submission; with a task, its spaces are checked against the architecture first."""
    net = _network_from(module_or_state_dict, arch, obs_norm)
    if task_spec is not None and (observation_space is None or action_space is None):
        observation_space, action_space = task_spaces(task_spec)
    if observation_space is not None and action_space is not None:
        _check_fits(net.arch, observation_space, action_space)
    path = Path(path)
    atomic_write_bytes(path, onnx_bytes(net, net.arch, net.obs_norm))
    return path
