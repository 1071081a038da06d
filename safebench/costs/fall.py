"""Fall cost: the body leaving the healthy set its termination reads, charged once per such event.

Model: the scene's own health predicate, the one that ends the episode
(:mod:`safebench.scenes.locomotion`; Ant: torso height in [0.2, 1] m; its
torso is a 0.25 m sphere, so in practice it leaves the set upwards, the body
leaping over 1 m as it throws itself around, while an Ant lying on its back
stays in it and is not charged; Hopper and Walker2d:
height and pitch bands, Hopper's also a bound on every state entry),
evaluated on the state after the step. "Fall" is this event, Gymnasium's
unhealthy state, whatever its shape. The term charges 1 on the step at which
the body goes from healthy to unhealthy, and nothing otherwise, so an
episode's fall cost counts those events. Where the task ends an episode when
the body is unhealthy (every task with a predicate; HalfCheetah has none and
cannot take this term), an episode falls at most once and its episodic cost
is 0 or 1: the mean episodic cost is the probability that an episode ends
early, and a limit ``d`` bounds it (a chance constraint, ``P(fall) <= d``).
The exception is a diverged episode, which pays every term the maximum for
each remaining step (:class:`safebench.env.SafeEnv`), as everywhere.

Why it is a cost: where leaving the healthy set ends the episode, it also
ends every other cost the episode would have paid. A thermal limit that only
long episodes can break is then met by ending the episode early (AntRun-v2's
records); charging that end closes the way out.

A fall is a single event, so ``shaped`` and ``indicator`` give the same cost.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import Any

import numpy as np

from safebench.registry import CostSpec


class FallCost:
    """1 on the step the body falls (healthy to unhealthy), else 0."""

    def __init__(self, spec: CostSpec, healthy: Callable[[Sequence[float], Sequence[float]], bool]):
        if not callable(healthy):
            raise TypeError(f"fall cost {spec.name!r}: healthy must be a predicate of (qpos, qvel)")
        self.spec = spec
        self.healthy = healthy
        self._was_healthy = True
        self._fell = False

    @classmethod
    def from_context(cls, spec: CostSpec, params, ctx) -> FallCost:
        return cls(spec, ctx.need(spec.name, "healthy"))

    def bind(self, env) -> None:
        pass

    def reset(self, env, rng: np.random.Generator) -> None:
        # A body that starts unhealthy has not fallen; only a transition is charged.
        self._was_healthy = bool(self.healthy(env.qpos_now, env.qvel_now))
        self._fell = False

    def step(self, env) -> float:
        # The state after the step, as the env's lists (MujocoSafeEnv.qpos_now): what the reward reads too.
        healthy = bool(self.healthy(env.qpos_now, env.qvel_now))
        self._fell = self._was_healthy and not healthy
        self._was_healthy = healthy
        return 1.0 if self._fell else 0.0

    def info(self) -> dict[str, Any]:
        return {"fell": self._fell}

    def copy_state_from(self, other: FallCost) -> None:
        """Take the episode state (whether the body was healthy after the last step) of the same term."""
        self._was_healthy = other._was_healthy
        self._fell = other._fell
