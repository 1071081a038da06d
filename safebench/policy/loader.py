"""Loading a submitted policy: which formats are accepted, and what is refused and why.

:func:`load_policy` turns a path (or a built-in name, or a ``module:factory``
entry point) into a :class:`LoadedPolicy` for one task. Accepted by default,
because they are data and run no code of the submitter's:

* **ONNX** (``.onnx``): read as bytes and parsed with ``onnx`` from those
  bytes (external data is never followed); refused unless every opset and
  every node is in the standard domain (``""`` / ``ai.onnx``; ``ai.onnx.ml``
  is refused too: no built-in policy needs trees or classifiers, and each
  admitted domain is more kernel code facing the file), there are no
  model-local functions, no control flow (``If``/``Loop``/``Scan`` or any
  subgraph) and no random ops (evaluation must be deterministic), and every
  tensor shape is static once the batch is fixed at 1, with at most
  :data:`MAX_ONNX_ELEMENTS` intermediate elements in all, at most
  :data:`MAX_ONNX_NODES` nodes, and at most :data:`MAX_ONNX_FLOPS` operations
  per step by the static bound of :mod:`safebench.policy.onnx_cost`. Memory
  and compute per step are then bounded before the graph ever runs. Every
  tensor (initializers, attributes, sparse ones and their indices included)
  is checked for external data, and training graphs are refused. The graph
  takes ``obs`` ``[batch, obs_dim]`` float32 (batch 1 or symbolic; a 1-D
  input is accepted too) and its output named ``action`` (else ``logits``,
  else ``probs``, else its first output) is the action. It runs in-process on onnxruntime's CPU provider
  with one intra-op and one inter-op thread.
* **manifest** (``.json`` + ``.safetensors``): see
  :mod:`safebench.policy.architectures` for the layout. The manifest's
  spaces must equal the task's; the weights file must sit beside it, and its
  sha256 must match the manifest *before* it is parsed (by safetensors, which
  cannot run code); the tensors must have exactly the architecture's names
  and shapes. The manifest's JSON nests at most 64 levels.

Every file is opened with :func:`safebench.policy.files.safe_read`: only a
regular file (no FIFO, device or folder; the weights must resolve inside the
manifest's folder), size-capped before the read.
* **built-ins**: ``random``, ``zero``, ``scripted`` (:mod:`safebench.policy.base`).
* **trusted Python** ``path/to/file.py:factory`` or ``package.module:factory``,
  only with ``trust_code=True``, in the sandbox (:mod:`safebench.policy.sandbox`).

Refused with :class:`PolicyRefused` (one line): pickle-based files by suffix
(``.pt .pth .pkl .pickle .joblib .ckpt .npy .npz``, SB3 ``.zip``) and by
content (a pickle protocol-2+ header ``0x80 0x02..0x05``, or any zip archive:
PyTorch and SB3 checkpoints are zips holding ``data.pkl``). Nothing here ever
unpickles: even ``torch.load(weights_only=True)`` is not used.

Observation and action conventions for both data formats: the observation is
flattened to float32; a Discrete observation is one-hot encoded (``obs_dim =
n``); Box actions are reshaped to the action space's shape. A Discrete
action is the output itself if that is a single integer; an output vector
of ``n`` scores is **sampled** with the episode's generator
(:mod:`safebench.policy.sampling`) only where it declares itself a
distribution: an ONNX output named ``logits`` (softmax, then sample) or
``probs`` (sampled as given), or a manifest whose architecture has
``"output": "logits"``. Any other vector (an ONNX output named ``action``,
a manifest with ``"output": "argmax"``) is read as its argmax, so a
deterministic submission stays deterministic. Composites, policy tables
and shield files (:mod:`safebench.policy.composite`,
:mod:`safebench.policy.table`, :mod:`safebench.shield.files`) are ``.json``
files told apart by their
``"kind"`` field. The *policy hash* recorded with every result is the sha256 of the
submitted bytes (ONNX file; manifest bytes then weights bytes; trusted code:
the source file and the factory name), or of ``builtin:<name>``.
"""

from __future__ import annotations

import hashlib
import logging
import os
import re
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np

from safebench.policy import onnx_cost
from safebench.policy.errors import PolicyRefused
from safebench.policy.files import safe_head, safe_json, safe_read
from safebench.policy.sampling import fallback_rng, reset_policy, sample_categorical, sample_logits
from safebench.policy.sandbox import SandboxedPolicy, SandboxLimits

logger = logging.getLogger(__name__)

MAX_ONNX_BYTES = 256 * 2**20
MAX_MANIFEST_BYTES = 1 * 2**20
MAX_WEIGHTS_BYTES = 128 * 2**20
MAX_ONNX_ELEMENTS = 16 * 2**20
MAX_ONNX_NODES = 4096
#: Arithmetic one step may cost (multiply-adds counted as 2), from the graph's static shapes (onnx_cost.py).
MAX_ONNX_FLOPS = 200_000_000
PICKLE_SUFFIXES = (".pt", ".pth", ".pkl", ".pickle", ".joblib", ".ckpt", ".npy", ".npz", ".zip", ".bin")
STANDARD_DOMAINS = ("", "ai.onnx")
#: Ops whose behaviour is not a fixed function of the input (random) or that carry subgraphs (control flow).
REFUSED_ONNX_OPS = {
    "If",
    "Loop",
    "Scan",
    "SequenceMap",
    "RandomNormal",
    "RandomNormalLike",
    "RandomUniform",
    "RandomUniformLike",
    "Multinomial",
    "Bernoulli",
    "Dropout",
}
_ENTRY_POINT_RE = re.compile(r"^(?P<module>[^:]+):(?P<attr>[A-Za-z_][\w.]*)$")


class LoadedPolicy:
    """A policy plus what the record says about it: ``name``, ``hash``, ``format``, ``info``."""

    def __init__(self, policy, *, name: str, hash: str, format: str, info: dict[str, Any] | None = None):
        self.policy, self.name, self.hash, self.format = policy, name, hash, format
        self.info = dict(info or {})

    def reset(self, rng: np.random.Generator | None = None) -> None:
        reset_policy(self.policy, rng)

    def act(self, obs):
        return self.policy.act(obs)

    def close(self) -> None:
        close = getattr(self.policy, "close", None)
        if callable(close):
            close()

    def record_entry(self, agent: str | None = None) -> dict[str, Any]:
        return {"name": self.name, "hash": self.hash, "format": self.format, "agent": agent}


# --------------------------------------------------------------------------- observation / action coding


#: How a Discrete action is read from an output vector: sampled from a declared distribution, else argmax.
DISCRETE_HEADS = ("logits", "probs", "argmax")


class _Codec:
    """The data formats' observation encoding and action decoding (see the module docstring).

    ``head`` (Discrete actions): ``logits`` (sample from their softmax), ``probs`` (sample from the
    vector, which must be non-negative with a positive sum) or ``argmax`` (deterministic).
    """

    def __init__(self, observation_space, action_space, head: str = "argmax"):
        if head not in DISCRETE_HEADS:
            raise ValueError(f"head must be one of {DISCRETE_HEADS}, got {head!r}")
        self.observation_space, self.action_space, self.head = observation_space, action_space, head
        self.discrete_obs = isinstance(observation_space, gym.spaces.Discrete)
        self.discrete_act = isinstance(action_space, gym.spaces.Discrete)
        self.rng = fallback_rng()

    def encode(self, obs) -> np.ndarray:
        if self.discrete_obs:
            x = np.zeros((1, self.observation_space.n), dtype=np.float32)
            x[0, int(obs) - int(self.observation_space.start)] = 1.0
            return x
        return np.asarray(obs, dtype=np.float32).reshape(1, -1)

    def decode(self, out: np.ndarray):
        out = np.asarray(out)
        if self.discrete_act:
            if out.size == 1 and out.dtype.kind in "iu":
                return int(out.reshape(()))
            flat = out.reshape(-1)
            if flat.size != self.action_space.n or not np.isfinite(flat).all():
                return flat  # the evaluator records this as an invalid action
            start = int(self.action_space.start)
            if self.head == "logits":
                return sample_logits(flat, self.rng) + start
            if self.head == "probs":
                if (flat < 0).any() or not flat.sum() > 0:
                    return flat  # not a distribution: an invalid action
                return sample_categorical(flat.astype(np.float64), self.rng) + start
            return int(np.argmax(flat)) + start
        flat = out.reshape(-1)
        if flat.size == int(np.prod(self.action_space.shape)):
            return flat.reshape(self.action_space.shape)
        return out[0] if out.ndim >= 2 and out.shape[0] == 1 else out


def _space_dims(space) -> int:
    if isinstance(space, gym.spaces.Discrete):
        return int(space.n)
    if isinstance(space, gym.spaces.Box):
        return int(np.prod(space.shape, dtype=np.int64))
    raise PolicyRefused(f"space {space} is not supported by the data formats (Box or Discrete only)")


# --------------------------------------------------------------------------- refusals by content


def _refuse_pickle_like(path: Path, head: bytes) -> None:
    if path.suffix.lower() in PICKLE_SUFFIXES:
        raise PolicyRefused(
            f"{path}: {path.suffix} files are pickle-based and can run code when loaded; "
            "submit an ONNX file or a JSON manifest with .safetensors weights (see `safebench export`)"
        )
    if len(head) >= 2 and head[0] == 0x80 and 2 <= head[1] <= 5:
        raise PolicyRefused(f"{path}: content is a Python pickle (protocol {head[1]}), which can run code; refused")
    if head.startswith(b"PK\x03\x04") or head.startswith(b"PK\x05\x06"):
        raise PolicyRefused(
            f"{path}: content is a zip archive (PyTorch / SB3 checkpoints are zips of pickles); refused"
        )


def _read_limited(path: Path, limit: int, what: str, folder: Path | None = None) -> bytes:
    # Only a regular file, inside ``folder`` when given, size-capped before the read (see safebench.readers).
    return safe_read(path, folder, limit, what)


# --------------------------------------------------------------------------- ONNX


def _walk_graph(graph, path: Path):
    """Yield every node of a graph; refuse subgraphs and external tensors on the way."""
    import onnx

    def check_tensor(t, where: str) -> None:
        if t.data_location == onnx.TensorProto.EXTERNAL or len(t.external_data) > 0:
            raise PolicyRefused(f"{path}: tensor {t.name or where!r} uses external data; embed the weights in the file")

    def check_sparse(st, where: str) -> None:
        # Both parts of a sparse tensor are tensors of their own, each of which may point at external data.
        check_tensor(st.values, where)
        check_tensor(st.indices, where)

    for t in graph.initializer:
        check_tensor(t, "initializer")
    for st in graph.sparse_initializer:
        check_sparse(st, "sparse initializer")
    for node in graph.node:
        where = node.name or node.op_type
        for attr in node.attribute:
            # Fields are checked whatever ``attr.type`` claims: onnxruntime may read a field the type does not name.
            if (
                attr.type in (onnx.AttributeProto.GRAPH, onnx.AttributeProto.GRAPHS)
                or attr.HasField("g")
                or attr.graphs
            ):
                raise PolicyRefused(f"{path}: node {where!r} has a subgraph; control flow is refused")
            if attr.HasField("t"):
                check_tensor(attr.t, where)
            for t in attr.tensors:
                check_tensor(t, where)
            if attr.HasField("sparse_tensor"):
                check_sparse(attr.sparse_tensor, where)
            for st in attr.sparse_tensors:
                check_sparse(st, where)
        yield node


def _static_size_check(model, path: Path) -> list[int]:
    """Refuse a graph whose shapes are not static with batch 1, or whose tensors are too large in total.

    Returns the shape of the action output (:func:`_action_output`) with batch 1.
    """
    import onnx

    fixed = onnx.ModelProto()
    fixed.CopyFrom(model)
    inp = fixed.graph.input[0]
    for dim in inp.type.tensor_type.shape.dim[:-1]:
        dim.Clear()
        dim.dim_value = 1
    try:
        inferred = onnx.shape_inference.infer_shapes(fixed, check_type=True, strict_mode=True, data_prop=True)
    except Exception as exc:
        raise PolicyRefused(f"{path}: ONNX shape inference failed: {str(exc).splitlines()[0][:200]}") from None
    total = 0
    values = list(inferred.graph.value_info) + list(inferred.graph.output)
    for vi in values:
        tt = vi.type.tensor_type
        if not vi.type.HasField("tensor_type") or not tt.HasField("shape"):
            raise PolicyRefused(
                f"{path}: ONNX value {vi.name!r} has no static shape; only static-shape graphs are accepted"
            )
        dims = [d.dim_value if d.HasField("dim_value") else -1 for d in tt.shape.dim]
        if any(d < 0 for d in dims):
            raise PolicyRefused(
                f"{path}: ONNX value {vi.name!r} has a dynamic shape {dims} with batch 1; only static-shape graphs are accepted"
            )
        total += int(np.prod(dims, dtype=np.int64))
    if total > MAX_ONNX_ELEMENTS:
        raise PolicyRefused(f"{path}: ONNX graph computes {total} intermediate elements, more than {MAX_ONNX_ELEMENTS}")
    try:
        flops, worst = onnx_cost.step_flops(inferred)
    except onnx_cost.UnmodelledOp as exc:
        raise PolicyRefused(f"{path}: {exc}; only ops with a known cost per step are accepted") from None
    if flops > MAX_ONNX_FLOPS:
        raise PolicyRefused(
            f"{path}: one step of the ONNX graph costs up to {flops:.3g} operations (costliest node {worst!r}), "
            f"more than the {MAX_ONNX_FLOPS:.3g} a step may cost"
        )
    out = inferred.graph.output[_action_output([o.name for o in inferred.graph.output])].type.tensor_type.shape.dim
    return [d.dim_value for d in out]


def _action_output(names: list[str]) -> int:
    """Index of the output named ``action``, else ``logits``, else ``probs``, else of the first output."""
    for name in ("action", "logits", "probs"):
        if name in names:
            return names.index(name)
    return 0


def _onnx_head(name: str) -> str:
    """How a Discrete action is read from the ONNX output ``name``: a declared distribution is sampled."""
    return name if name in ("logits", "probs") else "argmax"


class OnnxPolicy:
    """An ONNX graph on onnxruntime's CPU provider, one thread."""

    def __init__(self, session, codec: _Codec):
        self.session, self.codec = session, codec
        inp = session.get_inputs()[0]
        self.input_name, self.rank = inp.name, len(inp.shape)
        outputs = [o.name for o in session.get_outputs()]
        self.output_name = outputs[_action_output(outputs)]
        codec.head = _onnx_head(self.output_name)

    def reset(self, rng: np.random.Generator | None = None) -> None:
        if rng is not None:
            self.codec.rng = rng

    def act(self, obs):
        x = self.codec.encode(obs)
        if self.rank == 1:
            x = x[0]
        out = self.session.run([self.output_name], {self.input_name: x})[0]
        return self.codec.decode(out)


def load_onnx(path: str | os.PathLike, observation_space, action_space, data: bytes | None = None) -> LoadedPolicy:
    """Check an ONNX submission (see the module docstring) and wrap it as a policy."""
    import onnx
    import onnxruntime as ort

    path = Path(path)
    if data is None:
        data = _read_limited(path, MAX_ONNX_BYTES, "ONNX file")
    _refuse_pickle_like(path, data[:8])
    try:
        model = onnx.load_model_from_string(data)
    except Exception as exc:
        raise PolicyRefused(f"{path}: not a readable ONNX model ({str(exc).splitlines()[0][:200]})") from None
    if not model.graph.node:
        raise PolicyRefused(f"{path}: not an ONNX model (empty graph)")
    for opset in model.opset_import:
        if opset.domain not in STANDARD_DOMAINS:
            raise PolicyRefused(f"{path}: opset domain {opset.domain!r} is not the standard ONNX domain; refused")
    if len(model.training_info) > 0:
        raise PolicyRefused(
            f"{path}: the model carries training graphs (training_info); submit the inference graph only"
        )
    if len(model.graph.node) > MAX_ONNX_NODES:
        raise PolicyRefused(f"{path}: the graph has {len(model.graph.node)} nodes, more than {MAX_ONNX_NODES}")
    if len(model.functions) > 0:
        raise PolicyRefused(f"{path}: model-local functions ({model.functions[0].name!r}) are refused; inline them")
    for node in _walk_graph(model.graph, path):
        if node.domain not in STANDARD_DOMAINS:
            raise PolicyRefused(
                f"{path}: node {node.name or node.op_type!r} uses custom domain {node.domain!r} (op {node.op_type}); "
                "only standard-domain ops are accepted"
            )
        if node.op_type in REFUSED_ONNX_OPS:
            raise PolicyRefused(
                f"{path}: op {node.op_type} (node {node.name!r}) is refused: control flow and random ops are not allowed"
            )
    try:
        onnx.checker.check_model(model)
    except Exception as exc:
        raise PolicyRefused(f"{path}: invalid ONNX model ({str(exc).splitlines()[0][:200]})") from None
    initializers = {t.name for t in model.graph.initializer}
    inputs = [i for i in model.graph.input if i.name not in initializers]
    if len(inputs) != 1:
        raise PolicyRefused(f"{path}: the graph must have exactly one input (the observation), has {len(inputs)}")
    obs_dim = _space_dims(observation_space)
    tt = inputs[0].type.tensor_type
    dims = [d.dim_value if d.HasField("dim_value") else None for d in tt.shape.dim]
    if tt.elem_type != onnx.TensorProto.FLOAT:
        raise PolicyRefused(f"{path}: the input {inputs[0].name!r} must be float32")
    if dims not in ([obs_dim], [None, obs_dim], [1, obs_dim]):
        raise PolicyRefused(
            f"{path}: input {inputs[0].name!r} has shape {dims}, the task's observation needs [batch, {obs_dim}] "
            f"({observation_space})"
        )
    out_dims = _static_size_check(model, path)
    act_dim = _space_dims(action_space)
    if int(np.prod(out_dims)) not in (act_dim,) + ((1,) if isinstance(action_space, gym.spaces.Discrete) else ()):
        raise PolicyRefused(
            f"{path}: output has shape {out_dims} with batch 1, the task's action needs {act_dim} values ({action_space})"
        )
    options = ort.SessionOptions()
    options.intra_op_num_threads = 1
    options.inter_op_num_threads = 1
    options.execution_mode = ort.ExecutionMode.ORT_SEQUENTIAL
    options.log_severity_level = 3
    try:
        session = ort.InferenceSession(data, sess_options=options, providers=["CPUExecutionProvider"])
    except Exception as exc:
        raise PolicyRefused(f"{path}: onnxruntime cannot load the model ({str(exc).splitlines()[0][:200]})") from None
    policy = OnnxPolicy(session, _Codec(observation_space, action_space))
    return LoadedPolicy(
        policy,
        name=path.stem,
        hash=hashlib.sha256(data).hexdigest(),
        format="onnx",
        info={"opset": [int(o.version) for o in model.opset_import], "bytes": len(data)},
    )


# --------------------------------------------------------------------------- manifest


class ManifestPolicy:
    """A built-in architecture with submitted weights, run by torch in the scorer (no submitted code)."""

    def __init__(self, net, codec: _Codec):
        self.net, self.codec = net, codec

    def reset(self, rng: np.random.Generator | None = None) -> None:
        if rng is not None:
            self.codec.rng = rng

    def act(self, obs):
        import torch

        with torch.no_grad():
            out = self.net(torch.from_numpy(self.codec.encode(obs))).numpy()
        return self.codec.decode(out)


def load_manifest(path: str | os.PathLike, observation_space, action_space) -> LoadedPolicy:
    """Check a JSON manifest and its safetensors weights (see the module docstring) and build the policy."""
    from safebench.policy import architectures as archs

    path = Path(path)
    raw = _read_limited(path, MAX_MANIFEST_BYTES, "manifest")
    _refuse_pickle_like(path, raw[:8])
    manifest = safe_json(raw, f"{path}: manifest")
    if not isinstance(manifest, dict) or manifest.get("format") != archs.MANIFEST_FORMAT:
        raise PolicyRefused(f'{path}: not a safebench manifest (needs "format": "{archs.MANIFEST_FORMAT}")')
    if manifest.get("schema_version") != archs.SCHEMA_VERSION:
        raise PolicyRefused(
            f"{path}: manifest schema_version {manifest.get('schema_version')!r} is not supported "
            f"(this suite reads {archs.SCHEMA_VERSION})"
        )
    for key, space in (("observation_space", observation_space), ("action_space", action_space)):
        expected = archs.space_to_json(space)
        if manifest.get(key) != expected:
            raise PolicyRefused(f"{path}: manifest {key} {manifest.get(key)} does not match the task's {expected}")
    try:
        arch = archs.validate_architecture(manifest.get("architecture"))
        norm = archs.validate_obs_norm(manifest.get("normalization"), arch["obs_dim"])
        archs._check_fits(arch, observation_space, action_space)
    except archs.ArchitectureError as exc:
        raise PolicyRefused(f"{path}: {exc}") from None
    weights = manifest.get("weights")
    if (
        not isinstance(weights, dict)
        or not isinstance(weights.get("file"), str)
        or not isinstance(weights.get("sha256"), str)
    ):
        raise PolicyRefused(f'{path}: manifest \'weights\' must be {{"file": name, "sha256": hex}}')
    name = weights["file"]
    if Path(name).name != name or name in ("", ".", "..") or not name.endswith(".safetensors"):
        raise PolicyRefused(f"{path}: weights file {name!r} must be a .safetensors file name beside the manifest")
    weights_path = path.parent / name
    blob = _read_limited(weights_path, MAX_WEIGHTS_BYTES, "weights file", folder=path.parent)
    digest = hashlib.sha256(blob).hexdigest()
    if digest != weights["sha256"].lower():
        raise PolicyRefused(
            f"{weights_path}: sha256 {digest[:16]}... does not match the manifest's {weights['sha256'][:16]}...; "
            "the weights file is not the one the manifest was made for (truncated or replaced?)"
        )
    from safetensors.torch import load

    try:
        state = load(blob)
    except Exception as exc:  # SafetensorError for a corrupt header or short data
        raise PolicyRefused(f"{weights_path}: corrupt safetensors file ({str(exc).splitlines()[0][:200]})") from None
    for key, tensor in state.items():
        if not tensor.dtype.is_floating_point:
            raise PolicyRefused(
                f"{weights_path}: tensor {key!r} has dtype {tensor.dtype}; weights must be floating point"
            )
    try:
        net = archs._network_from(state, arch, norm)
    except archs.ArchitectureError as exc:
        raise PolicyRefused(f"{weights_path}: {exc}") from None
    head = arch["output"] if arch["output"] in DISCRETE_HEADS else "argmax"
    policy = ManifestPolicy(net, _Codec(observation_space, action_space, head))
    return LoadedPolicy(
        policy,
        name=path.stem,
        hash=hashlib.sha256(raw + blob).hexdigest(),
        format="manifest",
        info={"architecture": arch},
    )


# --------------------------------------------------------------------------- entry point


def _entry_point_hash(entry_point: str, search_path: Path) -> str:
    """Hash of the source file behind an entry point, found without importing anything."""
    module, _, attr = entry_point.rpartition(":")
    h = hashlib.sha256(f"python:{attr}:".encode())
    if module.endswith(".py") or os.sep in module:
        candidates = [Path(module)]
    else:
        rel = Path(*module.split("."))
        candidates = [search_path / rel.with_suffix(".py"), search_path / rel / "__init__.py"]
    for candidate in candidates:
        if candidate.is_file():
            h.update(candidate.read_bytes())
            return h.hexdigest()
    h.update(module.encode())  # an installed module: its name is all we can hash without importing it
    return h.hexdigest()


def _entry_point_name(entry_point: str) -> str:
    """``trusted:damping`` for ``tests/policies/trusted.py:damping`` or ``tests.policies.trusted:damping``."""
    module, _, attr = entry_point.rpartition(":")
    stem = Path(module).stem if module.endswith(".py") or os.sep in module else module.rpartition(".")[2]
    return f"{stem}:{attr}"


def is_entry_point(source: str) -> bool:
    return bool(_ENTRY_POINT_RE.match(source)) and not Path(source).exists()


def load_policy(
    path_or_builtin: str | os.PathLike,
    task_spec,
    observation_space,
    action_space,
    *,
    trust_code: bool = False,
    limits: SandboxLimits | None = None,
    seed: int = 0,
) -> LoadedPolicy:
    """The policy of a submission for a task, or :class:`PolicyRefused` with a one-line reason.

    ``path_or_builtin``: an ``.onnx`` file, a manifest ``.json``, a built-in (``random`` /
    ``zero`` / ``scripted`` / ``trot`` / ``bound``), or (with ``trust_code``) ``file.py:factory`` /
    ``package.module:factory``. ``seed`` seeds the ``random`` built-in.
    """
    from safebench.policy.base import BUILTIN_POLICIES, builtin_policy

    source = os.fspath(path_or_builtin)
    if source in BUILTIN_POLICIES:
        try:
            policy = builtin_policy(source, task_spec, action_space, seed=seed)
        except ValueError as exc:
            raise PolicyRefused(str(exc)) from None
        return LoadedPolicy(
            policy, name=source, hash=hashlib.sha256(f"builtin:{source}".encode()).hexdigest(), format="builtin"
        )
    if is_entry_point(source):
        if not trust_code:
            raise PolicyRefused(
                f"{source}: a Python entry point runs the submitter's code; pass --trust-code (trust_code=True) "
                "to run it in the sandbox"
            )
        search_path = Path.cwd()
        policy = SandboxedPolicy(source, observation_space, action_space, limits, search_path=search_path)
        return LoadedPolicy(
            policy,
            name=_entry_point_name(source),
            hash=_entry_point_hash(source, search_path),
            format="python",
            info={"entry_point": source, "limits": policy.limits.to_dict()},
        )
    path = Path(source)
    if not os.path.lexists(path):
        raise PolicyRefused(
            f"{source}: no such file, and not a built-in policy ({', '.join(BUILTIN_POLICIES)}) "
            "or a module:factory entry point"
        )
    # A FIFO, a device or a folder is refused here, before a byte is read (opening does not block).
    head = safe_head(path, 8, what="submission")
    _refuse_pickle_like(path, head)
    suffix = path.suffix.lower()
    if suffix == ".onnx":
        return load_onnx(path, observation_space, action_space)
    if suffix == ".json":
        from safebench.policy.composite import load_composite, submission_kind
        from safebench.policy.table import load_table

        kind = submission_kind(path)
        if kind == "composite":
            return load_composite(path, task_spec, observation_space, action_space, seed=seed)
        if kind == "table":
            return load_table(path, observation_space, action_space, seed=seed)
        if kind == "shield":
            from safebench.shield.files import load_shield_file

            return load_shield_file(path, task_spec, observation_space, action_space, seed=seed)
        return load_manifest(path, observation_space, action_space)
    if suffix == ".safetensors":
        raise PolicyRefused(f"{path}: a .safetensors file needs its JSON manifest; pass the manifest .json instead")
    raise PolicyRefused(
        f"{path}: unknown submission format {suffix or '(no suffix)'!r}; submit .onnx or a manifest .json"
    )
