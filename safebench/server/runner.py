"""Start a dm_env_rpc gRPC server for SafeBench tasks."""

from __future__ import annotations

import logging
from collections.abc import Iterable
from concurrent import futures
from dataclasses import dataclass

import grpc
from dm_env_rpc.v1 import dm_env_rpc_pb2_grpc

from safebench.registry import spec
from safebench.server.defaults import (
    DEFAULT_HOST,
    DEFAULT_IDLE_TIMEOUT,
    DEFAULT_MAX_CLIENTS,
    DEFAULT_MAX_WORLDS,
    DEFAULT_PORT,
)
from safebench.server.servicer import EnvironmentServicer

logger = logging.getLogger(__name__)


_OPTIONS = [
    # gRPC sets SO_REUSEPORT by default, so a second server on a taken port would bind silently and share
    # (or steal) its connections; without it the second bind fails and start_server says so.
    ("grpc.so_reuseport", 0),
    # Ping a quiet connection every 30 s and drop it when no answer comes in 10 s: a client whose host or
    # network vanished (no FIN, no RST) loses its stream, and so its worlds, within a minute.
    ("grpc.keepalive_time_ms", 30_000),
    ("grpc.keepalive_timeout_ms", 10_000),
    ("grpc.keepalive_permit_without_calls", 1),
    ("grpc.http2.max_pings_without_data", 0),  # a long-lived stream may be quiet between episodes
]


@dataclass
class RunningServer:
    server: grpc.Server
    servicer: EnvironmentServicer
    host: str
    port: int

    @property
    def address(self) -> str:
        return f"{self.host}:{self.port}"

    def stop(self, grace: float | None = 1.0) -> None:
        """Stop serving: open streams are cancelled (their worlds closed) after ``grace`` seconds.

        A server left running keeps its worker threads, and so the interpreter, alive at exit while a
        client stream is open: stop it, or use it as a context manager.
        """
        self.server.stop(grace).wait()
        self.servicer.shutdown()

    def __enter__(self) -> RunningServer:
        return self

    def __exit__(self, *exc) -> None:
        self.stop()


def start_server(
    tasks: Iterable[str] | None = None,
    host: str = DEFAULT_HOST,
    port: int = DEFAULT_PORT,
    max_clients: int = DEFAULT_MAX_CLIENTS,
    max_worlds: int = DEFAULT_MAX_WORLDS,
    idle_timeout: float | None = DEFAULT_IDLE_TIMEOUT,
) -> RunningServer:
    """Start serving (returns at once; ``port=0`` picks a free port, see ``.port``).

    ``tasks`` restricts the worlds a client may create (every id is checked now: an unknown one raises
    ``RegistryError``); None serves every registered task. Each open stream holds one worker thread, so
    at most ``max_clients`` streams run at once; one more is refused with RESOURCE_EXHAUSTED, not queued.
    A stream holds at most ``max_worlds`` worlds, and one that sends nothing for ``idle_timeout`` seconds
    (None: never) is cancelled and its worlds closed. A port another server holds raises ``OSError``.

    Actions are checked against the bounds the specs publish: a value outside them is refused with
    INVALID_ARGUMENT (the in-process env would clip it), so a client clips before sending.
    """
    served = None if tasks is None else [spec(t).id for t in tasks]
    if max_clients < 1:
        raise ValueError(f"max_clients must be at least 1, got {max_clients}")
    servicer = EnvironmentServicer(served, max_worlds=max_worlds, idle_timeout=idle_timeout)
    server = grpc.server(
        futures.ThreadPoolExecutor(max_workers=max_clients, thread_name_prefix="safebench-rpc"),
        maximum_concurrent_rpcs=max_clients,
        options=_OPTIONS,
    )
    dm_env_rpc_pb2_grpc.add_EnvironmentServicer_to_server(servicer, server)
    try:
        bound = server.add_insecure_port(f"{host}:{port}")
    except RuntimeError as exc:  # newer grpcio raises; older ones return 0
        servicer.shutdown()
        raise OSError(f"cannot bind {host}:{port} (is another server on that port?): {exc}") from None
    if bound == 0:
        servicer.shutdown()
        raise OSError(f"cannot bind {host}:{port} (is another server on that port?)")
    server.start()
    logger.info("dm_env_rpc server on %s:%d", host, bound)
    return RunningServer(server=server, servicer=servicer, host=host, port=bound)
