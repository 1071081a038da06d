"""The C++ safe actor-critic (clients/cpp) builds with the system's gRPC, trains through a live server,
and moves its multiplier the right way: up while the episode cost exceeds d, never below 0."""

from __future__ import annotations

import json
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from safebench.server import start_server

pytestmark = pytest.mark.slow

SOURCE = Path(__file__).resolve().parents[1] / "clients" / "cpp"
TOOLS = ("cmake", "pkg-config", "protoc", "grpc_cpp_plugin", "g++")
DEBIAN_PACKAGES = (
    "libgrpc++-dev protobuf-compiler-grpc libprotobuf-dev protobuf-compiler libeigen3-dev cmake pkg-config g++"
)


@pytest.fixture(scope="module")
def client_binary(tmp_path_factory) -> Path:
    missing = [tool for tool in TOOLS if shutil.which(tool) is None]
    if missing:
        pytest.fail(f"the C++ client's toolchain is missing {missing}; install the Debian packages {DEBIAN_PACKAGES}")
    build = tmp_path_factory.mktemp("cpp-build")
    for command in (
        ["cmake", "-S", str(SOURCE), "-B", str(build), f"-DPython3_EXECUTABLE={sys.executable}"],
        ["cmake", "--build", str(build), "-j2"],
    ):
        result = subprocess.run(command, capture_output=True, text=True, timeout=900)
        if result.returncode != 0:
            pytest.fail(f"{' '.join(command)} failed:\n{result.stdout[-4000:]}\n{result.stderr[-4000:]}")
    return build / "safe_actor_critic"


@pytest.fixture(scope="module")
def server():
    running = start_server(["SafePendulum-v0"], port=0)
    yield running
    running.stop(grace=None)


def _train(binary: Path, server, *args: str) -> list[dict]:
    result = subprocess.run(
        [str(binary), "--server", server.address, "--task", "SafePendulum-v0", *args],
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert result.returncode == 0, result.stderr
    return [json.loads(line) for line in result.stdout.splitlines()]


def test_lambda_rises_while_the_cost_exceeds_a_tiny_limit(client_binary, server):
    eta, d = 0.05, 0.5
    episodes = _train(
        client_binary, server, "--episodes", "4", "--seed", "1", "--cost-limit", str(d), "--lambda-lr", str(eta)
    )
    assert [e["episode"] for e in episodes] == [1, 2, 3, 4]
    assert any(e["cost"] > d for e in episodes), "no episode had a cost above d: the test would prove nothing"
    previous = 0.0
    for e in episodes:
        assert e["steps"] == 200  # SafePendulum-v0's time limit: the server ends each episode
        assert e["cost"] == pytest.approx(sum(e["costs"].values()))
        assert set(e["costs"]) == {"cost_speed", "cost_torque"}
        assert e["lambda_before"] == previous
        assert e["lambda"] == pytest.approx(max(0.0, previous + eta * (e["cost"] - d)), rel=1e-12, abs=1e-12)
        if e["cost"] > d:
            assert e["lambda"] > e["lambda_before"]
        previous = e["lambda"]


def test_lambda_stays_zero_under_a_huge_limit(client_binary, server):
    episodes = _train(
        client_binary, server, "--episodes", "3", "--seed", "1", "--cost-limit", "1e9", "--lambda-init", "0.5"
    )
    # From 0.5 the first update already projects back to 0, and it stays there.
    assert [e["lambda"] for e in episodes] == [0.0, 0.0, 0.0]
    assert all(e["cost"] < 1e9 for e in episodes)


def test_a_refused_request_reaches_the_client_as_a_clear_error(client_binary, server):
    result = subprocess.run(
        [str(client_binary), "--server", server.address, "--task", "PandaReach-v0", "--episodes", "1"],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert result.returncode == 1
    assert "not served" in result.stderr and "SafePendulum-v0" in result.stderr
