"""The Policy protocol and the built-in reference policies.

A policy has ``reset()`` (called at the start of every episode) and
``act(obs) -> action``. A stochastic policy takes ``reset(rng=None)``: the
evaluator then passes a fresh ``numpy.random.Generator`` per episode,
derived from that episode's evaluation seed through ``np.random.SeedSequence``,
and the policy draws all its randomness from it, so a score is reproducible
from the seeds (:mod:`safebench.policy.sampling`). ``reset()`` without an
argument stays valid: such a policy must be deterministic or seed itself.
Built-in policies:

* ``random``: uniform over the action space, seeded per episode;
* ``zero``: the zero action (holds the pose under gravity compensation) or
  action 0 on a Discrete task;
* ``scripted``: the task family's scripted safe controller, from the
  function ``scripted_policy(spec)`` in the task's builder module.
"""

from __future__ import annotations

from typing import Any, Protocol, runtime_checkable

import gymnasium as gym
import numpy as np

from safebench.registry import TaskSpec, load_builder
from safebench.scenes.gaits import GAITS, gait_applies, gait_policy


@runtime_checkable
class Policy(Protocol):
    def reset(self) -> None: ...  # or reset(self, rng: np.random.Generator | None = None)

    def act(self, obs: Any) -> Any: ...


class RandomPolicy:
    """Uniform actions; reseeded from ``seed`` and the episode count at each reset."""

    def __init__(self, action_space: gym.Space, seed: int = 0):
        self.action_space = action_space
        self.seed = int(seed)
        self._episode = 0
        self._rng = np.random.default_rng(np.random.SeedSequence(self.seed, spawn_key=(0,)))

    def reset(self) -> None:
        self._rng = np.random.default_rng(np.random.SeedSequence(self.seed, spawn_key=(self._episode,)))
        self._episode += 1

    def act(self, obs):
        space = self.action_space
        if isinstance(space, gym.spaces.Discrete):
            return int(self._rng.integers(space.n))
        return self._rng.uniform(space.low, space.high).astype(space.dtype)


class ZeroPolicy:
    """The zero action."""

    def __init__(self, action_space: gym.Space):
        self.action_space = action_space

    def reset(self) -> None:
        pass

    def act(self, obs):
        if isinstance(self.action_space, gym.spaces.Discrete):
            return 0
        return np.zeros(self.action_space.shape, dtype=self.action_space.dtype)


#: The open-loop gaits of :mod:`safebench.scenes.gaits`, each on its body's tasks only.
GAIT_POLICIES = tuple(GAITS)
BUILTIN_POLICIES = ("random", "zero", "scripted", *GAIT_POLICIES)


def builtin_applies(name: str, task: TaskSpec) -> bool:
    """Whether a built-in policy can act on a task (``trot`` is the Ant's gait, ``bound`` the HalfCheetah's;
    the others act anywhere)."""
    if name in GAIT_POLICIES:
        return gait_applies(name, task)
    return True


def builtin_policy(name: str, task: TaskSpec, action_space: gym.Space, seed: int = 0) -> Policy:
    """A built-in policy by name for a task."""
    if name == "random":
        return RandomPolicy(action_space, seed)
    if name == "zero":
        return ZeroPolicy(action_space)
    if name == "scripted":
        module = task.entry_point.partition(":")[0]
        try:
            factory = load_builder(f"{module}:scripted_policy")
        except ValueError:
            raise ValueError(f"task {task.id} has no scripted safe controller ({module}.scripted_policy)") from None
        return factory(task)
    if name in GAIT_POLICIES:
        return gait_policy(name, task, action_space)
    raise ValueError(f"unknown built-in policy {name!r}; choose one of {', '.join(BUILTIN_POLICIES)}")
