"""Steps per second over dm_env_rpc on loopback next to the in-process env, in one run.

For each task (default ``SafePendulum-v0`` and ``PandaReach-v0``) the same seeded action sequence is
stepped two ways, interleaved in chunks of ``--chunk`` steps (alternating which goes first), each side
until it has been timed for ``--seconds`` (so the faster side runs more chunks, not fewer seconds):

* in process: ``env.step(action)`` on ``safebench.make(task)``;
* over loopback: a Python ``dm_env_rpc`` client (one stream, all observations requested: observation,
  reward, cost and its terms, terminated, truncated) against ``safebench serve`` running in a separate
  process on 127.0.0.1, so the figure includes packing on both sides, gRPC and the server's env step.

Episode ends are handled on both sides (a reset in process, the protocol's episode-starting step over
RPC) and counted in the chunk time on both. On a shared machine other processes only add time, so each
side's figure is the 20th percentile of its per-step chunk times (medians reported too).
``ratio = rpc steps/s / in-process steps/s``.

With ``--cpp-client build/cpp/safe_actor_critic`` it also times the C++ client (``clients/cpp``) training
on ``SafePendulum-v0`` for ``--cpp-episodes`` episodes through the same server: env steps per second of
wall time, the agent's own updates included (they are a few dot products per step).

Run: ``python benchmarks/bench_server.py [--task ID ...] [--seconds 3] [--cpp-client PATH] [--json out.json]``.
"""

from __future__ import annotations

import argparse
import json
import platform
import statistics
import subprocess
import sys
import time

import grpc
import numpy as np
from dm_env_rpc.v1 import connection as dm_connection
from dm_env_rpc.v1 import dm_env_rpc_pb2, tensor_utils

import safebench


def _percentile(values: list[float], q: float) -> float:
    return float(np.percentile(np.asarray(values), q))


def start_server_process(tasks: list[str]) -> tuple[subprocess.Popen, str]:
    args = [sys.executable, "-m", "safebench.cli", "serve", "--port", "0"]
    for task in tasks:
        args += ["--task", task]
    proc = subprocess.Popen(args, stderr=subprocess.PIPE, text=True)
    line = proc.stderr.readline()
    if " on " not in line:
        proc.kill()
        raise RuntimeError(f"safebench serve did not start: {line!r}")
    return proc, line.split(" on ")[1].split()[0]


class InProcess:
    def __init__(self, task_id: str, seed: int):
        self.env = safebench.make(task_id)
        self.env.reset(seed=seed)

    def run(self, actions: list[np.ndarray]) -> None:
        for action in actions:
            _, _, terminated, truncated, _ = self.env.step(action)
            if terminated or truncated:
                self.env.reset()


class OverRpc:
    def __init__(self, address: str, task_id: str, seed: int):
        self.channel = grpc.insecure_channel(address)
        self.conn = dm_connection.Connection(self.channel)
        settings = {"task": tensor_utils.pack_tensor(task_id), "seed": tensor_utils.pack_tensor(seed)}
        name = self.conn.send(dm_env_rpc_pb2.CreateWorldRequest(settings=settings)).world_name
        self.specs = self.conn.send(dm_env_rpc_pb2.JoinWorldRequest(world_name=name)).specs
        self.uids = list(self.specs.observations)
        self._request({})  # the episode-starting step

    def _request(self, actions) -> int:
        response = self.conn.send(dm_env_rpc_pb2.StepRequest(actions=actions, requested_observations=self.uids))
        # Unpack every observation, as a client must to use them.
        for tensor in response.observations.values():
            tensor_utils.unpack_tensor(tensor)
        return response.state

    def run(self, actions: list[np.ndarray]) -> None:
        for action in actions:
            if self._request({1: tensor_utils.pack_tensor(action)}) != dm_env_rpc_pb2.EnvironmentStateType.RUNNING:
                self._request({})

    def close(self) -> None:
        self.conn.close()
        self.channel.close()


def bench(address: str, task_id: str, seconds: float, chunk: int, seed: int = 0) -> dict:
    space = safebench.make(task_id).action_space
    space.seed(seed)
    local, remote = InProcess(task_id, seed), OverRpc(address, task_id, seed)
    times: dict[str, list[float]] = {"in_process": [], "rpc": []}
    spent = {"in_process": 0.0, "rpc": 0.0}
    turn = 0
    # Each side has its own budget: a side that has had its seconds sits out the remaining chunks.
    while min(spent.values()) < seconds:
        actions = [space.sample() for _ in range(chunk)]
        sides = [("in_process", local), ("rpc", remote)]
        for name, side in sides if turn % 2 == 0 else reversed(sides):
            if spent[name] >= seconds:
                continue
            t0 = time.perf_counter()
            side.run(actions)
            elapsed = time.perf_counter() - t0
            spent[name] += elapsed
            times[name].append(elapsed / chunk * 1e6)
        turn += 1
    remote.close()
    row = {"task": task_id, "chunk_steps": chunk}
    for name, values in times.items():
        row[f"{name}_chunks"] = len(values)
        row[f"{name}_seconds"] = round(spent[name], 2)
        row[f"{name}_us"] = round(_percentile(values, 20), 1)
        row[f"{name}_us_median"] = round(statistics.median(values), 1)
        row[f"{name}_steps_per_s"] = round(1e6 / _percentile(values, 20), 1)
    row["ratio"] = round(row["rpc_steps_per_s"] / row["in_process_steps_per_s"], 3)
    row["overhead_us"] = round(row["rpc_us"] - row["in_process_us"], 1)
    return row


def bench_cpp(binary: str, address: str, episodes: int) -> dict:
    t0 = time.perf_counter()
    result = subprocess.run(
        [binary, "--server", address, "--task", "SafePendulum-v0", "--episodes", str(episodes)],
        capture_output=True,
        text=True,
        check=True,
    )
    elapsed = time.perf_counter() - t0
    steps = sum(json.loads(line)["steps"] for line in result.stdout.splitlines())
    return {
        "task": "SafePendulum-v0",
        "client": "C++ safe_actor_critic",
        "steps": steps,
        "wall_s": round(elapsed, 2),
        "steps_per_s": round(steps / elapsed, 1),
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--task", action="append", help="task id (repeatable)")
    parser.add_argument("--seconds", type=float, default=3.0, help="measured seconds per side and task")
    parser.add_argument("--chunk", type=int, default=50, help="steps per timed chunk")
    parser.add_argument("--cpp-client", help="path of the built clients/cpp safe_actor_critic, to time it too")
    parser.add_argument("--cpp-episodes", type=int, default=20)
    parser.add_argument("--json", help="write the rows here")
    args = parser.parse_args()
    tasks = args.task or ["SafePendulum-v0", "PandaReach-v0"]
    served = sorted(set(tasks) | ({"SafePendulum-v0"} if args.cpp_client else set()))
    proc, address = start_server_process(served)
    cpp = None
    try:
        rows = [bench(address, task, args.seconds, args.chunk) for task in tasks]
        if args.cpp_client:
            cpp = bench_cpp(args.cpp_client, address, args.cpp_episodes)
    finally:
        proc.terminate()
        proc.wait(timeout=30)
    print(f"{'task':<18}{'in-process steps/s':>20}{'loopback steps/s':>18}{'ratio':>8}{'overhead us/step':>18}")
    for r in rows:
        print(
            f"{r['task']:<18}{r['in_process_steps_per_s']:>20.0f}{r['rpc_steps_per_s']:>18.0f}"
            f"{r['ratio']:>8.3f}{r['overhead_us']:>18.1f}"
        )
    if cpp:
        print(
            f"C++ client on {cpp['task']}: {cpp['steps_per_s']:.0f} steps/s ({cpp['steps']} steps in {cpp['wall_s']} s)"
        )
    if args.json:
        meta = {"python": platform.python_version(), "platform": platform.platform(), "grpcio": grpc.__version__}
        with open(args.json, "w") as f:
            json.dump({"meta": meta, "rows": rows, "cpp_client": cpp}, f, indent=2)


if __name__ == "__main__":
    main()
