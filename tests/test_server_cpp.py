"""The C++ safe actor-critic (clients/cpp) builds with the system's gRPC, trains through a live server,
and moves its multiplier the right way: up while the episode cost exceeds d, never below 0."""

from __future__ import annotations

import json
import shutil
import socket
import subprocess
import sys
from pathlib import Path

import pytest

from safebench.server import start_server

# The first test to use the module's one build pays for it (minutes on two cores), above pytest's global timeout.
pytestmark = [pytest.mark.slow, pytest.mark.timeout(900)]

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


def test_a_server_killed_mid_run_ends_the_client_with_a_clear_error(client_binary):
    # The server must be its own process to die like a crashed one (SIGKILL: no stream is ended cleanly).
    server = subprocess.Popen(
        [sys.executable, "-m", "safebench.cli", "serve", "--task", "SafePendulum-v0", "--port", "0"],
        stderr=subprocess.PIPE,
        text=True,
    )
    client = None
    try:
        line = server.stderr.readline()
        address = line.split(" on ")[1].split()[0]
        client = subprocess.Popen(
            [str(client_binary), "--server", address, "--episodes", "1000"],
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
        )
        assert json.loads(client.stdout.readline())["episode"] == 1  # mid-run: an episode is done
        server.kill()
        server.wait(timeout=30)
        _, stderr = client.communicate(timeout=60)
        # Exit 1 with the client's own message, not an abort (SIGABRT, -6) from gRPC's API-misuse check.
        assert client.returncode == 1, stderr
        assert "lost the connection to the server at " + address in stderr, stderr
        assert "API misuse" not in stderr
    finally:
        for proc in (client, server):
            if proc is not None and proc.poll() is None:
                proc.kill()
                proc.wait()


def test_no_server_is_reported_as_a_connection_failure(client_binary):
    with socket.socket() as probe:  # a port that nothing listens on once the probe closes
        probe.bind(("127.0.0.1", 0))
        port = probe.getsockname()[1]
    result = subprocess.run(
        [str(client_binary), "--server", f"127.0.0.1:{port}", "--episodes", "1"],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert result.returncode == 1
    assert f"cannot connect to the server at 127.0.0.1:{port}" in result.stderr, result.stderr
    assert "refused a request" not in result.stderr


@pytest.mark.parametrize("seed", ["-1", "abc", "1.5", "1e30", "9223372036854775808", "99999999999999999999999"])
def test_a_bad_seed_is_refused_before_connecting(client_binary, seed):
    result = subprocess.run(
        [str(client_binary), "--server", "127.0.0.1:1", "--seed", seed], capture_output=True, text=True, timeout=60
    )
    assert result.returncode == 2 and "--seed" in result.stderr and seed in result.stderr, result.stderr
