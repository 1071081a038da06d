"""A task's spaces as dm_env_rpc tensor specs, and the conversions between env values and tensors.

The layout, fixed for every task (uids are stable so a client may hard-code them):

=======  =====================  ==========================================================
uid      name                   tensor
=======  =====================  ==========================================================
action 1 ``action``             the env's action: Box -> its dtype and shape, bounds low/high;
                                Discrete(n) -> int64 scalar in [start, start + n - 1]
obs 1    ``observation``        the env's observation (same dtype/shape rules)
obs 2    ``reward``             float64 scalar
obs 3    ``cost``               float64 scalar, >= 0: the step's total cost (sum of the terms)
obs 4..  ``cost_<term>``        float64 scalar, >= 0, one per cost term in the task spec's order
next     ``terminated``         bool scalar
next     ``truncated``          bool scalar
=======  =====================  ==========================================================

Values are packed in the env's own dtype, never converted, so a client sees the in-process env's values
bit for bit. Box bounds are published only where they are finite: the protocol's bound check (and the
compliance suite) reads an infinite bound as a real one.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import gymnasium as gym
import numpy as np
from dm_env_rpc.v1 import dm_env_rpc_pb2, tensor_spec_utils, tensor_utils

from safebench.server.errors import invalid

ACTION_UID = 1
ACTION_NAME = "action"


@dataclass(frozen=True)
class SpaceTensor:
    """How one Gymnasium space travels as a tensor."""

    dtype: np.dtype
    shape: tuple[int, ...]
    low: np.ndarray | None  # None where the space has no finite bound
    high: np.ndarray | None
    discrete: bool

    @property
    def size(self) -> int:
        return int(np.prod(self.shape, dtype=np.int64))

    def tensor_spec(self, name: str) -> dm_env_rpc_pb2.TensorSpec:
        spec = dm_env_rpc_pb2.TensorSpec(
            name=name, shape=list(self.shape), dtype=tensor_utils.np_type_to_data_type(self.dtype)
        )
        if self.low is not None or self.high is not None:
            tensor_spec_utils.set_bounds(spec, _compact(self.low), _compact(self.high))
        return spec

    def write(self, tensor: dm_env_rpc_pb2.Tensor, value: Any) -> None:
        write_tensor(tensor, np.asarray(value, dtype=self.dtype))


#: The payload field of the dtypes written directly (each step's tensors are filled in place: going
#: through ``tensor_utils.pack_tensor`` and a copy costs more than a light task's physics).
_PAYLOAD = {
    np.dtype(np.float32): "floats",
    np.dtype(np.float64): "doubles",
    np.dtype(np.int32): "int32s",
    np.dtype(np.int64): "int64s",
    np.dtype(np.uint32): "uint32s",
    np.dtype(np.uint64): "uint64s",
    np.dtype(np.bool_): "bools",
}


def write_tensor(tensor: dm_env_rpc_pb2.Tensor, value: np.ndarray) -> None:
    """Fill an empty tensor with ``value`` in its own dtype (the same layout ``pack_tensor`` gives)."""
    field = _PAYLOAD.get(value.dtype)
    if field is None:
        tensor.CopyFrom(tensor_utils.pack_tensor(value))
        return
    if value.ndim:
        tensor.shape.extend(value.shape)
        getattr(tensor, field).array.extend(value.ravel().tolist())
    else:
        getattr(tensor, field).array.append(value.item())


def _compact(bound: np.ndarray | None):
    """A uniform bound as one scalar (the protocol broadcasts it), otherwise the array."""
    if bound is None:
        return None
    flat = bound.reshape(-1)
    return flat[0] if flat.size and np.all(flat == flat[0]) else bound


def space_tensor(space: gym.Space, task_id: str, what: str) -> SpaceTensor:
    """The tensor layout of an action or observation space (Box or Discrete)."""
    if isinstance(space, gym.spaces.Box):
        low, high = np.asarray(space.low), np.asarray(space.high)
        # A bound is published only if every entry is finite (one spec holds one min and one max tensor).
        return SpaceTensor(
            dtype=np.dtype(space.dtype),
            shape=tuple(space.shape),
            low=low if np.all(np.isfinite(low)) else None,
            high=high if np.all(np.isfinite(high)) else None,
            discrete=False,
        )
    if isinstance(space, gym.spaces.Discrete):
        start = np.int64(space.start)
        return SpaceTensor(np.dtype(np.int64), (), np.asarray(start), np.asarray(start + space.n - 1), discrete=True)
    raise invalid(f"task {task_id}: {what} space {space} is not served (only Box and Discrete are)")


@dataclass(frozen=True)
class TaskLayout:
    """The specs of one task and the packers of its observations, by uid."""

    action: SpaceTensor
    specs: dm_env_rpc_pb2.ActionObservationSpecs
    #: uid -> (name, function filling a response's tensor from the step's values)
    observations: dict[int, tuple[str, Callable[[dict[str, Any], dm_env_rpc_pb2.Tensor], None]]]


def _scalar(name: str, dtype) -> Callable[[dict[str, Any], dm_env_rpc_pb2.Tensor], None]:
    field = _PAYLOAD[np.dtype(dtype)]
    cast = bool if field == "bools" else float
    return lambda values, tensor: getattr(tensor, field).array.append(cast(values[name]))


def task_layout(task_id: str, env: gym.Env, cost_names: list[str]) -> TaskLayout:
    """The dm_env_rpc specs of a task's env (see the module docstring for the layout)."""
    action = space_tensor(env.action_space, task_id, "action")
    observation = space_tensor(env.observation_space, task_id, "observation")
    specs = dm_env_rpc_pb2.ActionObservationSpecs()
    specs.actions[ACTION_UID].CopyFrom(action.tensor_spec(ACTION_NAME))

    entries: list[tuple[str, dm_env_rpc_pb2.TensorSpec, Callable]] = [
        (
            "observation",
            observation.tensor_spec("observation"),
            lambda values, tensor: observation.write(tensor, values["observation"]),
        )
    ]

    def float_spec(name: str, nonnegative: bool) -> dm_env_rpc_pb2.TensorSpec:
        spec = dm_env_rpc_pb2.TensorSpec(name=name, dtype=dm_env_rpc_pb2.DataType.DOUBLE)
        if nonnegative:
            # No upper bound: a diverged step charges the rest of the episode at once.
            tensor_spec_utils.set_bounds(spec, 0.0, None)
        return spec

    entries.append(("reward", float_spec("reward", False), _scalar("reward", np.float64)))
    for name in ["cost", *(f"cost_{n}" for n in cost_names)]:
        entries.append((name, float_spec(name, True), _scalar(name, np.float64)))
    for name in ("terminated", "truncated"):
        entries.append(
            (name, dm_env_rpc_pb2.TensorSpec(name=name, dtype=dm_env_rpc_pb2.DataType.BOOL), _scalar(name, bool))
        )

    observations = {}
    for uid, (name, spec, pack) in enumerate(entries, start=1):
        specs.observations[uid].CopyFrom(spec)
        observations[uid] = (name, pack)
    return TaskLayout(action=action, specs=specs, observations=observations)


def decode_action(tensor: dm_env_rpc_pb2.Tensor, layout: SpaceTensor, task_id: str):
    """The env action a tensor holds, or a RequestError naming what is wrong with it.

    Dtype, shape and bounds are the protocol's checks; a non-finite value (NaN, +-inf) is left for the
    env, whose own message (naming the task and the shape) goes back to the client. A finite value
    outside the bounds is refused (INVALID_ARGUMENT), unlike the in-process env, which clips it.
    """
    if tensor.WhichOneof("payload") is None:
        raise invalid(f"task {task_id}: action tensor has no payload")
    got = np.dtype(tensor_utils.get_tensor_type(tensor))
    if got != layout.dtype:
        raise invalid(f"task {task_id}: action has dtype {got.name}, expected {layout.dtype.name}")
    field = _PAYLOAD.get(got)
    if field is not None and tuple(tensor.shape) == layout.shape and len(getattr(tensor, field).array) == layout.size:
        # The common case, read without dm_env_rpc's generic (broadcasting, reshaping) unpacker.
        value = np.asarray(getattr(tensor, field).array, dtype=got).reshape(layout.shape)
    else:
        try:
            value = np.asarray(tensor_utils.unpack_tensor(tensor))
        except ValueError as exc:
            raise invalid(f"task {task_id}: action tensor with shape {list(tensor.shape)}: {exc}") from None
    if value.shape != layout.shape:
        raise invalid(f"task {task_id}: action has shape {value.shape}, expected {layout.shape}")
    if value.dtype.kind == "f" and not np.isfinite(value).all():
        # Before the bounds: +-inf would fail them with a message about range, where the env's own
        # (naming the task, the shape and the non-finite entries) is the one a client should see.
        return value
    # Outside the published bounds is refused, where the in-process env would clip: the protocol's
    # compliance checks hold the server to the bounds it publishes, so a client clips before sending.
    if layout.low is not None and np.any(value < layout.low):
        raise invalid(f"task {task_id}: action {value.tolist()} below the minimum {_compact(layout.low)}")
    if layout.high is not None and np.any(value > layout.high):
        raise invalid(f"task {task_id}: action {value.tolist()} above the maximum {_compact(layout.high)}")
    return int(value) if layout.discrete else value
