"""Hostile data submissions: each is one readable refusal, never a hang, an unbounded read or a traceback."""

from __future__ import annotations

import json
import os
from pathlib import Path

import numpy as np
import pytest
import torch
from onnx import TensorProto, helper

import safebench
from safebench.policy.architectures import build_network, default_architecture, export_manifest
from safebench.policy.errors import PolicyRefused
from safebench.policy.files import safe_read
from safebench.policy.loader import MAX_ONNX_FLOPS, load_policy

PENDULUM = "SafePendulum-v0"


@pytest.fixture(scope="module")
def pendulum():
    env = safebench.make(PENDULUM)
    yield safebench.spec(PENDULUM), env.observation_space, env.action_space
    env.close()


def _load(path, pendulum):
    task, obs_space, act_space = pendulum
    return load_policy(path, task, obs_space, act_space)


@pytest.fixture()
def manifest(tmp_path, pendulum):
    _, obs_space, act_space = pendulum
    torch.manual_seed(0)
    arch = default_architecture(obs_space, act_space, hidden=(8,))
    return export_manifest(build_network(arch, None), arch, None, tmp_path / "pol", PENDULUM)


def _model_file(path: Path, nodes, initializers=(), in_dim=3, out_dim=1) -> Path:
    graph = helper.make_graph(
        nodes,
        "g",
        [helper.make_tensor_value_info("obs", TensorProto.FLOAT, [1, in_dim])],
        [helper.make_tensor_value_info("action", TensorProto.FLOAT, [1, out_dim])],
        initializer=list(initializers),
    )
    path.write_bytes(helper.make_model(graph, opset_imports=[helper.make_opsetid("", 17)]).SerializeToString())
    return path


@pytest.mark.parametrize("device", ["/dev/zero", "/dev/urandom"])
def test_weights_symlinked_to_a_device_are_refused_before_reading(manifest, pendulum, device):
    json_path, weights_path = manifest
    weights_path.unlink()
    weights_path.symlink_to(device)
    with pytest.raises(PolicyRefused, match="outside its folder|character device"):
        _load(json_path, pendulum)


def test_submission_symlinked_to_a_device_is_refused(tmp_path, pendulum):
    (tmp_path / "p.onnx").symlink_to("/dev/zero")
    with pytest.raises(PolicyRefused, match="is a symlink"):
        _load(tmp_path / "p.onnx", pendulum)


def test_submitted_file_that_is_a_symlink_is_refused(manifest, pendulum, tmp_path):
    # A symlink named as the submission would carry the loader out of its folder (a manifest of another's).
    json_path, _ = manifest
    elsewhere = tmp_path / "elsewhere"
    elsewhere.mkdir()
    (elsewhere / "policy.json").symlink_to(json_path)
    with pytest.raises(PolicyRefused, match="is a symlink"):
        _load(elsewhere / "policy.json", pendulum)
    assert _load(json_path, pendulum).format == "manifest"  # the file itself is read


@pytest.mark.parametrize("which", ["manifest", "weights"])
def test_a_hard_linked_submission_file_is_refused(manifest, pendulum, which):
    # A hard link looks like any file of the folder, but may be a file of the scorer's (same filesystem).
    json_path, weights_path = manifest
    target = json_path if which == "manifest" else weights_path
    os.link(target, target.with_name(f"second-link-{target.name}"))
    with pytest.raises(PolicyRefused, match="2 hard links"):
        _load(json_path, pendulum)


def test_fifo_weights_do_not_hang_the_scorer(manifest, pendulum):
    json_path, weights_path = manifest
    weights_path.unlink()
    os.mkfifo(weights_path)
    with pytest.raises(PolicyRefused, match="FIFO"):
        _load(json_path, pendulum)


def test_fifo_submission_does_not_hang_the_scorer(tmp_path, pendulum):
    os.mkfifo(tmp_path / "p.onnx")
    with pytest.raises(PolicyRefused, match="FIFO"):
        _load(tmp_path / "p.onnx", pendulum)


def test_weights_symlinked_out_of_the_folder_are_refused(manifest, pendulum, tmp_path):
    json_path, weights_path = manifest
    outside = tmp_path.parent / f"{tmp_path.name}-elsewhere.safetensors"
    outside.write_bytes(weights_path.read_bytes())
    weights_path.unlink()
    weights_path.symlink_to(outside)
    with pytest.raises(PolicyRefused, match="outside its folder"):
        _load(json_path, pendulum)


def test_a_symlink_inside_the_folder_is_followed(manifest, pendulum):
    json_path, weights_path = manifest
    real = weights_path.with_name("real.safetensors")
    weights_path.rename(real)
    weights_path.symlink_to(real.name)
    assert _load(json_path, pendulum).format == "manifest"


def test_size_is_capped_before_the_read(tmp_path):
    path = tmp_path / "big.bin"
    with open(path, "wb") as fh:
        fh.truncate(10 * 2**20)  # sparse: 10 MiB stated, nothing to read
    with pytest.raises(PolicyRefused, match="exceeds the limit of 1024 bytes"):
        safe_read(path, tmp_path, 1024)


def test_deeply_nested_manifest_is_a_refusal_not_a_recursion_error(manifest, pendulum):
    json_path, _ = manifest
    json_path.write_text("[" * 100_000 + "]" * 100_000)
    with pytest.raises(PolicyRefused, match="deeper than 64"):
        _load(json_path, pendulum)


def test_huge_integer_in_a_manifest_is_a_refusal(manifest, pendulum):
    json_path, _ = manifest
    data = json.loads(json_path.read_text())
    text = json.dumps(data).replace('"schema_version": 1', '"schema_version": ' + "9" * 5000)
    json_path.write_text(text)
    with pytest.raises(PolicyRefused, match="not valid JSON|schema_version"):
        _load(json_path, pendulum)


def _external(tensor, location: str):
    tensor.data_location = TensorProto.EXTERNAL
    entry = tensor.external_data.add()
    entry.key, entry.value = "location", location
    del tensor.float_data[:]
    del tensor.int64_data[:]
    return tensor


@pytest.mark.parametrize("part", ["values", "indices"])
def test_sparse_constant_with_external_data_is_refused(tmp_path, pendulum, part):
    (tmp_path / "secret.bin").write_bytes(b"\x00" * 64)
    values = helper.make_tensor("v", TensorProto.FLOAT, [1], [1.0])
    indices = helper.make_tensor("i", TensorProto.INT64, [1], [0])
    _external(values if part == "values" else indices, "secret.bin")
    sparse = helper.make_sparse_tensor(values, indices, [3, 1])
    nodes = [
        helper.make_node("Constant", [], ["w"], sparse_value=sparse),
        helper.make_node("MatMul", ["obs", "w"], ["action"]),
    ]
    with pytest.raises(PolicyRefused, match="external data"):
        _load(_model_file(tmp_path / "sparse.onnx", nodes), pendulum)


def test_sparse_tensors_in_an_attribute_list_are_walked(tmp_path, pendulum):
    values = _external(helper.make_tensor("v", TensorProto.FLOAT, [1], [1.0]), "secret.bin")
    sparse = helper.make_sparse_tensor(values, helper.make_tensor("i", TensorProto.INT64, [1], [0]), [3])
    node = helper.make_node("Identity", ["obs"], ["action"], in_dim=3)
    node.attribute.append(helper.make_attribute("hidden", [sparse]))
    with pytest.raises(PolicyRefused, match="external data"):
        _load(_model_file(tmp_path / "list.onnx", [node], out_dim=3), pendulum)


def test_slow_graph_is_refused_by_its_static_cost(tmp_path, pendulum):
    # Chained 2048 x 2048 MatMuls sharing one initializer: a small file, seconds per step.
    n, width = 60, 2048
    w_in = helper.make_tensor("w_in", TensorProto.FLOAT, [3, width], np.zeros(3 * width, np.float32))
    w = helper.make_tensor(
        "w", TensorProto.FLOAT, [width, width], np.zeros(width * width, np.float32).tobytes(), raw=True
    )
    w_out = helper.make_tensor("w_out", TensorProto.FLOAT, [width, 1], np.zeros(width, np.float32))
    nodes = [helper.make_node("MatMul", ["obs", "w_in"], ["h0"])]
    nodes += [helper.make_node("MatMul", [f"h{i}", "w"], [f"h{i + 1}"], name=f"mm{i}") for i in range(n)]
    nodes += [helper.make_node("MatMul", [f"h{n}", "w_out"], ["action"])]
    path = _model_file(tmp_path / "slow.onnx", nodes, initializers=[w_in, w, w_out])
    assert n * 2 * width * width > MAX_ONNX_FLOPS
    with pytest.raises(PolicyRefused, match="operations .*costliest node 'mm"):
        _load(path, pendulum)


def _pool_model(path: Path, side: int, kernel: int) -> Path:
    # obs -> one number added to a side x side image -> MaxPool(kernel) -> its max -> action.
    image = helper.make_tensor("img", TensorProto.FLOAT, [1, 1, side, side], np.zeros(side * side, np.float32))
    axes = helper.make_tensor("axes", TensorProto.INT64, [2], [2, 3])
    nodes = [
        helper.make_node("ReduceSum", ["obs"], ["s"], keepdims=1),
        helper.make_node("Unsqueeze", ["s", "axes"], ["s4"]),
        helper.make_node("Add", ["img", "s4"], ["x"]),
        helper.make_node("MaxPool", ["x"], ["y"], kernel_shape=[kernel, kernel], name="pool"),
        helper.make_node("ReduceMax", ["y"], ["m"], keepdims=0),
        helper.make_node("Reshape", ["m", "shape"], ["action"]),
    ]
    shape = helper.make_tensor("shape", TensorProto.INT64, [2], [1, 1])
    return _model_file(path, nodes, initializers=[image, axes, shape])


def test_a_large_pooling_window_is_counted_by_its_window(tmp_path, pendulum):
    # 257 x 257 outputs, each the max of a 256 x 256 window: 4.3e9 comparisons behind small tensors.
    with pytest.raises(PolicyRefused, match="operations .*costliest node 'pool'"):
        _load(_pool_model(tmp_path / "pool.onnx", 512, 256), pendulum)
    policy = _load(_pool_model(tmp_path / "small.onnx", 16, 3), pendulum).policy  # a small window is fine
    policy.reset()
    assert policy.act(np.zeros(3, np.float32)).shape == (1,)


def test_an_op_without_a_cost_model_is_refused_by_name(tmp_path, pendulum):
    # Det of a matrix is cubic in its side, not linear in its elements: no model, so refused, not guessed at.
    nodes = [
        helper.make_node("Reshape", ["obs", "shape"], ["padded"]),
        helper.make_node("Expand", ["padded", "square"], ["m"]),
        helper.make_node("Det", ["m"], ["d"]),
        helper.make_node("Reshape", ["d", "out"], ["action"]),
    ]
    inits = [
        helper.make_tensor("shape", TensorProto.INT64, [3], [1, 1, 3]),
        helper.make_tensor("square", TensorProto.INT64, [3], [1, 3, 3]),
        helper.make_tensor("out", TensorProto.INT64, [2], [1, 1]),
    ]
    with pytest.raises(PolicyRefused, match="op 'Det', which the static cost bound does not model"):
        _load(_model_file(tmp_path / "det.onnx", nodes, initializers=inits), pendulum)
