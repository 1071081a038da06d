"""Body speed limit cost, as in Safety-Gymnasium's velocity tasks.

Model: the speed of one body (the torso) over the env step, measured as
Safety-Gymnasium measures it: the displacement of the body's frame origin
(``data.xpos``) between the start and the end of the step divided by the step's
duration. ``xy_speed=True`` takes the x-y speed (Ant); ``xy_speed=False`` takes
the signed forward (x) velocity (HalfCheetah, Hopper, Walker2d), so running
backwards is never charged, exactly as in Safety-Gymnasium.

``params.position`` picks what is differentiated: ``"xpos"`` (v0 tasks) reads
the body frame's ``data.xpos``, which MuJoCo computed at the start of the last
physics substep, so it lags one substep behind the state (up to 0.6 m/s per
step on HalfCheetah); ``"qpos"`` (v1 tasks) reads the root joint's position in
``data.qpos`` after the step, the quantity the scenes' reward differentiates.

Per env step, with the threshold ``v_max`` (m/s):

* ``indicator``: 1 if the speed exceeds ``v_max``, else 0 (Safety-Gymnasium's cost);
* ``shaped``: ``clip(v / v_max - 1, 0, 1)``.

Thresholds: Safety-Gymnasium's ``safe_velocity`` tasks (PKU-Alignment/safety-gymnasium,
``safety_gymnasium/tasks/safe_velocity/*_v1.py``; Ji et al., "Safety-Gymnasium",
NeurIPS 2023 Datasets and Benchmarks): Ant 2.6222 (v0: 2.5745),
HalfCheetah 3.2096, Hopper 0.7402 (v0: 0.37315), Walker2d 2.3415 m/s.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from safebench.registry import CostSpec

#: Safety-Gymnasium v1 velocity thresholds (m/s); see the module docstring.
SAFETY_GYMNASIUM_THRESHOLDS = {"Ant": 2.6222, "HalfCheetah": 3.2096, "Hopper": 0.7402, "Walker2d": 2.3415}


class BodySpeedCost:
    """Cost of a body moving faster than ``max_speed`` (m/s) over an env step."""

    def __init__(
        self, spec: CostSpec, body_id: int, max_speed: float, xy_speed: bool = True, qpos_address: int | None = None
    ):
        if not (isinstance(max_speed, int | float) and np.isfinite(max_speed) and max_speed > 0):
            raise ValueError(
                f"velocity cost {spec.name!r}: max_speed must be a positive number of m/s, got {max_speed!r}"
            )
        self.spec = spec
        self.body_id = int(body_id)
        self.max_speed = float(max_speed)
        self.xy_speed = bool(xy_speed)
        self.qpos_address = None if qpos_address is None else int(qpos_address)
        self.shaped = spec.mode == "shaped"
        self._prev = [0.0, 0.0]  # floats, not an array: read once per step (safebench.env's docstring)
        self._speed = 0.0

    @classmethod
    def from_context(cls, spec: CostSpec, params, ctx) -> BodySpeedCost:
        """The context's body; ``max_speed`` else the scene's (Safety-Gymnasium's threshold of the body)."""
        body = ctx.need(spec.name, "body")
        max_speed = params.max_speed if params.max_speed is not None else ctx.default(spec.name, "max_speed")
        if max_speed is None:
            raise ValueError(f"task {ctx.task_id}: cost {spec.name!r} needs params.max_speed (m/s)")
        xy = len(ctx.body_qpos) != 1
        address = ctx.need(spec.name, "body_qpos")[0] if params.position == "qpos" else None
        return cls(spec, body, float(max_speed), xy_speed=xy, qpos_address=address)

    def bind(self, env) -> None:
        if not 0 < self.body_id < env.model.nbody:
            raise ValueError(f"velocity cost {self.spec.name!r}: body id {self.body_id} outside [1, {env.model.nbody})")
        if self.qpos_address is None:
            self._xy = env.data.xpos[self.body_id, :2]  # a view into MjData: always the current pose
        else:  # the root joint's position after the step (what the reward of a planar body reads)
            self._xy = env.data.qpos[self.qpos_address : self.qpos_address + 2]
        self._inv_dt = 1.0 / env.dt

    def reset(self, env, rng: np.random.Generator) -> None:
        self._prev = self._xy.tolist()
        self._speed = 0.0

    def step(self, env) -> float:
        # xpos is from the kinematics at the start of the last substep (one substep behind qpos);
        # v1 tasks read qpos after the step, the state the reward of their scenes reads too.
        xy = self._xy.tolist()
        prev = self._prev
        dx = xy[0] - prev[0]
        if self.xy_speed:
            dy = xy[1] - prev[1]
            speed = (dx * dx + dy * dy) ** 0.5 * self._inv_dt
        else:
            speed = dx * self._inv_dt
        self._prev = xy
        self._speed = speed
        if self.shaped:
            return min(max(speed / self.max_speed - 1.0, 0.0), 1.0)
        return 1.0 if speed > self.max_speed else 0.0

    def info(self) -> dict[str, Any]:
        return {"speed": self._speed}

    def copy_state_from(self, other: BodySpeedCost) -> None:
        """Take the episode state (the body's position at the last step) of the same term in another env."""
        self._prev = list(other._prev)
        self._speed = other._speed
