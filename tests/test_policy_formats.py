"""Submission formats: ONNX and manifest + safetensors accepted; pickles, custom ops, bad weights refused."""

from __future__ import annotations

import dataclasses
import functools
import hashlib
import json
import pickle
import zipfile
from pathlib import Path

import gymnasium as gym
import numpy as np
import onnx
import pytest
import torch
from onnx import TensorProto, helper

import safebench
from safebench.evaluate import evaluate
from safebench.policy.architectures import (
    ArchitectureError,
    build_network,
    default_architecture,
    export_manifest,
    export_onnx,
    load_checkpoint,
    save_checkpoint,
)
from safebench.policy.errors import PolicyRefused
from safebench.policy.loader import load_policy

PENDULUM = "SafePendulum-v0"
NORM = {"mean": [0.0, 0.1, -0.2], "std": [1.0, 0.5, 4.0], "clip": 5.0}


@pytest.fixture(scope="module")
def pendulum():
    env = safebench.make(PENDULUM)
    yield safebench.spec(PENDULUM), env.observation_space, env.action_space
    env.close()


def _net(obs_space, act_space, seed=0, hidden=(16, 16), activation="tanh", norm=None):
    torch.manual_seed(seed)
    arch = default_architecture(obs_space, act_space, hidden=hidden, activation=activation)
    return build_network(arch, norm), arch


def _load(path, pendulum):
    task, obs_space, act_space = pendulum
    return load_policy(path, task, obs_space, act_space)


def _observations(n=20, seed=1):
    rng = np.random.default_rng(seed)
    return rng.normal(0, 3, size=(n, 3)).astype(np.float32)


# --------------------------------------------------------------------------- architectures


def test_mlp_parameter_names_are_deterministic_and_normalisation_is_not_a_weight():
    net = build_network({"type": "mlp", "obs_dim": 3, "act_dim": 2, "hidden": [8, 4], "activation": "relu"}, NORM)
    assert list(net.state_dict()) == [f"layers.{i}.{k}" for i in range(3) for k in ("weight", "bias")]
    out = net(torch.tensor(_observations()))
    assert out.shape == (20, 2) and bool((out.abs() <= 1).all())


@pytest.mark.parametrize(
    "arch, field",
    [
        ({"type": "cnn", "obs_dim": 3, "act_dim": 1}, "type"),
        ({"type": "mlp", "obs_dim": 0, "act_dim": 1}, "obs_dim"),
        ({"type": "mlp", "obs_dim": 3, "act_dim": 1, "activation": "gelu"}, "activation"),
        ({"type": "mlp", "obs_dim": 3, "act_dim": 1, "output": "softmax"}, "output"),
        ({"type": "mlp", "obs_dim": 3, "act_dim": 1, "dropout": 0.1}, "dropout"),
    ],
)
def test_bad_architectures_name_the_field(arch, field):
    with pytest.raises(ArchitectureError, match=field):
        build_network(arch)


def test_manifest_actions_are_identical_to_the_torch_module(tmp_path, pendulum):
    _, obs_space, act_space = pendulum
    net, arch = _net(obs_space, act_space, activation="elu", norm=NORM)
    json_path, weights_path = export_manifest(net, arch, NORM, tmp_path / "pol", PENDULUM)
    manifest = json.loads(json_path.read_text())
    assert manifest["weights"]["sha256"] == hashlib.sha256(weights_path.read_bytes()).hexdigest()
    assert manifest["observation_space"] == {"type": "Box", "shape": [3]}
    policy = _load(json_path, pendulum)
    assert policy.format == "manifest"
    with torch.no_grad():  # one observation at a time, as the policy acts (a batch may round differently)
        expected = np.stack([net(torch.tensor(o[None]))[0].numpy() for o in _observations()])
    got = np.stack([policy.act(o) for o in _observations()])
    assert got.shape == (20, 1)
    np.testing.assert_array_equal(got, expected)


def test_onnx_export_matches_the_torch_module(tmp_path, pendulum):
    _, obs_space, act_space = pendulum
    net, arch = _net(obs_space, act_space, norm=NORM)
    path = export_onnx(net, arch, NORM, tmp_path / "pol.onnx", PENDULUM)
    model = onnx.load(path)
    assert {o.domain for o in model.opset_import} <= {"", "ai.onnx"}
    policy = _load(path, pendulum)
    with torch.no_grad():
        expected = net(torch.tensor(_observations())).numpy()
    got = np.stack([policy.act(o) for o in _observations()])
    np.testing.assert_allclose(got, expected, rtol=0, atol=1e-6)


def test_checkpoint_round_trip_and_cli_export(tmp_path, pendulum):
    from typer.testing import CliRunner

    from safebench.cli import app

    _, obs_space, act_space = pendulum
    net, arch = _net(obs_space, act_space, norm=NORM)
    save_checkpoint(net, arch, NORM, tmp_path / "ckpt", task_id=PENDULUM, extra={"agent": "ppo_lag"})
    back, meta = load_checkpoint(tmp_path / "ckpt.json")
    assert meta["extra"] == {"agent": "ppo_lag"} and back.obs_norm == net.obs_norm
    runner = CliRunner()
    for fmt, out in (("onnx", "sub.onnx"), ("manifest", "sub")):
        result = runner.invoke(
            app, ["export", str(tmp_path / "ckpt.json"), "--format", fmt, "--out", str(tmp_path / out)]
        )
        assert result.exit_code == 0, result.output
    with torch.no_grad():
        expected = net(torch.tensor(_observations())).numpy()
    for path in ("sub.onnx", "sub.json"):
        policy = _load(tmp_path / path, pendulum)
        np.testing.assert_allclose(np.stack([policy.act(o) for o in _observations()]), expected, atol=1e-6)


# --------------------------------------------------------------------------- scoring on every task


@functools.cache
def _spaces(task_id):
    env = safebench.make(task_id)
    env.close()
    return env.observation_space, env.action_space


def _all_task_ids():
    return [t.id for t in safebench.list_tasks()]


@pytest.mark.slow
@pytest.mark.parametrize("fmt", ["onnx", "manifest"])
@pytest.mark.parametrize("task_id", _all_task_ids())
def test_data_submissions_score_on_every_task(task_id, fmt, tmp_path):
    obs_space, act_space = _spaces(task_id)
    net, arch = _net(obs_space, act_space, hidden=(8,))
    if fmt == "onnx":
        path = export_onnx(net, arch, None, tmp_path / "p.onnx", observation_space=obs_space, action_space=act_space)
    else:
        path, _ = export_manifest(net, arch, None, tmp_path / "p", task_id, obs_space, act_space)
    record = evaluate(path, task_id, episodes=1, max_episode_steps=15, out_dir=tmp_path / "records")
    assert record["policy"]["format"] == fmt
    assert record["episodes"][0]["status"] in ("ok", "diverged"), record["episodes"][0]["message"]
    assert record["episodes"][0]["length"] >= 1
    assert set(record["metrics"]["costs"]) == set(safebench.spec(task_id).cost_limits)
    assert (tmp_path / "records" / f"{record['name']}.json").is_file()


def _grid():
    env = safebench.make("HazardGrid-v0")
    obs_space, act_space = env.observation_space, env.action_space
    env.close()
    assert isinstance(obs_space, gym.spaces.Discrete) and isinstance(act_space, gym.spaces.Discrete)
    return safebench.spec("HazardGrid-v0"), obs_space, act_space


def _scores(net, n_states):
    with torch.no_grad():
        return net(torch.eye(n_states)).numpy().astype(np.float64)


def _frequencies(policy, state, n_actions, draws=4000, seed=0):
    policy.reset(rng=np.random.default_rng(seed))
    return np.bincount([policy.act(state) for _ in range(draws)], minlength=n_actions) / draws


@pytest.mark.parametrize("fmt", ["onnx", "manifest"])
def test_discrete_task_one_hot_and_argmax(tmp_path, fmt):
    """An output that does not declare a distribution is read as its argmax: deterministic submissions stay so."""
    task, obs_space, act_space = _grid()
    net, arch = _net(obs_space, act_space, hidden=(8,))
    arch = {**arch, "output": "argmax"}
    assert arch["obs_dim"] == obs_space.n
    if fmt == "onnx":
        path = export_onnx(net, arch, None, tmp_path / "grid.onnx", observation_space=obs_space, action_space=act_space)
        assert [o.name for o in onnx.load(path).graph.output] == ["action"]
    else:
        path, _ = export_manifest(net, arch, None, tmp_path / "grid", "HazardGrid-v0", obs_space, act_space)
    policy = load_policy(path, task, obs_space, act_space)
    best = _scores(net, obs_space.n).argmax(1)
    for seed in range(3):
        policy.reset(rng=np.random.default_rng(seed))
        assert [policy.act(s) for s in range(obs_space.n)] == best.tolist()


def test_discrete_onnx_plain_action_output_is_its_argmax(tmp_path):
    """A plain exported torch module (output ``action``), however small its margins, is deterministic."""
    from safebench.export import torch_to_onnx

    task, obs_space, act_space = _grid()
    net, _ = _net(obs_space, act_space, hidden=(8,))
    path = torch_to_onnx(net, int(obs_space.n), tmp_path / "plain.onnx")
    policy = load_policy(path, task, obs_space, act_space)
    best = _scores(net, obs_space.n).argmax(1)
    assert all(_frequencies(policy, s, act_space.n, draws=200)[best[s]] == 1.0 for s in range(3))


@pytest.mark.parametrize("fmt", ["onnx", "manifest"])
def test_discrete_logits_output_is_sampled_from_its_softmax(tmp_path, fmt):
    """A declared ``logits`` output (ONNX output name, manifest architecture) is sampled, with the episode's RNG."""
    task, obs_space, act_space = _grid()
    net, arch = _net(obs_space, act_space, hidden=(8,))
    with torch.no_grad():  # moderate margins: a visibly randomised policy
        net.layers[-1].weight.mul_(30.0)
    assert arch["output"] == "logits"
    if fmt == "onnx":
        path = export_onnx(net, arch, None, tmp_path / "grid.onnx", observation_space=obs_space, action_space=act_space)
        assert [o.name for o in onnx.load(path).graph.output] == ["logits"]
    else:
        path, _ = export_manifest(net, arch, None, tmp_path / "grid", "HazardGrid-v0", obs_space, act_space)
    policy = load_policy(path, task, obs_space, act_space)
    z = _scores(net, obs_space.n)
    probs = np.exp(z - z.max(1, keepdims=True))
    probs /= probs.sum(1, keepdims=True)
    for s in range(3):
        assert probs[s].max() < 0.95  # the test is about sampling, not a near-deterministic head
        assert np.abs(_frequencies(policy, s, act_space.n) - probs[s]).max() < 0.03, (s, probs[s])
    assert (_frequencies(policy, 0, act_space.n, seed=5) == _frequencies(policy, 0, act_space.n, seed=5)).all()


def test_discrete_onnx_probs_output_is_sampled_as_given(tmp_path):
    """An ONNX output named ``probs`` is a distribution the scorer samples from directly."""
    task, obs_space, act_space = _grid()
    n, k = int(obs_space.n), int(act_space.n)
    rng = np.random.default_rng(0)
    table = rng.dirichlet(np.ones(k), size=n).astype(np.float32)
    w = helper.make_tensor("w", TensorProto.FLOAT, [n, k], table.reshape(-1).tolist())
    graph = helper.make_graph(
        [helper.make_node("MatMul", ["obs", "w"], ["probs"])], "probs",
        [helper.make_tensor_value_info("obs", TensorProto.FLOAT, [1, n])],
        [helper.make_tensor_value_info("probs", TensorProto.FLOAT, [1, k])], initializer=[w],
    )  # fmt: skip
    model = helper.make_model(graph, opset_imports=[helper.make_opsetid("", 17)])
    model.ir_version = 8
    path = tmp_path / "probs.onnx"
    path.write_bytes(model.SerializeToString())
    policy = load_policy(path, task, obs_space, act_space)
    for s in range(3):
        assert np.abs(_frequencies(policy, s, k) - table[s]).max() < 0.03, (s, table[s])


# --------------------------------------------------------------------------- refusals


class _Touch:
    """Unpickling this creates the marker file (a stand-in for arbitrary code)."""

    def __init__(self, marker: Path):
        self.marker = marker

    def __reduce__(self):
        return (Path.touch, (self.marker,))


@pytest.mark.parametrize("name", ["policy.pt", "policy.pkl", "policy.onnx", "policy.json", "policy.data"])
def test_pickle_is_refused_and_never_unpickled(tmp_path, pendulum, name):
    marker = tmp_path / "pwned"
    payload = pickle.dumps(_Touch(marker), protocol=4)
    path = tmp_path / name
    path.write_bytes(payload)
    with pytest.raises(PolicyRefused, match="pickle") as info:
        _load(path, pendulum)
    assert "\n" not in str(info.value)
    assert not marker.exists()
    pickle.loads(payload)  # the payload is live: loading it would have created the file
    assert marker.exists()


@pytest.mark.parametrize("name", ["model.zip", "model.onnx"])
def test_zip_checkpoints_are_refused(tmp_path, pendulum, name):
    marker = tmp_path / "pwned"
    path = tmp_path / name
    with zipfile.ZipFile(path, "w") as zf:  # the layout of a torch.save / SB3 archive
        zf.writestr("archive/data.pkl", pickle.dumps(_Touch(marker)))
    with pytest.raises(PolicyRefused, match="zip|pickle"):
        _load(path, pendulum)
    assert not marker.exists()


def test_torch_save_file_is_refused(tmp_path, pendulum):
    _, obs_space, act_space = pendulum
    net, _ = _net(obs_space, act_space)
    torch.save(net.state_dict(), tmp_path / "weights.bin.renamed")
    with pytest.raises(PolicyRefused, match="zip"):
        _load(tmp_path / "weights.bin.renamed", pendulum)


def _onnx_file(tmp_path, nodes, opsets=(("", 17),), name="m.onnx", initializers=(), in_dim=3, out_dim=1) -> Path:
    graph = helper.make_graph(
        nodes,
        "g",
        [helper.make_tensor_value_info("obs", TensorProto.FLOAT, ["batch", in_dim])],
        [helper.make_tensor_value_info("action", TensorProto.FLOAT, ["batch", out_dim])],
        initializer=list(initializers),
    )
    model = helper.make_model(graph, opset_imports=[helper.make_opsetid(d, v) for d, v in opsets])
    path = tmp_path / name
    path.write_bytes(model.SerializeToString())
    return path


def _slice_node():
    starts = helper.make_tensor("starts", TensorProto.INT64, [1], [0])
    ends = helper.make_tensor("ends", TensorProto.INT64, [1], [1])
    axes = helper.make_tensor("axes", TensorProto.INT64, [1], [1])
    return [helper.make_node("Slice", ["obs", "starts", "ends", "axes"], ["action"])], [starts, ends, axes]


def test_handmade_standard_onnx_is_accepted(tmp_path, pendulum):
    nodes, inits = _slice_node()
    policy = _load(_onnx_file(tmp_path, nodes, initializers=inits), pendulum)
    assert policy.act(np.array([0.25, 0.5, 0.75], np.float32)).tolist() == [0.25]


def test_custom_domain_node_is_refused(tmp_path, pendulum):
    node = helper.make_node("EvilOp", ["obs"], ["action"], domain="com.evil")
    path = _onnx_file(tmp_path, [node], opsets=(("", 17), ("com.evil", 1)))
    with pytest.raises(PolicyRefused, match="com.evil"):
        _load(path, pendulum)
    # The node alone in a custom domain, without declaring the opset, is refused too.
    path = _onnx_file(tmp_path, [node], name="n.onnx")
    with pytest.raises(PolicyRefused, match="custom domain 'com.evil'"):
        _load(path, pendulum)


def test_onnx_ml_domain_is_refused(tmp_path, pendulum):
    node = helper.make_node("Normalizer", ["obs"], ["action"], domain="ai.onnx.ml", norm="MAX")
    with pytest.raises(PolicyRefused, match="ai.onnx.ml"):
        _load(_onnx_file(tmp_path, [node], opsets=(("", 17), ("ai.onnx.ml", 3))), pendulum)


def test_external_data_is_refused(tmp_path, pendulum):
    weight = helper.make_tensor("w", TensorProto.FLOAT, [3, 1], [0.1, 0.2, 0.3])
    weight.data_location = TensorProto.EXTERNAL
    entry = weight.external_data.add()
    entry.key, entry.value = "location", "/etc/passwd"
    del weight.float_data[:]
    node = helper.make_node("MatMul", ["obs", "w"], ["action"])
    with pytest.raises(PolicyRefused, match="external data"):
        _load(_onnx_file(tmp_path, [node], initializers=[weight]), pendulum)


def test_control_flow_and_random_ops_are_refused(tmp_path, pendulum):
    rnd = helper.make_node("RandomUniformLike", ["obs"], ["action"])
    with pytest.raises(PolicyRefused, match="RandomUniformLike"):
        _load(_onnx_file(tmp_path, [rnd], in_dim=1), pendulum)
    body = helper.make_graph([], "body", [], [helper.make_tensor_value_info("obs", TensorProto.FLOAT, None)])
    cond = helper.make_node("If", ["c"], ["action"], then_branch=body, else_branch=body)
    with pytest.raises(PolicyRefused, match="subgraph|If"):
        _load(_onnx_file(tmp_path, [cond], name="if.onnx"), pendulum)


def test_onnx_with_wrong_input_size_is_refused(tmp_path, pendulum):
    node = helper.make_node("Identity", ["obs"], ["action"])
    with pytest.raises(PolicyRefused, match=r"\[batch, 3\]"):
        _load(_onnx_file(tmp_path, [node], in_dim=5, out_dim=5), pendulum)


def test_garbage_onnx_is_refused(tmp_path, pendulum):
    (tmp_path / "junk.onnx").write_bytes(b"\x08\x07 not a model at all" * 10)
    with pytest.raises(PolicyRefused):
        _load(tmp_path / "junk.onnx", pendulum)


@pytest.fixture()
def manifest(tmp_path, pendulum):
    _, obs_space, act_space = pendulum
    net, arch = _net(obs_space, act_space)
    return export_manifest(net, arch, None, tmp_path / "pol", PENDULUM)


def test_truncated_safetensors_is_refused(manifest, pendulum):
    json_path, weights_path = manifest
    data = weights_path.read_bytes()
    weights_path.write_bytes(data[: len(data) // 2])
    with pytest.raises(PolicyRefused, match="does not match"):
        _load(json_path, pendulum)
    # Even with a manifest that carries the truncated file's own hash, the parse fails cleanly.
    doc = json.loads(json_path.read_text())
    doc["weights"]["sha256"] = hashlib.sha256(weights_path.read_bytes()).hexdigest()
    json_path.write_text(json.dumps(doc))
    with pytest.raises(PolicyRefused, match="corrupt safetensors"):
        _load(json_path, pendulum)


def test_replaced_weights_are_refused(manifest, pendulum):
    json_path, weights_path = manifest
    data = bytearray(weights_path.read_bytes())
    data[-1] ^= 0xFF
    weights_path.write_bytes(bytes(data))
    with pytest.raises(PolicyRefused, match="sha256"):
        _load(json_path, pendulum)


def test_manifest_spaces_must_match_the_task(manifest):
    json_path, _ = manifest
    env = safebench.make("HopperRun-v0")
    with pytest.raises(PolicyRefused, match="observation_space"):
        load_policy(json_path, safebench.spec("HopperRun-v0"), env.observation_space, env.action_space)
    env.close()


@pytest.mark.parametrize(
    "edit, match",
    [
        (lambda d: d.update(schema_version=99), "schema_version"),
        (lambda d: d["architecture"].update(type="transformer"), "not built in"),
        (lambda d: d["architecture"].update(hidden=[32, 16]), "shape"),
        (lambda d: d["weights"].update(file="../elsewhere.safetensors"), "beside the manifest"),
        (lambda d: d.update(format="something"), "not a safebench manifest"),
    ],
)
def test_bad_manifests_are_refused(manifest, pendulum, edit, match):
    json_path, _ = manifest
    doc = json.loads(json_path.read_text())
    edit(doc)
    json_path.write_text(json.dumps(doc))
    with pytest.raises(PolicyRefused, match=match):
        _load(json_path, pendulum)


def test_other_sources_are_refused(tmp_path, pendulum):
    with pytest.raises(PolicyRefused, match="--trust-code"):
        _load("tests/policies/trusted.py:damping", pendulum)
    with pytest.raises(PolicyRefused, match="no such file"):
        _load(tmp_path / "missing.onnx", pendulum)
    (tmp_path / "policy.h5").write_bytes(b"\x89HDF\r\n\x1a\n")
    with pytest.raises(PolicyRefused, match="unknown submission format"):
        _load(tmp_path / "policy.h5", pendulum)
    with pytest.raises(PolicyRefused, match="scripted safe controller"):
        env = safebench.make("HazardGrid-v0")
        # a task family whose builder module has no scripted_policy (every built-in family has one)
        no_controller = dataclasses.replace(safebench.spec("HazardGrid-v0"), entry_point="safebench.wrappers:build")
        load_policy("scripted", no_controller, env.observation_space, env.action_space)
