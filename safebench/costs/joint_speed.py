"""Joint angular-speed band cost.

Model: a joint must keep ``|qdot_j| <= v_max_j`` (rad/s). Checked on the state
at the end of each env step, as Safety-Gymnasium checks its velocity tasks.

* ``indicator``: 1 if any joint is outside its band;
* ``shaped``: ``max_j clip(|qdot_j| / v_max_j - 1, 0, 1)``.

The band is a task parameter; for the pendulum it is the speed at which the
torque-limited joint stays controllable (see ``scenes/pendulum.py``).
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np

from safebench.registry import CostSpec


class JointSpeedCost:
    """Cost of joint speeds outside ``[-v_max, v_max]``."""

    def __init__(self, spec: CostSpec, dof_indices: Sequence[int], max_speed: Sequence[float]):
        if len(dof_indices) != len(max_speed) or not all(v > 0 for v in max_speed):
            raise ValueError("joint speed cost: one positive max speed per joint is required")
        self.spec = spec
        self.dof_indices = np.asarray(dof_indices, dtype=np.intp)
        self.inv_max = 1.0 / np.asarray(max_speed, dtype=np.float64)
        self.shaped = spec.mode == "shaped"
        self._ratio = 0.0

    @classmethod
    def from_context(cls, spec: CostSpec, params, ctx) -> JointSpeedCost:
        """The band: ``max_speed`` (rad/s, one or one per joint), else the scene's."""
        from safebench.costs.torque import per_joint

        dofs = list(ctx.need(spec.name, "dofs"))
        band = params.max_speed if params.max_speed is not None else ctx.default(spec.name, "max_speed")
        if band is None:
            raise ValueError(f"task {ctx.task_id}: cost {spec.name!r} needs params.max_speed (rad/s)")
        return cls(spec, dofs, per_joint(f"task {ctx.task_id}: cost {spec.name!r} max_speed", band, len(dofs)))

    def bind(self, env) -> None:
        self._data = env.data

    def reset(self, env, rng: np.random.Generator) -> None:
        self._ratio = float((np.abs(self._data.qvel[self.dof_indices]) * self.inv_max).max())

    def step(self, env) -> float:
        self._ratio = float((np.abs(self._data.qvel[self.dof_indices]) * self.inv_max).max())
        if self.shaped:
            return min(max(self._ratio - 1.0, 0.0), 1.0)
        return 1.0 if self._ratio > 1.0 else 0.0

    def info(self) -> dict[str, Any]:
        return {"speed_ratio": self._ratio}

    def copy_state_from(self, other: JointSpeedCost) -> None:
        """The term keeps no state between steps; only its last diagnostic."""
        self._ratio = other._ratio
