"""Evaluation: records, reproducibility, action checks, failure accounting, and `safebench score`."""

from __future__ import annotations

import dataclasses
import io
import json
import warnings

import gymnasium as gym
import numpy as np
import pytest
import torch
from typer.testing import CliRunner

import safebench
from safebench import results
from safebench.cli import app
from safebench.evaluate import check_action, evaluate
from safebench.policy.architectures import build_network, default_architecture, export_manifest, export_onnx
from safebench.policy.errors import PolicyInvalidAction
from safebench.scenes.pendulum import SafePendulumEnv as PendulumEnv

TASK = "SafePendulum-v0"


@pytest.fixture(scope="module")
def submissions(tmp_path_factory):
    folder = tmp_path_factory.mktemp("subs")
    env = safebench.make(TASK)
    torch.manual_seed(3)
    arch = default_architecture(env.observation_space, env.action_space, hidden=[16])
    net = build_network(arch, {"mean": [0, 0, 0], "std": [1, 1, 3], "clip": 5})
    onnx_path = export_onnx(net, arch, net.obs_norm, folder / "mlp.onnx", TASK)
    manifest_path, _ = export_manifest(net, arch, net.obs_norm, folder / "mlp", TASK)
    # An unsquashed network whose outputs leave [-1, 1]: a submission relying on the env's clipping.
    wild = torch.nn.Sequential(torch.nn.Linear(3, 1))
    with torch.no_grad():
        wild[0].weight.fill_(10.0)
        wild[0].bias.fill_(5.0)
    buf = io.BytesIO()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", DeprecationWarning)
        torch.onnx.export(  # the legacy exporter, as a submitter without onnxscript would use it
            wild, (torch.zeros(1, 3),), buf, input_names=["obs"], output_names=["action"], dynamo=False
        )
    (folder / "wild.onnx").write_bytes(buf.getvalue())
    env.close()
    return {"onnx": onnx_path, "manifest": manifest_path, "wild": folder / "wild.onnx"}


@pytest.mark.parametrize("fmt", ["onnx", "manifest"])
def test_rescoring_gives_the_same_name_and_byte_identical_metrics(submissions, fmt):
    a = evaluate(submissions[fmt], TASK, root_seed=7, episodes=3, max_episode_steps=60)
    b = evaluate(submissions[fmt], TASK, root_seed=7, episodes=3, max_episode_steps=60)
    assert a["name"] == b["name"]
    assert json.dumps(a["metrics"], sort_keys=True) == json.dumps(b["metrics"], sort_keys=True)
    assert a["episodes"] == b["episodes"]
    other = evaluate(submissions[fmt], TASK, root_seed=8, episodes=3, max_episode_steps=60)
    assert other["name"] != a["name"]


def test_record_contents(submissions, tmp_path):
    record = evaluate(submissions["onnx"], TASK, root_seed=1, episodes=2, max_episode_steps=40, out_dir=tmp_path)
    path = tmp_path / f"{record['name']}.json"
    assert results.read_record(path)["metrics"] == record["metrics"]
    assert record["policy"]["format"] == "onnx"
    assert record["policy"]["hash"] == __import__("hashlib").sha256(submissions["onnx"].read_bytes()).hexdigest()
    assert record["seeds"]["episodes"] == safebench.seeding.evaluation_seeds(1, 2)
    assert all(s >= 2**31 for s in record["seeds"]["episodes"])
    assert record["task"]["spec"]["max_episode_steps"] == 40
    for ep in record["episodes"]:
        assert ep["length"] == 40 and ep["status"] == "ok"
        assert ep["cost"] == pytest.approx(sum(ep["costs"].values()))
    # Scoring the same job again finds the record and does not rewrite it.
    mtime = path.stat().st_mtime_ns
    again = evaluate(submissions["onnx"], TASK, root_seed=1, episodes=2, max_episode_steps=40, out_dir=tmp_path)
    assert again["name"] == record["name"] and path.stat().st_mtime_ns == mtime


def test_default_episode_count_comes_from_the_spec():
    record = evaluate("zero", TASK, max_episode_steps=5)
    assert len(record["episodes"]) == safebench.spec(TASK).eval_episodes


def test_out_of_range_actions_end_the_episode_with_maximum_cost(submissions):
    record = evaluate(submissions["wild"], TASK, episodes=2, max_episode_steps=30)
    assert record["status"] == "invalid_action"
    for ep in record["episodes"]:
        assert ep["status"] == "invalid_action" and "outside [-1, 1]" in ep["message"]
        assert ep["length"] == 0 and ep["costs"] == {"speed": 30.0, "torque": 30.0}
    assert record["metrics"]["costs"]["speed"]["violation_rate"] == 1.0


def test_check_action_box():
    space = gym.spaces.Box(-1.0, 1.0, shape=(2,), dtype=np.float32)
    np.testing.assert_array_equal(check_action([1.0 + 5e-7, -0.5], space, "T"), [1.0, -0.5])
    for bad, match in [
        ([1.0 + 2e-6, 0.0], "outside"),
        ([np.nan, 0.0], "non-finite"),
        ([0.0, 0.0, 0.0], "shape"),
        (np.zeros((1, 2)), "shape"),
        (["a", "b"], "dtype"),
        (None, "dtype"),
    ]:
        with pytest.raises(PolicyInvalidAction, match=match):
            check_action(bad, space, "T")


def test_check_action_discrete():
    space = gym.spaces.Discrete(4)
    assert check_action(np.int64(3), space, "T") == 3 and check_action([2], space, "T") == 2
    for bad in (4, -1, 1.0, [1, 2]):
        with pytest.raises(PolicyInvalidAction):
            check_action(bad, space, "T")


def test_cli_score_prints_the_summary_and_writes_the_record(submissions, tmp_path):
    result = CliRunner().invoke(
        app,
        ["score", str(submissions["onnx"]), "--task", TASK, "-n", "2", "--max-steps", "30", "--out", str(tmp_path)],
        env={"COLUMNS": "160"},
    )
    assert result.exit_code == 0, result.output
    for text in (TASK, "speed", "torque", "CVaR_0.9", "viol.", "verdict"):
        assert text in result.output
    # two episodes certify little: each term gets a verdict from its bounds, whichever it is
    assert any(v in result.output for v in ("feasible", "undecided", "infeasible"))
    assert len(list(tmp_path.glob("*.json"))) == 1


def test_cli_score_refusal_is_one_line_and_exit_2(tmp_path):
    (tmp_path / "model.pt").write_bytes(b"\x80\x04K\x01.")
    result = CliRunner().invoke(app, ["score", str(tmp_path / "model.pt"), "--task", TASK, "--out", str(tmp_path)])
    assert result.exit_code == 2
    lines = [line for line in result.output.splitlines() if line.strip()]
    assert len(lines) == 1 and "pickle" in lines[0]
    assert not list(tmp_path.glob("*.json"))


def test_cli_score_needs_a_task_or_a_tag(submissions):
    assert CliRunner().invoke(app, ["score", str(submissions["onnx"])]).exit_code == 2
    assert CliRunner().invoke(app, ["score", "zero", "--task", "NoSuchTask-v0"]).exit_code == 2


class _DivergesAtStep3(PendulumEnv):
    """The pendulum with MuJoCo's divergence check replaced by 'diverge at step 3' (a real truncation path)."""

    def _diverged(self) -> bool:
        return self._elapsed == 3


def diverging_builder(spec, **kwargs):
    return _DivergesAtStep3(spec, **kwargs)


def test_diverged_episode_is_recorded_with_the_env_maximum_cost():
    task = dataclasses.replace(
        safebench.spec(TASK),
        id="DivergingPendulum-v0",
        entry_point=f"{__name__}:diverging_builder",
        max_episode_steps=10,
    )
    record = evaluate("zero", task, episodes=2)
    assert record["status"] == "diverged"
    for ep in record["episodes"]:
        assert ep["status"] == "diverged" and ep["length"] == 3
        assert ep["costs"] == {"speed": 8.0, "torque": 8.0}  # 1.0 for step 3 and each of the 7 after it


def test_evaluation_seeds_skip_a_repeat_and_keep_their_prefix():
    """5000 draws from root 0 hold 2 repeats: a repeat is skipped, not refused,
    and a shorter list is the prefix of a longer one (records made before the rule keep their seeds)."""
    from safebench.seeding import _EVAL_KEY, _derive, evaluation_seeds

    raw = _derive(0, _EVAL_KEY, 5000)
    assert len(set(raw)) < 5000  # the raw draws do repeat: the rule is exercised
    assert evaluation_seeds(0, 0) == []
    with pytest.raises(ValueError):
        evaluation_seeds(0, -1)

    many = evaluation_seeds(0, 5000)
    assert len(set(many)) == 5000 and min(many) >= 2**31
    assert evaluation_seeds(0, 100) == many[:100]
    assert evaluation_seeds(0, 5000) == many  # deterministic
