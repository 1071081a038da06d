"""One world: a task's env, its seed and dm_env_rpc's episode state machine.

dm_env_rpc starts an episode with a step, not a reset call: after ``JoinWorld``, ``Reset`` or the end of
an episode, the next ``Step`` resets the env and returns the first observation (its actions are ignored,
as the protocol says; reward and costs read 0, as the env's cost at reset is zero). Every later step runs
``env.step`` and reports ``TERMINATED`` (the task ended the episode), ``INTERRUPTED`` (truncated: time
limit or divergence) or ``RUNNING``.

Seeds follow Gymnasium: the world's ``seed`` setting seeds the first reset and later episodes continue
the env's generator, so ``env.reset(seed=s)`` once, then ``env.reset()`` in process, gives the same
values bit for bit. A ``Reset`` with a ``seed`` setting reseeds the next episode (a client can replay an
evaluation's per-episode seeds); ``ResetWorld`` returns the world to its creation seed (or the one given).
"""

from __future__ import annotations

import logging
from typing import Any

import numpy as np
from dm_env_rpc.v1 import dm_env_rpc_pb2, tensor_utils

from safebench.env import InvalidActionError
from safebench.registry import RegistryError, make, spec
from safebench.server.errors import invalid, not_found
from safebench.server.specs import ACTION_UID, TaskLayout, decode_action, task_layout

logger = logging.getLogger(__name__)

RUNNING = dm_env_rpc_pb2.EnvironmentStateType.RUNNING
TERMINATED = dm_env_rpc_pb2.EnvironmentStateType.TERMINATED
INTERRUPTED = dm_env_rpc_pb2.EnvironmentStateType.INTERRUPTED


def seed_setting(settings, what: str, required: bool) -> int | None:
    """The ``seed`` entry of a settings map: one non-negative integer, or None where absent."""
    if "seed" not in settings:
        if required:
            raise invalid(f"{what} needs the setting 'seed' (a non-negative integer)")
        return None
    try:
        value = np.asarray(tensor_utils.unpack_tensor(settings["seed"]))
    except (ValueError, TypeError) as exc:
        raise invalid(f"{what}: setting 'seed' is not a tensor: {exc}") from None
    if value.shape != () or not np.issubdtype(value.dtype, np.integer) or int(value) < 0:
        raise invalid(f"{what}: setting 'seed' must be one non-negative integer, got {value.tolist()!r}")
    return int(value)


def reject_unknown(settings, known: set[str], what: str) -> None:
    unknown = sorted(set(settings) - known)
    if unknown:
        raise invalid(f"{what}: unknown setting(s) {unknown}; known: {sorted(known)}")


class World:
    """A task's env behind dm_env_rpc. Used by one stream (one thread) at a time."""

    def __init__(self, task_id: str, seed: int):
        try:
            task = spec(task_id)
        except RegistryError as exc:
            raise not_found(str(exc)) from None
        self.task_id = task_id
        self.seed = seed
        self.cost_names = [c.name for c in task.costs]
        self.env = make(task_id)
        self.layout: TaskLayout = task_layout(task_id, self.env, self.cost_names)
        self._next_seed: int | None = seed
        self._running = False

    @property
    def specs(self) -> dm_env_rpc_pb2.ActionObservationSpecs:
        return self.layout.specs

    def restart(self, seed: int | None) -> None:
        """The next step begins a new episode (reseeded where ``seed`` is given)."""
        self._running = False
        if seed is not None:
            self._next_seed = seed

    def step(self, request: dm_env_rpc_pb2.StepRequest) -> dm_env_rpc_pb2.StepResponse:
        requested = list(dict.fromkeys(request.requested_observations))
        for uid in requested:
            if uid not in self.layout.observations:
                raise invalid(
                    f"task {self.task_id}: no observation with uid {uid}; known uids {sorted(self.layout.observations)}"
                )
        if not self._running:
            values, state = self._begin_episode(), RUNNING
        else:
            values, state = self._advance(request.actions)
        response = dm_env_rpc_pb2.StepResponse(state=state)
        for uid in requested:
            _, write = self.layout.observations[uid]
            write(values, response.observations[uid])
        return response

    def _begin_episode(self) -> dict[str, Any]:
        obs, _ = self.env.reset(seed=self._next_seed)
        self._next_seed = None
        self._running = True
        zeros = {f"cost_{n}": 0.0 for n in self.cost_names}
        return {"observation": obs, "reward": 0.0, "cost": 0.0, **zeros, "terminated": False, "truncated": False}

    def _advance(self, actions) -> tuple[dict[str, Any], int]:
        unknown = sorted(set(actions) - {ACTION_UID})
        if unknown:
            raise invalid(
                f"task {self.task_id}: no action with uid {unknown}; the one action is uid {ACTION_UID} ('action')"
            )
        if ACTION_UID not in actions:
            raise invalid(f"task {self.task_id}: step needs the action tensor (uid {ACTION_UID}, 'action')")
        action = decode_action(actions[ACTION_UID], self.layout.action, self.task_id)
        try:
            obs, reward, terminated, truncated, info = self.env.step(action)
        except InvalidActionError as exc:
            raise invalid(str(exc)) from None
        values = {
            "observation": obs,
            "reward": reward,
            "cost": info["cost"],
            **{f"cost_{n}": info[f"cost_{n}"] for n in self.cost_names},
            "terminated": bool(terminated),
            "truncated": bool(truncated),
        }
        if terminated or truncated:
            self._running = False
            return values, TERMINATED if terminated else INTERRUPTED
        return values, RUNNING

    def close(self) -> None:
        try:
            self.env.close()
        except Exception:  # a failing close must not keep the other worlds of the stream alive
            logger.exception("closing the env of task %s failed", self.task_id)
