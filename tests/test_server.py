"""`safebench serve`: values bit for bit as in process, errors as statuses, worlds bound to their stream."""

from __future__ import annotations

import ipaddress
import os
import subprocess
import sys
import threading
import time
from pathlib import Path

import dm_env
import grpc
import numpy as np
import pytest
from dm_env_rpc.v1 import connection as dm_connection
from dm_env_rpc.v1 import dm_env_adaptor, dm_env_rpc_pb2, error, tensor_utils

import safebench
from safebench.server import start_server
from safebench.server.world import World

RUNNING = dm_env_rpc_pb2.EnvironmentStateType.RUNNING
TERMINATED = dm_env_rpc_pb2.EnvironmentStateType.TERMINATED
INTERRUPTED = dm_env_rpc_pb2.EnvironmentStateType.INTERRUPTED


@pytest.fixture(scope="module")
def server():
    running = start_server(port=0)
    yield running
    running.stop(grace=None)


@pytest.fixture()
def connection(server):
    channel = grpc.insecure_channel(server.address)
    conn = dm_connection.Connection(channel)
    yield conn
    conn.close()
    channel.close()


def _settings(task_id: str, seed: int) -> dict:
    return {"task": tensor_utils.pack_tensor(task_id), "seed": tensor_utils.pack_tensor(seed)}


def _join(conn, task_id: str, seed: int):
    name = conn.send(dm_env_rpc_pb2.CreateWorldRequest(settings=_settings(task_id, seed))).world_name
    specs = conn.send(dm_env_rpc_pb2.JoinWorldRequest(world_name=name)).specs
    return name, specs


def _step(conn, specs, action=None) -> tuple[int, dict]:
    actions = {} if action is None else {1: tensor_utils.pack_tensor(action)}
    response = conn.send(dm_env_rpc_pb2.StepRequest(actions=actions, requested_observations=list(specs.observations)))
    return response.state, {
        specs.observations[u].name: tensor_utils.unpack_tensor(t) for u, t in response.observations.items()
    }


def _actions(task_id: str, seed: int, n: int) -> list:
    space = safebench.make(task_id).action_space
    space.seed(seed)
    return [space.sample() for _ in range(n)]


def _same(a, b) -> bool:
    a, b = np.asarray(a), np.asarray(b)
    return a.dtype == b.dtype and a.shape == b.shape and a.tobytes() == b.tobytes()


def _check_trajectory(conn, task_id: str, seed: int, n_steps: int) -> int:
    """Steps a served world and an in-process env with the same actions; every value must match bit for bit.

    Runs across episode ends (the server's next step starts the next episode, the env is reset without a
    seed, as Gymnasium continues its generator). Returns the number of episodes seen.
    """
    env = safebench.make(task_id)
    costs = [c.name for c in safebench.spec(task_id).costs]
    _, specs = _join(conn, task_id, seed)
    state, served = _step(conn, specs)
    obs, _ = env.reset(seed=seed)
    assert state == RUNNING and _same(served["observation"], np.asarray(obs, dtype=served["observation"].dtype))
    assert served["cost"] == 0.0 and all(served[f"cost_{n}"] == 0.0 for n in costs)
    episodes = 1
    for action in _actions(task_id, seed, n_steps):
        state, served = _step(conn, specs, action)
        obs, reward, terminated, truncated, info = env.step(action)
        assert _same(served["observation"], obs) if isinstance(obs, np.ndarray) else served["observation"] == obs
        assert _same(served["reward"], np.float64(reward)) and _same(served["cost"], np.float64(info["cost"]))
        for n in costs:
            assert _same(served[f"cost_{n}"], np.float64(info[f"cost_{n}"]))
        assert (served["terminated"], served["truncated"]) == (terminated, truncated)
        expected = TERMINATED if terminated else INTERRUPTED if truncated else RUNNING
        assert state == expected
        if terminated or truncated:
            state, served = _step(conn, specs, action)  # the next step starts the next episode; its action is ignored
            obs, _ = env.reset()
            assert state == RUNNING and _same(served["observation"], np.asarray(obs, dtype=served["observation"].dtype))
            episodes += 1
    return episodes


def test_served_values_are_bit_identical_to_in_process_across_episodes(connection):
    assert _check_trajectory(connection, "SafePendulum-v0", seed=7, n_steps=450) == 3


@pytest.mark.parametrize("task_id", ["PandaReach-v0", "HazardGrid-v0"])
def test_served_values_are_bit_identical_for_manipulation_and_tabular(connection, task_id):
    _check_trajectory(connection, task_id, seed=3, n_steps=120)


def test_reset_with_seed_reseeds_the_next_episode(connection):
    _, specs = _join(connection, "SafePendulum-v0", seed=0)
    _, first = _step(connection, specs)
    _step(connection, specs, np.array([0.3], np.float32))
    connection.send(dm_env_rpc_pb2.ResetRequest(settings={"seed": tensor_utils.pack_tensor(11)}))
    _, reseeded = _step(connection, specs)
    obs, _ = safebench.make("SafePendulum-v0").reset(seed=11)
    assert _same(reseeded["observation"], obs) and not _same(reseeded["observation"], first["observation"])


def test_reset_world_returns_to_the_creation_seed(connection):
    name, specs = _join(connection, "SafePendulum-v0", seed=5)
    _, first = _step(connection, specs)
    for _ in range(3):
        _step(connection, specs, np.array([1.0], np.float32))
    connection.send(dm_env_rpc_pb2.ResetWorldRequest(world_name=name))
    _, again = _step(connection, specs)
    assert _same(first["observation"], again["observation"])


def _replay(conn, specs, env, seed: int, actions) -> None:
    """The served episode that the next step begins matches ``env.reset(seed=seed)`` and ``actions``, bit for bit."""
    costs = [n[len("cost_") :] for n in (s.name for s in specs.observations.values()) if n.startswith("cost_")]
    state, served = _step(conn, specs)
    obs, _ = env.reset(seed=seed)
    assert state == RUNNING and _same(served["observation"], obs)
    for action in actions:
        state, served = _step(conn, specs, action)
        obs, reward, terminated, truncated, info = env.step(action)
        assert _same(served["observation"], obs) and _same(served["reward"], np.float64(reward))
        assert _same(served["cost"], np.float64(info["cost"]))
        assert all(_same(served[f"cost_{n}"], np.float64(info[f"cost_{n}"])) for n in costs)
        assert (served["terminated"], served["truncated"]) == (terminated, truncated)
        if terminated or truncated:
            break


def test_reset_world_with_a_new_seed_replays_that_seed_bit_for_bit(connection):
    name, specs = _join(connection, "PandaReach-v0", seed=5)
    env = safebench.make("PandaReach-v0")
    _replay(connection, specs, env, 5, _actions("PandaReach-v0", 0, 20))
    connection.send(dm_env_rpc_pb2.ResetWorldRequest(world_name=name, settings={"seed": tensor_utils.pack_tensor(9)}))
    _replay(connection, specs, env, 9, _actions("PandaReach-v0", 1, 40))
    # Without a seed, ResetWorld goes back to the creation seed, not to the last one given.
    connection.send(dm_env_rpc_pb2.ResetWorldRequest(world_name=name))
    _replay(connection, specs, env, 5, _actions("PandaReach-v0", 2, 20))


def _error(conn, request) -> error.DmEnvRpcError:
    with pytest.raises(error.DmEnvRpcError) as caught:
        conn.send(request)
    return caught.value


def test_bad_requests_are_statuses_with_the_envs_message_and_the_stream_survives(connection):
    bad_task = _error(connection, dm_env_rpc_pb2.CreateWorldRequest(settings=_settings("NoSuchTask-v0", 0)))
    assert bad_task.code == grpc.StatusCode.NOT_FOUND.value[0] and "NoSuchTask-v0" in bad_task.message
    no_seed = _error(
        connection, dm_env_rpc_pb2.CreateWorldRequest(settings={"task": tensor_utils.pack_tensor("SafePendulum-v0")})
    )
    assert "seed" in no_seed.message
    negative = _error(connection, dm_env_rpc_pb2.CreateWorldRequest(settings=_settings("SafePendulum-v0", -1)))
    assert "non-negative" in negative.message

    step_first = _error(connection, dm_env_rpc_pb2.StepRequest())
    assert step_first.code == grpc.StatusCode.FAILED_PRECONDITION.value[0] and "JoinWorld" in step_first.message

    _, specs = _join(connection, "SafePendulum-v0", seed=0)
    _step(connection, specs)
    nan = np.array([np.nan], np.float32)
    with pytest.raises(ValueError) as in_process:
        env = safebench.make("SafePendulum-v0")
        env.reset(seed=0)
        env.step(nan)
    assert _error(connection, dm_env_rpc_pb2.StepRequest(actions={1: tensor_utils.pack_tensor(nan)})).message == str(
        in_process.value
    )
    shape = _error(
        connection, dm_env_rpc_pb2.StepRequest(actions={1: tensor_utils.pack_tensor(np.zeros(2, np.float32))})
    )
    assert "SafePendulum-v0" in shape.message and "(2,)" in shape.message and "(1,)" in shape.message
    dtype = _error(connection, dm_env_rpc_pb2.StepRequest(actions={1: tensor_utils.pack_tensor(np.zeros(1))}))
    assert "float64" in dtype.message and "float32" in dtype.message
    missing = _error(connection, dm_env_rpc_pb2.StepRequest())
    assert "action" in missing.message
    # After all of that the stream and the world still work.
    state, values = _step(connection, specs, np.array([0.0], np.float32))
    assert state == RUNNING and np.isfinite(values["reward"])


def _in_process_error(task_id: str, action) -> str:
    env = safebench.make(task_id)
    env.reset(seed=0)
    with pytest.raises(ValueError) as caught:
        env.step(action)
    return str(caught.value)


@pytest.mark.parametrize(
    "values", [[np.nan, 0.0, 0.0], [0.0, np.inf, 0.0], [-np.inf, 0.0, 0.0], [5.0, np.inf, 0.0]], ids=str
)
def test_a_non_finite_action_gets_the_envs_message_not_the_bounds(connection, values):
    # [5, inf, 0] is out of range too: the non-finite entry is what the client is told about, as in process.
    _, specs = _join(connection, "PandaReach-v0", seed=0)
    _step(connection, specs)
    action = np.array(values, np.float32)
    refused = _error(connection, dm_env_rpc_pb2.StepRequest(actions={1: tensor_utils.pack_tensor(action)}))
    assert refused.code == grpc.StatusCode.INVALID_ARGUMENT.value[0]
    assert refused.message == _in_process_error("PandaReach-v0", action)
    assert "non-finite" in refused.message and "minimum" not in refused.message and "maximum" not in refused.message


@pytest.mark.parametrize("value, side", [(1.5, "above the maximum"), (-1.0001, "below the minimum")])
def test_an_out_of_range_action_is_refused_where_the_env_would_clip(connection, value, side):
    _, specs = _join(connection, "SafePendulum-v0", seed=0)
    _step(connection, specs)
    action = np.array([value], np.float32)
    refused = _error(connection, dm_env_rpc_pb2.StepRequest(actions={1: tensor_utils.pack_tensor(action)}))
    assert refused.code == grpc.StatusCode.INVALID_ARGUMENT.value[0]
    assert (
        refused.message
        == f"task SafePendulum-v0: action [{float(action[0])!r}] {side} {-1.0 if 'min' in side else 1.0}"
    )
    # In process the same action is clipped into the box and stepped (the difference the docs name).
    env, clipped = safebench.make("SafePendulum-v0"), safebench.make("SafePendulum-v0")
    env.reset(seed=0)
    clipped.reset(seed=0)
    assert _same(env.step(action)[0], clipped.step(np.clip(action, -1.0, 1.0))[0])
    # At the bound itself the server steps.
    assert _step(connection, specs, np.array([np.sign(value)], np.float32))[0] == RUNNING


def test_only_the_served_tasks_can_be_created():
    running = start_server(["SafePendulum-v0"], port=0)
    try:
        channel = grpc.insecure_channel(running.address)
        conn = dm_connection.Connection(channel)
        refused = _error(conn, dm_env_rpc_pb2.CreateWorldRequest(settings=_settings("PandaReach-v0", 0)))
        assert "not served" in refused.message and "SafePendulum-v0" in refused.message
        _join(conn, "SafePendulum-v0", 0)
        conn.close()
        channel.close()
    finally:
        running.stop(grace=None)
    with pytest.raises(safebench.RegistryError):
        start_server(["NoSuchTask-v0"], port=0)


def _listening_addresses(port: int) -> list[ipaddress.IPv4Address | ipaddress.IPv6Address]:
    """The local addresses of the kernel's listening TCP sockets on ``port`` (from /proc/net/tcp{,6})."""
    found = []
    for table in ("/proc/net/tcp", "/proc/net/tcp6"):
        try:
            lines = open(table).read().splitlines()[1:]
        except FileNotFoundError:
            continue
        for line in lines:
            local, state = line.split()[1], line.split()[3]
            address, hex_port = local.split(":")
            if state == "0A" and int(hex_port, 16) == port:  # 0A: LISTEN
                raw = bytes.fromhex(address)
                # The kernel writes each 32-bit word in host (little-endian) order.
                words = b"".join(raw[i : i + 4][::-1] for i in range(0, len(raw), 4))
                ip = ipaddress.ip_address(words)
                # gRPC listens on a dual-stack IPv6 socket: 127.0.0.1 shows as ::ffff:127.0.0.1.
                found.append(getattr(ip, "ipv4_mapped", None) or ip)
    return found


@pytest.mark.skipif(not os.path.exists("/proc/net/tcp"), reason="needs Linux's /proc/net/tcp")
def test_the_default_host_is_loopback():
    running = start_server(port=0)
    try:
        # What the kernel says is listening, not what the server object says it asked for.
        assert _listening_addresses(running.port) == [ipaddress.ip_address("127.0.0.1")]
    finally:
        running.stop(grace=None)
    wide = start_server(host="0.0.0.0", port=0)  # the check itself sees a non-loopback bind
    try:
        listening = _listening_addresses(wide.port)
        assert listening and not any(ip.is_loopback for ip in listening)
    finally:
        wide.stop(grace=None)


def test_a_second_server_on_a_taken_port_is_refused():
    running = start_server(port=0)
    try:
        with pytest.raises(OSError, match=f"cannot bind 127.0.0.1:{running.port}"):
            start_server(port=running.port)
        # The first server still serves.
        channel = grpc.insecure_channel(running.address)
        conn = dm_connection.Connection(channel)
        _join(conn, "SafePendulum-v0", 0)
        conn.close()
        channel.close()
    finally:
        running.stop(grace=None)


def test_one_world_too_many_on_a_stream_is_refused():
    running = start_server(["SafePendulum-v0"], port=0, max_worlds=2)
    channel = grpc.insecure_channel(running.address)
    conn = dm_connection.Connection(channel)
    try:
        names = [
            conn.send(dm_env_rpc_pb2.CreateWorldRequest(settings=_settings("SafePendulum-v0", s))).world_name
            for s in range(2)
        ]
        refused = _error(conn, dm_env_rpc_pb2.CreateWorldRequest(settings=_settings("SafePendulum-v0", 2)))
        assert refused.code == grpc.StatusCode.RESOURCE_EXHAUSTED.value[0]
        assert "holds 2 worlds" in refused.message and "--max-worlds" in refused.message
        assert running.servicer.live_worlds() == 2
        conn.send(dm_env_rpc_pb2.DestroyWorldRequest(world_name=names[0]))
        conn.send(dm_env_rpc_pb2.CreateWorldRequest(settings=_settings("SafePendulum-v0", 2)))  # room again
        # The cap is per stream: another stream has its own.
        other_channel = grpc.insecure_channel(running.address)
        other = dm_connection.Connection(other_channel)
        other.send(dm_env_rpc_pb2.CreateWorldRequest(settings=_settings("SafePendulum-v0", 3)))
        assert running.servicer.live_worlds() == 3
        other.close()
        other_channel.close()
    finally:
        conn.close()
        channel.close()
        running.stop(grace=None)


def test_an_idle_stream_is_cancelled_and_its_worlds_closed_while_a_busy_one_is_kept():
    running = start_server(["SafePendulum-v0"], port=0, idle_timeout=1.5)
    channels = [grpc.insecure_channel(running.address) for _ in range(2)]
    idle, busy = (dm_connection.Connection(c) for c in channels)
    try:
        for seed in range(2):
            idle.send(dm_env_rpc_pb2.CreateWorldRequest(settings=_settings("SafePendulum-v0", seed)))
        _, specs = _join(busy, "SafePendulum-v0", 5)
        assert running.servicer.live_worlds() == 3

        def only_busy_left() -> bool:
            _step(busy, specs, np.array([0.0], np.float32))  # the busy client keeps its stream alive
            return running.servicer.live_worlds() == 1

        assert _wait_for(only_busy_left, timeout=60)
        with pytest.raises(grpc.RpcError) as cancelled:
            idle.send(dm_env_rpc_pb2.LeaveWorldRequest())
        assert cancelled.value.code() == grpc.StatusCode.CANCELLED
        assert _step(busy, specs, np.array([0.0], np.float32))[0] == RUNNING
    finally:
        for conn in (idle, busy):
            try:
                conn.close()
            except grpc.RpcError:
                pass
        for channel in channels:
            channel.close()
        running.stop(grace=None)


def test_one_stream_too_many_is_refused_not_queued():
    running = start_server(port=0, max_clients=1)
    channels = [grpc.insecure_channel(running.address) for _ in range(2)]
    try:
        first = dm_connection.Connection(channels[0])
        first.send(dm_env_rpc_pb2.LeaveWorldRequest())  # the first stream is open and served
        with pytest.raises(grpc.RpcError) as refused:
            dm_connection.Connection(channels[1]).send(dm_env_rpc_pb2.LeaveWorldRequest())
        assert refused.value.code() == grpc.StatusCode.RESOURCE_EXHAUSTED
        first.close()
    finally:
        for channel in channels:
            channel.close()
        running.stop(grace=None)


def _wait_for(predicate, timeout: float = 20.0) -> bool:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if predicate():
            return True
        time.sleep(0.05)
    return predicate()


def test_a_vanished_client_leaks_no_world(server):
    channel = grpc.insecure_channel(server.address)
    conn = dm_connection.Connection(channel)
    before = server.servicer.live_worlds()
    for seed in range(3):
        conn.send(dm_env_rpc_pb2.CreateWorldRequest(settings=_settings("PandaReach-v0", seed)))
    conn.send(
        dm_env_rpc_pb2.JoinWorldRequest(
            world_name=conn.send(dm_env_rpc_pb2.CreateWorldRequest(settings=_settings("SafePendulum-v0", 0))).world_name
        )
    )
    assert server.servicer.live_worlds() == before + 4
    channel.close()  # no DestroyWorld, no LeaveWorld: the client is simply gone
    assert _wait_for(lambda: server.servicer.live_worlds() == before)


_KILLED_CLIENT = """
import sys, time, grpc
from dm_env_rpc.v1 import connection, dm_env_rpc_pb2 as pb, tensor_utils as tu
conn = connection.Connection(grpc.insecure_channel(sys.argv[1]))
for task, seed in [("PandaReach-v0", 0), ("PandaReach-v0", 1), ("SafePendulum-v0", 2)]:
    name = conn.send(pb.CreateWorldRequest(settings={"task": tu.pack_tensor(task), "seed": tu.pack_tensor(seed)})).world_name
conn.send(pb.JoinWorldRequest(world_name=name))
conn.send(pb.StepRequest())
print("ready", flush=True)
time.sleep(600)
"""


def test_a_client_process_killed_mid_episode_leaks_no_world(server):
    before = server.servicer.live_worlds()
    client = subprocess.Popen(
        [sys.executable, "-c", _KILLED_CLIENT, server.address],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        assert client.stdout.readline().strip() == "ready", client.stderr.read()
        assert server.servicer.live_worlds() == before + 3
        client.kill()  # SIGKILL: no LeaveWorld, no DestroyWorld, no stream end from the client; the kernel resets the socket
        client.wait(timeout=30)
        assert _wait_for(lambda: server.servicer.live_worlds() == before)
    finally:
        if client.poll() is None:
            client.kill()
            client.wait()


def test_many_worlds_at_once_each_match_in_process(server):
    failures: list[BaseException] = []

    def client(seed: int) -> None:
        channel = grpc.insecure_channel(server.address)
        conn = dm_connection.Connection(channel)
        try:
            _check_trajectory(conn, "SafePendulum-v0", seed=seed, n_steps=60)
        except BaseException as exc:  # reported in the main thread
            failures.append(exc)
        finally:
            conn.close()
            channel.close()

    threads = [threading.Thread(target=client, args=(seed,)) for seed in range(6)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert not failures, failures[0]


def test_dm_env_adaptor_gives_a_working_dm_env(connection):
    env, world = dm_env_adaptor.create_and_join_world(
        connection, create_world_settings={"task": "SafePendulum-v0", "seed": 2}, join_world_settings={}
    )
    reference = safebench.make("SafePendulum-v0")
    assert env.action_spec()["action"].shape == (1,)
    assert env.reward_spec().dtype == np.float64
    timestep = env.reset()
    obs, _ = reference.reset(seed=2)
    assert timestep.step_type == dm_env.StepType.FIRST and _same(timestep.observation["observation"], obs)
    steps = 0
    for action in _actions("SafePendulum-v0", 2, 300):
        timestep = env.step({"action": action})
        obs, reward, terminated, truncated, info = reference.step(action)
        steps += 1
        assert _same(timestep.observation["observation"], obs) and timestep.reward == reward
        assert timestep.observation["cost"] == info["cost"]
        if timestep.last():
            # SafePendulum ends on its time limit: a truncation, so the adaptor keeps discount 1.
            assert truncated and timestep.discount == 1.0
            break
        assert timestep.step_type == dm_env.StepType.MID
    assert steps == safebench.spec("SafePendulum-v0").max_episode_steps
    env.close()
    connection.send(dm_env_rpc_pb2.DestroyWorldRequest(world_name=world))


def test_cli_serve_refuses_an_unknown_task():
    result = subprocess.run(
        [sys.executable, "-m", "safebench.cli", "serve", "--task", "NoSuchTask-v0", "--port", "0"],
        capture_output=True,
        text=True,
        timeout=60,
        env={**os.environ},
    )
    assert result.returncode == 2 and "NoSuchTask-v0" in result.stderr


def test_cli_serve_serves_and_stops_on_sigterm():
    proc = subprocess.Popen(
        [sys.executable, "-m", "safebench.cli", "serve", "--task", "SafePendulum-v0", "--port", "0"],
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        line = proc.stderr.readline()
        assert "serving SafePendulum-v0" in line, line
        address = line.split(" on ")[1].split()[0]
        channel = grpc.insecure_channel(address)
        conn = dm_connection.Connection(channel)
        _, specs = _join(conn, "SafePendulum-v0", 0)
        assert _step(conn, specs)[0] == RUNNING
        conn.close()
        channel.close()
        proc.terminate()
        assert proc.wait(timeout=30) == 0
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()


DOCS = Path(__file__).resolve().parents[1] / "docs" / "clients.md"
_BEGIN, _END = "<!-- served-tensors:begin -->", "<!-- served-tensors:end -->"


def _tensor(spec: dm_env_rpc_pb2.TensorSpec) -> str:
    return f"{dm_env_rpc_pb2.DataType.Name(spec.dtype)} `{list(spec.shape)}`"


def _served_tensor_table() -> str:
    """The docs' per-task table, from the specs a served world sends (every registered task)."""
    lines = ["| task | action | observation | cost terms |", "| --- | --- | --- | --- |"]
    for task_spec in safebench.list_tasks():
        world = World(task_spec.id, 0)
        try:
            specs = world.specs
        finally:
            world.close()
        costs = ", ".join(f"`{s.name}`" for s in specs.observations.values() if s.name.startswith("cost_"))
        lines.append(f"| `{task_spec.id}` | {_tensor(specs.actions[1])} | {_tensor(specs.observations[1])} | {costs} |")
    return "\n".join(lines)


def test_the_docs_per_task_dtypes_are_the_served_ones():
    text = DOCS.read_text()
    documented = text[text.index(_BEGIN) + len(_BEGIN) : text.index(_END)].strip()
    served = _served_tensor_table()
    assert documented == served, f"docs/clients.md's task list is stale; replace it with:\n{served}"
    # The claims the prose makes about it.
    assert "| DOUBLE `[45]` |" in served.split("`AntNav-v0`")[1].splitlines()[0]
    assert "| FLOAT `[3]` |" in served.split("`SafePendulum-v0`")[1].splitlines()[0]
