"""`safebench score --shield` and shield files inside a submission bundle."""

from __future__ import annotations

import json

import torch
from typer.testing import CliRunner

import safebench
from safebench.cli import app
from safebench.policy.architectures import build_network, default_architecture, export_onnx
from safebench.shield import ShieldConfig
from safebench.shield.files import save_shield_file

runner = CliRunner()
TASK = "SafePendulum-v1"


def _records(folder):
    return [json.loads(p.read_text()) for p in sorted(folder.glob("*.json"))]


def test_score_with_a_shield_writes_a_shielded_record(tmp_path):
    out = tmp_path / "rec"
    result = runner.invoke(app, ["score", "random", "--task", TASK, "-n", "2", "--out", str(out), "--shield", "budget"])
    assert result.exit_code == 0, result.output
    assert "steps under the fallback" in result.output
    (record,) = _records(out)
    assert record["policy"]["shield"]["monitor"] == "budget"
    assert all("shield" in ep for ep in record["episodes"])
    result = runner.invoke(
        app, ["score", "random", "--task", TASK, "-n", "2", "--out", str(out), "--shield", "lookahead:2"]
    )
    assert result.exit_code == 0, result.output
    assert len(_records(out)) == 2  # another entry, another record


def test_bad_shield_flags_are_one_line_errors(tmp_path):
    for args in (
        ["--shield", "lookahead:zero"],
        ["--shield", "budget", "--fallback", "random"],
        ["--fallback", "zero"],
    ):
        result = runner.invoke(app, ["score", "random", "--task", TASK, "-n", "1", "--out", str(tmp_path), *args])
        assert result.exit_code == 2 and "Traceback" not in result.output, result.output


def test_lookahead_on_a_task_it_cannot_copy_is_refused(tmp_path):
    result = runner.invoke(
        app, ["score", "zero", "--task", "HazardGrid-v0", "-n", "1", "--out", str(tmp_path), "--shield", "lookahead",
              "--fallback", "zero"],
    )  # fmt: skip
    assert result.exit_code == 2 and "refused" in result.output and "MuJoCo" in result.output


def test_a_bundle_carries_a_shield_file(tmp_path):
    bundle = tmp_path / "bundle"
    bundle.mkdir()
    (bundle / "submission.toml").write_text('name = "Shielded net"\n')
    env = safebench.make(TASK)
    torch.manual_seed(0)
    arch = default_architecture(env.observation_space, env.action_space, hidden=(8,))
    export_onnx(build_network(arch, None), arch, None, bundle / "net.onnx", TASK)
    save_shield_file(bundle / f"{TASK}.json", "net.onnx", ShieldConfig("lookahead", k=2), TASK)
    out = tmp_path / "rec"
    result = runner.invoke(app, ["score", str(bundle), "--task", TASK, "-n", "2", "--out", str(out)])
    assert result.exit_code == 0, result.output
    (record,) = _records(out)
    assert record["policy"]["shield"] == {"monitor": "lookahead", "k": 2, "fallback": "scripted", "margin": None}
    assert record["training"]["bundle"]["name"] == "Shielded net"
