"""Joint-torque limit cost, integrated over physics substeps.

Model: the torque each motor delivers to its joint is MuJoCo's
``data.qfrc_actuator`` at that joint's dof. It includes actuator gravity
compensation (``actuatorgravcomp``), so a gravity-compensated arm is charged
for the torque it really spends holding itself up. The term asks the env for
the substep signal ``qfrc_actuator`` at its dofs
(:meth:`safebench.env.MujocoSafeEnv.substep_signal`): an ``(n_substeps,
joints)`` array the env fills at every step (in one native call where
``safebench.native`` is built, else inside MuJoCo's C rollout where the model
has ``jointactuatorfrc`` sensors on those joints, else with one copy per
substep). The per-joint maths runs once per env step over that array, because
small NumPy calls per substep are what makes Python envs slow; the ratios and
their peak are one native call where the helpers are built (``torque.c``, the
same values). (An env without ``substep_signal`` gets a substep hook that
copies the torques.)

Per env step, with ``r = |tau_j| / tau_max_j`` over substeps k and joints j:

* ``indicator``: 1 if ``r > 1`` at any substep and joint, else 0;
* ``shaped``: ``mean_k max_j clip(r - 1, 0, 1)``: the mean relative overload.

Both lie in [0, 1]. The limits ``tau_max_j`` come from the task (e.g. Franka
Emika Panda data sheet: 87 Nm on joints 1-4, 12 Nm on joints 5-7; the
pendulum's 1.5 Nm is its rated continuous torque, see ``scenes/pendulum.py``).
"""

from __future__ import annotations

import ctypes
from collections.abc import Sequence
from typing import Any

import numpy as np

from safebench import native
from safebench.costs.thermal import actuator_torque_is_held
from safebench.registry import CostSpec


def per_joint(name: str, value, n: int) -> list[float]:
    """A threshold given as one number or one per joint, as ``n`` floats."""
    values = [float(value)] * n if isinstance(value, int | float) else [float(v) for v in value]
    if len(values) != n:
        raise ValueError(f"{name}: {len(values)} values for {n} joints")
    return values


class JointTorqueCost:
    """Cost of joint torques above per-joint limits, integrated over substeps."""

    def __init__(self, spec: CostSpec, dof_indices: Sequence[int], limits_nm: Sequence[float]):
        if len(dof_indices) != len(limits_nm):
            raise ValueError(f"torque cost: {len(dof_indices)} joints but {len(limits_nm)} limits")
        if not all(lim > 0 for lim in limits_nm):
            raise ValueError(f"torque cost: limits must be > 0, got {list(limits_nm)}")
        self.spec = spec
        self.dof_indices = np.asarray(dof_indices, dtype=np.intp)
        self.inv_limits = 1.0 / np.asarray(limits_nm, dtype=np.float64)
        self.shaped = spec.mode == "shaped"
        self._peak_ratio = 0.0

    @classmethod
    def from_context(cls, spec: CostSpec, params, ctx) -> JointTorqueCost:
        """Limits: ``max_torque`` (N m), else ``peak_fraction`` x the actuators' peak, else the rated torques."""
        dofs = list(ctx.need(spec.name, "dofs"))
        if params.peak_fraction is not None:
            limits = (float(params.peak_fraction) * np.asarray(ctx.need(spec.name, "peak_torques"))).tolist()
        elif params.max_torque is not None:
            limits = per_joint(f"task {ctx.task_id}: cost {spec.name!r} max_torque", params.max_torque, len(dofs))
        else:
            limits = [float(v) for v in ctx.need(spec.name, "rated_torques")]
        held = ctx.model is not None and actuator_torque_is_held(ctx.model)
        return (HeldJointTorqueCost if held else cls)(spec, dofs, limits)

    def bind(self, env) -> None:
        self._data = env.data
        self._buf = substep_torques(env, self.dof_indices)  # (substeps, joints), filled by the env
        self._ratio = np.zeros_like(self._buf)
        self._peak = _native_peak(self._buf, self.inv_limits, self._ratio)

    def reset(self, env, rng: np.random.Generator) -> None:
        self._buf[:] = 0.0
        self._peak_ratio = 0.0

    def step(self, env) -> float:
        ratio = self._ratio
        if self._peak is not None:
            peak = self._peak_ratio = self._peak()  # the same ratios and peak in one native call
        else:
            np.abs(self._buf, out=ratio)
            ratio *= self.inv_limits  # (substeps, joints)
            peak = self._peak_ratio = float(ratio.max())  # NaN if any entry is: then no branch below returns
        if not self.shaped:
            return 1.0 if peak > 1.0 else 0.0
        if peak <= 1.0:
            # No substep above the limit: every clipped excess below is +0.0, and so is their mean. Returned
            # without the five NumPy calls, each of which costs microseconds right after the physics.
            return 0.0
        worst = ratio.max(axis=1)
        # np.minimum/np.maximum and sum / n: the values of np.clip(...).mean(), without their wrappers.
        over = np.subtract(worst, 1.0, out=worst)
        np.minimum(np.maximum(over, 0.0, out=over), 1.0, out=over)
        return float(np.add.reduce(over)) / len(over)

    def info(self) -> dict[str, Any]:
        # Peak |tau| / tau_max over the last step: > 1 means the limit was crossed.
        return {"torque_peak_ratio": self._peak_ratio}

    def copy_state_from(self, other: JointTorqueCost) -> None:
        """The term keeps no state between steps (the substep buffer is refilled); only its last diagnostic."""
        self._peak_ratio = other._peak_ratio


class HeldJointTorqueCost(JointTorqueCost):
    """:class:`JointTorqueCost` without a substep signal where the torque is held.

    Where :func:`~safebench.costs.thermal.actuator_torque_is_held` holds (plain
    motors on hinge joints: every Gymnasium locomotion model, the pendulum),
    every substep's ``qfrc_actuator`` equals the one after the step, so reading
    it once gives the same cost as the substep buffer; elsewhere it is the
    parent class.
    """

    def bind(self, env) -> None:
        self._held = actuator_torque_is_held(env.model)
        if not self._held:
            super().bind(env)
            return
        self._data = env.data
        self._qfrc = env.data.qfrc_actuator  # a view: MjData's buffers never move
        self._buf = np.zeros((1, env.model.nv))  # only for the parent's reset()
        self._pairs = list(zip(self.dof_indices.tolist(), self.inv_limits.tolist(), strict=True))

    def step(self, env) -> float:
        if not self._held:
            return super().step(env)
        q = self._qfrc.tolist()  # a few floats: Python beats NumPy's per-call cost here
        worst = max(abs(q[j]) * inv for j, inv in self._pairs)
        self._peak_ratio = worst
        if self.shaped:
            return min(max(worst - 1.0, 0.0), 1.0)
        return 1.0 if worst > 1.0 else 0.0


def _native_peak(buf: np.ndarray, inv_limits: np.ndarray, ratio: np.ndarray):
    """``peak()``: ``ratio = |buf| * inv_limits`` written in place and ``float(ratio.max())`` returned, in one
    native call (safebench/native/torque.c: the same values); None without the native helpers."""
    library = native.trusted()
    arrays = (buf, inv_limits, ratio)
    if library is None or not native.c_buffers(*arrays) or buf.ndim != 2:
        return None
    if buf.shape != ratio.shape or inv_limits.shape != (buf.shape[1],):
        return None
    argtypes = [ctypes.c_void_p] * 3 + [ctypes.c_longlong] * 2
    # The arrays it points into live as long as the callable (the term holds them too).
    return library.bind(
        "torque_peak", argtypes, ctypes.c_double, *(a.ctypes.data for a in arrays), *buf.shape, keep=arrays
    )


def substep_torques(env, dof_indices) -> np.ndarray:
    """An ``(n_substeps, len(dof_indices))`` array the env fills with ``qfrc_actuator`` after every substep.

    The env's substep signal where it has one (``MujocoSafeEnv``), else a
    substep hook that copies the torques (any other env with ``model``,
    ``data``, ``n_substeps`` and ``add_substep_hook``).
    """
    dofs = np.asarray(dof_indices, dtype=np.intp)
    signal = getattr(env, "substep_signal", None)
    if signal is not None:
        return signal("qfrc_actuator", dofs)
    buf = np.zeros((env.n_substeps, len(dofs)))
    data = env.data

    def record(k: int) -> None:
        buf[k] = data.qfrc_actuator[dofs]

    env.add_substep_hook(record)
    return buf
