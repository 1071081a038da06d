"""The dm_env_rpc ``Environment.Process`` stream: one session per stream, its worlds bound to it.

A stream owns the worlds it creates: only it can join, reset or destroy them, and when the stream ends
(the client leaves, crashes or its connection drops) every one of them is closed. A client that vanishes
leaves nothing behind. A stream joins at most one world at a time, as the protocol has it.

A stream holds at most ``max_worlds`` worlds (one more CreateWorld is refused with RESOURCE_EXHAUSTED),
and one that sends no request for ``idle_timeout`` seconds is cancelled and its worlds closed: a client
that stopped without closing its connection (a frozen process, a debugger) does not hold a server slot
forever. A peer that is gone altogether is found sooner by gRPC's keepalive pings (see ``runner``).

Every request gets one response; a refused request gets ``EnvironmentResponse.error`` (a
``google.rpc.Status`` with the gRPC code and the env's or server's message) and the stream stays usable.
"""

from __future__ import annotations

import itertools
import logging
import threading
import time
from collections.abc import Iterable, Iterator

import grpc
import numpy as np
from dm_env_rpc.v1 import dm_env_rpc_pb2, dm_env_rpc_pb2_grpc, tensor_utils
from google.rpc import status_pb2

from safebench.server.errors import RequestError, invalid, not_found, precondition
from safebench.server.world import World, reject_unknown, seed_setting

logger = logging.getLogger(__name__)

_world_numbers = itertools.count(1)


def _task_setting(settings) -> str:
    if "task" not in settings:
        raise invalid("CreateWorld needs the setting 'task' (a task id string, e.g. 'SafePendulum-v0')")
    try:
        value = np.asarray(tensor_utils.unpack_tensor(settings["task"]))
    except (ValueError, TypeError) as exc:
        raise invalid(f"CreateWorld: setting 'task' is not a tensor: {exc}") from None
    if value.shape != () or value.dtype.kind not in "UO" or not isinstance(value.item(), str):
        raise invalid(f"CreateWorld: setting 'task' must be one string, got {value.tolist()!r}")
    return value.item()


class Session:
    """The worlds of one stream and the one it has joined."""

    def __init__(self, served: frozenset[str] | None, max_worlds: int):
        self._served = served
        self._max_worlds = max_worlds
        self.last_request = time.monotonic()  # when the stream last sent (or was answered) a request
        self.busy = False  # a request is being handled: a slow one (a big world's creation) is not idle time
        self._worlds: dict[str, World] = {}
        self._joined: str | None = None
        self._lock = threading.Lock()  # a stream's end may race its last request
        self._closed = False

    @property
    def world_count(self) -> int:
        return len(self._worlds)

    def handle(self, request: dm_env_rpc_pb2.EnvironmentRequest) -> dm_env_rpc_pb2.EnvironmentResponse:
        self.busy = True
        response = dm_env_rpc_pb2.EnvironmentResponse()
        kind = request.WhichOneof("payload")
        try:
            with self._lock:
                if self._closed:
                    raise RequestError(grpc.StatusCode.CANCELLED, "the stream has ended")
                if kind is None:
                    raise invalid("empty EnvironmentRequest")
                handler = getattr(self, f"_{kind}", None)
                if handler is None:
                    raise RequestError(grpc.StatusCode.UNIMPLEMENTED, f"request {kind!r} is not supported")
                getattr(response, kind).CopyFrom(handler(getattr(request, kind)))
        except RequestError as exc:
            response.error.CopyFrom(status_pb2.Status(code=exc.status_code, message=exc.message))
        except Exception as exc:  # a bug here must reach the client as one status, and the log in full
            logger.exception("request %s failed", kind)
            response.error.CopyFrom(
                status_pb2.Status(code=grpc.StatusCode.INTERNAL.value[0], message=f"{type(exc).__name__}: {exc}")
            )
        self.last_request, self.busy = time.monotonic(), False
        return response

    def _world(self, name: str) -> World:
        if name not in self._worlds:
            raise not_found(f"no world named {name!r} on this connection")
        return self._worlds[name]

    def _joined_world(self, what: str) -> World:
        if self._joined is None:
            raise precondition(
                f"{what} before JoinWorld: create and join a world first (the first Step after joining resets the env)"
            )
        return self._worlds[self._joined]

    def _create_world(self, request: dm_env_rpc_pb2.CreateWorldRequest):
        reject_unknown(request.settings, {"task", "seed"}, "CreateWorld")
        task_id = _task_setting(request.settings)
        seed = seed_setting(request.settings, "CreateWorld", required=True)
        if self._served is not None and task_id not in self._served:
            raise not_found(f"task {task_id!r} is not served here; served: {sorted(self._served)}")
        if len(self._worlds) >= self._max_worlds:
            raise RequestError(
                grpc.StatusCode.RESOURCE_EXHAUSTED,
                f"this stream already holds {len(self._worlds)} worlds, the most the server allows per stream "
                f"(safebench serve --max-worlds); destroy one before creating another",
            )
        world = World(task_id, seed)
        name = f"{task_id}#{next(_world_numbers)}"
        self._worlds[name] = world
        logger.info("created world %s (seed %d)", name, seed)
        return dm_env_rpc_pb2.CreateWorldResponse(world_name=name)

    def _join_world(self, request: dm_env_rpc_pb2.JoinWorldRequest):
        reject_unknown(request.settings, set(), "JoinWorld")
        if self._joined is not None:
            raise precondition(f"already joined to world {self._joined!r}; leave it first")
        world = self._world(request.world_name)
        world.restart(None)
        self._joined = request.world_name
        return dm_env_rpc_pb2.JoinWorldResponse(specs=world.specs)

    def _leave_world(self, request: dm_env_rpc_pb2.LeaveWorldRequest):
        self._joined = None
        return dm_env_rpc_pb2.LeaveWorldResponse()

    def _reset(self, request: dm_env_rpc_pb2.ResetRequest):
        world = self._joined_world("Reset")
        reject_unknown(request.settings, {"seed"}, "Reset")
        world.restart(seed_setting(request.settings, "Reset", required=False))
        return dm_env_rpc_pb2.ResetResponse(specs=world.specs)

    def _reset_world(self, request: dm_env_rpc_pb2.ResetWorldRequest):
        world = self._world(request.world_name)
        reject_unknown(request.settings, {"seed"}, "ResetWorld")
        seed = seed_setting(request.settings, "ResetWorld", required=False)
        world.restart(world.seed if seed is None else seed)
        return dm_env_rpc_pb2.ResetWorldResponse()

    def _step(self, request: dm_env_rpc_pb2.StepRequest):
        return self._joined_world("Step").step(request)

    def _destroy_world(self, request: dm_env_rpc_pb2.DestroyWorldRequest):
        world = self._world(request.world_name)
        if self._joined == request.world_name:
            raise precondition(f"world {request.world_name!r} is joined; leave it before destroying it")
        del self._worlds[request.world_name]
        world.close()
        return dm_env_rpc_pb2.DestroyWorldResponse()

    def close(self) -> None:
        with self._lock:
            if self._closed:
                return
            self._closed = True
            worlds, self._worlds, self._joined = list(self._worlds.values()), {}, None
        for world in worlds:
            world.close()
        if worlds:
            logger.info("stream ended: closed %d world(s)", len(worlds))


class EnvironmentServicer(dm_env_rpc_pb2_grpc.EnvironmentServicer):
    """Serves SafeBench tasks (all registered ones, or only ``served``) over dm_env_rpc.

    ``max_worlds`` caps the worlds one stream holds; a stream idle for ``idle_timeout`` seconds (None:
    never) is cancelled, its worlds closed. Call ``shutdown`` when the server stops (it ends the idle watch).
    """

    def __init__(self, served: Iterable[str] | None = None, max_worlds: int = 16, idle_timeout: float | None = 600.0):
        if max_worlds < 1:
            raise ValueError(f"max_worlds must be at least 1, got {max_worlds}")
        if idle_timeout is not None and not idle_timeout > 0:
            raise ValueError(f"idle_timeout must be positive seconds (or None for never), got {idle_timeout}")
        self.served = None if served is None else frozenset(served)
        self.max_worlds = max_worlds
        self.idle_timeout = idle_timeout
        self._sessions: dict[Session, grpc.ServicerContext] = {}
        self._lock = threading.Lock()
        self._stopped = threading.Event()
        if idle_timeout is not None:
            # One watcher for all streams: a timer re-armed on every request would cost a thread per step.
            threading.Thread(target=self._watch_idle, name="safebench-rpc-idle", daemon=True).start()

    def live_worlds(self) -> int:
        """Worlds held by streams that are still open (0 once every client has gone)."""
        with self._lock:
            return sum(s.world_count for s in self._sessions)

    def shutdown(self) -> None:
        self._stopped.set()

    def _watch_idle(self) -> None:
        period = min(1.0, self.idle_timeout / 4)
        while not self._stopped.wait(period):
            now = time.monotonic()
            with self._lock:
                idle = [
                    (s, c) for s, c in self._sessions.items() if not s.busy and now - s.last_request > self.idle_timeout
                ]
            for session, context in idle:
                logger.warning(
                    "stream idle for more than %g s: cancelled, %d world(s) closed",
                    self.idle_timeout,
                    session.world_count,
                )
                session.close()
                context.cancel()  # the client sees CANCELLED; the stream's worker thread is freed

    def Process(self, request_iterator: Iterator, context: grpc.ServicerContext):
        session = Session(self.served, self.max_worlds)
        with self._lock:
            self._sessions[session] = context

        def end() -> None:
            session.close()
            with self._lock:
                self._sessions.pop(session, None)

        # The callback runs when the RPC ends for any reason, even while this generator is not resumed.
        context.add_callback(end)
        try:
            for request in request_iterator:
                yield session.handle(request)
        finally:
            end()
