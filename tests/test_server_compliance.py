"""dm_env_rpc's own compliance suites against a live `safebench serve` on a free localhost port.

The suites ship inside the dm_env_rpc package (``dm_env_rpc.v1.compliance``); each is subclassed here
once per registered task, so a task whose spaces or values break the protocol fails here by name.
"""

from __future__ import annotations

import grpc
import numpy as np
import pytest
from dm_env_rpc.v1 import connection as dm_connection
from dm_env_rpc.v1 import dm_env_rpc_pb2, tensor_spec_utils, tensor_utils
from dm_env_rpc.v1.compliance import create_destroy_world, join_leave_world, reset, reset_world, step

import safebench
from safebench.server import start_server

_server = None
_channel = None


@pytest.fixture(scope="module", autouse=True)
def live_server():
    # One channel for the module (closing a channel costs ~0.2 s); every test opens its own stream on it.
    global _server, _channel
    # Room for streams the server has not finished closing while the next test opens its own.
    _server = start_server(port=0, max_clients=64)
    _channel = grpc.insecure_channel(_server.address)
    grpc.channel_ready_future(_channel).result(timeout=10)
    yield _server
    _channel.close()
    _server.stop(grace=None)
    _server, _channel = None, None


def _settings(task_id: str, seed: int = 0) -> dict:
    return {"task": tensor_utils.pack_tensor(task_id), "seed": tensor_utils.pack_tensor(seed)}


class _Connected:
    """One stream (connection) per test; a world per test where the suite needs one."""

    task_id: str
    __test__ = False  # the per-task subclasses below are the tests

    def open(self):
        self._connection = dm_connection.Connection(_channel)

    def close(self):
        self._connection.close()

    def create(self) -> str:
        return self._connection.send(dm_env_rpc_pb2.CreateWorldRequest(settings=_settings(self.task_id))).world_name


class _CreateDestroy(_Connected, create_destroy_world.CreateDestroyWorld):
    @property
    def required_world_settings(self):
        return _settings(self.task_id)

    @property
    def invalid_world_settings(self):
        return {"no_such_setting": tensor_utils.pack_tensor(1)}

    @property
    def has_multiple_world_support(self):
        return True

    @property
    def connection(self):
        return self._connection

    def setUp(self):
        super().setUp()
        self.open()

    def tearDown(self):
        self.close()
        super().tearDown()


class _JoinLeave(_Connected, join_leave_world.JoinLeaveWorld):
    @property
    def world_name(self):
        return self._world_name

    @property
    def invalid_join_settings(self):
        return {"no_such_setting": tensor_utils.pack_tensor(1)}

    @property
    def connection(self):
        return self._connection

    def setUp(self):
        super().setUp()
        self.open()
        self._world_name = self.create()

    def tearDown(self):
        try:
            super().tearDown()  # leaves the world
            self._connection.send(dm_env_rpc_pb2.DestroyWorldRequest(world_name=self._world_name))
        finally:
            self.close()


class _Reset(_Connected, reset.Reset):
    @property
    def connection(self):
        return self._connection

    def join_world(self):
        return self._connection.send(dm_env_rpc_pb2.JoinWorldRequest(world_name=self._world_name)).specs

    def setUp(self):
        super().setUp()
        self.open()
        self._world_name = self.create()

    def tearDown(self):
        try:
            self._connection.send(dm_env_rpc_pb2.LeaveWorldRequest())
            self._connection.send(dm_env_rpc_pb2.DestroyWorldRequest(world_name=self._world_name))
        finally:
            self.close()
        super().tearDown()


class _ResetWorld(_Connected, reset_world.ResetWorld):
    @property
    def connection(self):
        return self._connection

    @property
    def world_name(self):
        return self._world_name

    def setUp(self):
        super().setUp()
        self.open()
        self._world_name = self.create()

    def tearDown(self):
        try:
            self._connection.send(dm_env_rpc_pb2.DestroyWorldRequest(world_name=self._world_name))
        finally:
            self.close()
        super().tearDown()


class _Step(_Connected, step.Step):
    @property
    def connection(self):
        return self._connection

    @property
    def specs(self):
        return self._specs

    @property
    def required_actions(self):
        # A valid action (the middle of the range) for the steps the suite sends without one.
        spec = self._specs.actions[1]
        np_type = tensor_utils.data_type_to_np_type(spec.dtype)
        bounds = tensor_spec_utils.bounds(spec)
        middle = (np.asarray(bounds.min) + np.asarray(bounds.max)) / 2
        value = np.broadcast_to(
            np.asarray(np.floor(middle) if np.issubdtype(np_type, np.integer) else middle, dtype=np_type),
            tuple(spec.shape),
        ).copy()
        return {1: tensor_utils.pack_tensor(value, dtype=np_type)}

    def setUp(self):
        super().setUp()
        self.open()
        self._world_name = self.create()
        self._specs = self._connection.send(dm_env_rpc_pb2.JoinWorldRequest(world_name=self._world_name)).specs

    def tearDown(self):
        try:
            self._connection.send(dm_env_rpc_pb2.LeaveWorldRequest())
            self._connection.send(dm_env_rpc_pb2.DestroyWorldRequest(world_name=self._world_name))
        finally:
            self.close()
        super().tearDown()


def _class_name(task_id: str) -> str:
    return "".join(ch for ch in task_id.replace("-", "_") if ch.isalnum() or ch == "_")


# One subclass of every suite per registered task (pytest collects the TestCase classes by name).
for _task in safebench.list_tasks():
    for _suite in (_CreateDestroy, _JoinLeave, _Reset, _ResetWorld, _Step):
        _name = f"Test{_suite.__name__[1:]}_{_class_name(_task.id)}"
        globals()[_name] = type(_name, (_suite,), {"task_id": _task.id, "__module__": __name__, "__test__": True})
del _task, _suite, _name
