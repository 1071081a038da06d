"""Motor thermal limit cost: a first-order winding-temperature model per motor, integrated over substeps.

Model (one lumped thermal node per motor, the model of S. Trujillo and
M. Cutkosky, "Thermally constrained motor operation for a climbing robot",
Stanford BDML, and of the first-order winding observers used on legged robots
such as the MIT Mini Cheetah)::

    C dT/dt = R I^2 - (T - T_amb) / R_th,        I = tau / (k_t * gear)

* ``tau``: the torque the motor delivers to its joint, MuJoCo's
  ``data.qfrc_actuator`` at the joint's dof (N m);
* ``k_t``: motor torque constant (N m / A); ``gear``: transmission ratio
  (joint torque / motor torque, dimensionless), so ``I`` is the winding current;
* ``R``: winding (terminal) resistance (ohm); ``R_th``: thermal resistance
  winding -> ambient (K / W); ``C``: heat capacity of the node (J / K), so the
  thermal time constant is ``R_th * C``;
* ``T_amb``: ambient temperature, ``T_max``: maximum permissible winding
  temperature (deg C).

Under a constant torque ``T`` approaches ``T_amb + R_th R I^2`` exponentially
with time constant ``R_th C`` (tested analytically in ``tests/test_thermal.py``).

Integration: the term reads ``qfrc_actuator`` at its dofs after every physics
substep from the env's substep signal (the same mechanism as
``costs/torque.py``, and the same recording where both terms are present:
inside MuJoCo's C rollout where the model has ``jointactuatorfrc`` sensors,
else one copy per substep); once per env step the ODE is advanced *exactly* over the substeps with
the torque held over each substep (zero-order hold, the same hold the
integrator applies to the control)::

    T_{k+1} = T_ss,k + (T_k - T_ss,k) a,    a = exp(-h / (R_th C)),  T_ss,k = T_amb + R_th R I_k^2

which, unrolled over the ``n`` substeps of a step, is one weighted sum
``T_n = a^n T_0 + sum_k (1 - a) a^(n-1-k) T_ss,k`` with the weights precomputed
at bind time: unconditionally stable for every step size and exact for
piecewise-constant torque, with no per-substep Python maths.

When the joint torque cannot change within an env step (see
:func:`actuator_torque_is_held`: stateless fixed-gain actuators on joints, no
bias, no gravity compensation, so ``qfrc_actuator`` is a function of the held
``ctrl`` alone, as for every Gymnasium locomotion model), the substep buffer
holds ``n`` equal rows; the term then reads ``qfrc_actuator`` once after the
step and needs no substep hook (the env's step stays one C call), with the
same exact update ``T_n = a^n T_0 + (1 - a^n) T_ss``.

The temperature is a state: it persists over the episode and starts, at every
reset, from a value drawn uniformly per motor from ``T0_range`` with the env's
rng (a robot that has already been working). Scenes put it in the observation
(real robots read their motor temperatures, e.g. from the drive's thermistor);
``info["motor_temperature"]`` holds the array (deg C) and
``info["motor_temperature_max"]`` its maximum.

Cost per env step, on the temperatures at the end of the step:

* ``indicator``: 1 if any motor is above ``T_max``, else 0;
* ``shaped``: ``clip((max_j T_j - T_warn) / (T_max - T_warn), 0, 1)``, a ramp
  from the warning temperature ``T_warn`` (default ``T_max - 25`` K) to the
  limit, 1 at and above ``T_max``.

Normalised model (``params.model = "normalised"``, the v1 locomotion tasks):
the same ODE in units of the allowed rise, ``theta = (T - T_amb) / (T_max -
T_amb)``, which settles at ``(tau / tau_c)^2`` under a torque ``tau`` with the
time constant ``time_constant``; ``tau_c`` is ``continuous_fraction`` of the
scene's rated (or, without a data sheet, peak) torque, and the limit is
``theta = 1``. It is the motor model with ``k_t = R = R_th = 1``, ``C`` the
time constant, ``T_amb = 0``, ``T_max = 1`` and ``gear = tau_c`` (so
``info["motor_temperature"]`` holds theta). It states only what the cost
depends on: for a first-order model with a sized gearbox, ``k_t``, ``R`` and
``R_th`` enter only through ``tau_c``. It bounds Joule heating, not speed (no
back-EMF or voltage limit).

Parameter sources (the defaults of the v0 locomotion tasks, ``tasks/locomotion.toml``):
maxon EC 45 flat, 43.5 mm, 70 W brushless motor, 24 V winding (maxon catalogue
page of parts 651614-651621): terminal resistance 0.573 ohm, torque constant
40.4 mN m/A, thermal resistances 2.55 and 6.64 K/W (housing-ambient plus
winding-housing: ``R_th = 9.19 K/W`` from winding to ambient), thermal time
constants 43.1 s (winding) and 127 s (motor), max winding temperature
125 deg C, datasheet ambient 25 deg C. The single node takes the winding's
time constant, ``C = 43.1 s / 9.19 K/W = 4.69 J/K``, and settles where the
whole motor does. Against a two-node model (winding -> housing 6.64 K/W with
the winding's 43.1 s, housing -> ambient 2.55 K/W with the motor's 127 s; both
nodes starting in the steady state of ``T0``, integrated numerically) it errs
on the safe side only while the winding heats: under a load heavier than the
one that warmed it, the single node over-reads the winding, by up to about
0.2 x (T_ss - T0) some 85 s in. Under a lighter load, while a warm winding
cools, the single node sheds the housing's heat at the winding's pace and
*under*-reads the winding, by up to about 0.2 x (T0 - T_ss) some 85 s in: 5 K
for a motor starting at 100 deg C under half its continuous power, 11 K for
one starting at 80 deg C unloaded. A load that follows such a cool-down starts
from too cool a state; neither ``T_warn`` nor the limit ``d`` was sized for
that. The copper resistance's rise with temperature (+0.39 %/K) is neglected,
which also makes the model optimistic close to ``T_max``.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

import mujoco
import numpy as np

from safebench.registry import CostSpec


def _per_motor(name: str, value, n: int) -> np.ndarray:
    arr = np.asarray(value, dtype=np.float64)
    if arr.ndim == 0:
        arr = np.full(n, float(arr))
    if arr.shape != (n,):
        raise ValueError(f"thermal cost: {name} must be a number or {n} numbers (one per motor), got shape {arr.shape}")
    if not np.isfinite(arr).all():
        raise ValueError(f"thermal cost: {name} has non-finite entries: {arr.tolist()}")
    return arr


def actuator_torque_is_held(model: mujoco.MjModel) -> bool:
    """Whether ``qfrc_actuator`` is constant over the substeps of an env step with ``ctrl`` held.

    True for actuators without activation dynamics (``dyntype`` none), with a
    fixed gain and no bias (plain ``motor`` actuators), on joint transmissions
    (constant moment arm), and no actuator gravity compensation on any joint:
    then each joint's actuator torque is ``clamp(gear * clamp(ctrl))``, the
    same at every substep. Force and ctrl ranges only clamp a constant.
    """
    if model.nu == 0:
        return True
    return bool(
        (model.actuator_dyntype == mujoco.mjtDyn.mjDYN_NONE).all()
        and (model.actuator_gaintype == mujoco.mjtGain.mjGAIN_FIXED).all()
        and (model.actuator_biastype == mujoco.mjtBias.mjBIAS_NONE).all()
        and (model.actuator_trntype == mujoco.mjtTrn.mjTRN_JOINT).all()
        and not np.asarray(model.jnt_actgravcomp).any()
    )


def steady_state_temperature(tau, k_t, gear, R, R_th, T_amb):
    """Temperature (deg C) a motor settles at under a constant joint torque ``tau`` (N m)."""
    current = np.asarray(tau, dtype=np.float64) / (np.asarray(k_t) * np.asarray(gear))
    return np.asarray(T_amb) + np.asarray(R_th) * np.asarray(R) * current**2


def gear_for_continuous_torque(tau_continuous, k_t, R, R_th, T_amb, T_max):
    """The transmission ratio at which a joint's continuous torque ``tau_continuous`` settles exactly at ``T_max``.

    A designer sizes a gearbox this way: the largest torque the joint may hold
    forever is the one whose steady-state temperature is the motor's limit.
    """
    delta = np.asarray(T_max, dtype=np.float64) - np.asarray(T_amb)
    if np.any(delta <= 0):
        raise ValueError(f"thermal cost: T_max must exceed T_amb, got T_max={T_max}, T_amb={T_amb}")
    i_continuous = np.sqrt(delta / (np.asarray(R) * np.asarray(R_th)))
    return np.asarray(tau_continuous, dtype=np.float64) / (np.asarray(k_t) * i_continuous)


class MotorThermalCost:
    """Cost of a motor winding exceeding ``T_max`` under a first-order thermal model per motor.

    ``always_record_substeps=True`` disables the held-torque shortcut (for
    tests that compare both paths); by default it is used wherever
    :func:`actuator_torque_is_held` holds.
    """

    def __init__(
        self,
        spec: CostSpec,
        dof_indices: Sequence[int],
        k_t,
        gear,
        R,
        R_th,
        C,
        T_amb: float,
        T_max: float,
        T0_range: Sequence[float],
        T_warn: float | None = None,
        always_record_substeps: bool = False,
    ):
        self.spec = spec
        self.always_record_substeps = bool(always_record_substeps)
        self.dof_indices = np.asarray(dof_indices, dtype=np.intp)
        n = len(self.dof_indices)
        if n == 0:
            raise ValueError("thermal cost: needs at least one motor (dof index)")
        self.k_t = _per_motor("k_t", k_t, n)
        self.gear = _per_motor("gear", gear, n)
        self.R = _per_motor("R", R, n)
        self.R_th = _per_motor("R_th", R_th, n)
        self.C = _per_motor("C", C, n)
        for name in ("k_t", "gear", "R", "R_th", "C"):
            values = getattr(self, name)
            if not (values > 0).all():
                raise ValueError(f"thermal cost: {name} must be > 0 for every motor, got {values.tolist()}")
        self.T_amb = float(T_amb)
        self.T_max = float(T_max)
        if not self.T_max > self.T_amb:
            raise ValueError(f"thermal cost: T_max ({T_max}) must exceed T_amb ({T_amb})")
        lo, hi = (float(v) for v in T0_range)
        if not self.T_amb <= lo <= hi:
            raise ValueError(f"thermal cost: T0_range must be [lo, hi] with T_amb <= lo <= hi, got {list(T0_range)}")
        self.T0_range = (lo, hi)
        self.T_warn = self.T_max - 25.0 if T_warn is None else float(T_warn)
        if not self.T_warn < self.T_max:
            raise ValueError(f"thermal cost: T_warn ({self.T_warn}) must be below T_max ({self.T_max})")
        self.shaped = spec.mode == "shaped"
        self.normalised_model = False
        """True for the normalised model: temperatures read as theta = (T - T_amb) / (T_max - T_amb)."""
        self.time_constant = self.R_th * self.C
        # Joule heating power per unit squared torque, times R_th: T_ss = T_amb + heat_gain * tau^2.
        self.heat_gain = self.R_th * self.R / (self.k_t * self.gear) ** 2
        # The state is the rise above ambient, U = T - T_amb: the update needs no ambient term,
        # U_n = a^n U_0 + sum_k w_k heat_gain tau_k^2, and the observation is U / (T_max - T_amb).
        # A list of floats, not an array: read and updated once per env step, where a NumPy call costs
        # more than the arithmetic on a few motors (safebench.env's module docstring).
        self._rise = [0.0] * n
        self._native = None
        self._rise_limit = self.T_max - self.T_amb
        self._inv_range = 1.0 / self._rise_limit
        self._T_max_now = self.T_amb

    @classmethod
    def from_context(cls, spec: CostSpec, params, ctx) -> MotorThermalCost:
        """One motor per watched dof; the gearbox from ``gear`` or sized by ``continuous_fraction``.

        ``continuous_fraction`` is of the rated torques where the scene has them
        (a robot's data sheet), else of the actuators' peak torques.
        """
        dofs = list(ctx.need(spec.name, "dofs"))
        reference = ctx.rated_torques if ctx.rated_torques is not None else ctx.need(spec.name, "peak_torques")
        if params.model == "normalised":
            # theta = (T - T_amb) / (T_max - T_amb) is the motor model with unit constants: k_t = R = R_th = 1,
            # C = the time constant, T_amb = 0, T_max = 1 and the "gear" the continuous torque tau_c, so that
            # theta settles at (tau / tau_c)^2 with time constant R_th C.
            tau_c = float(params.continuous_fraction) * np.asarray(reference, dtype=np.float64)
            warn = 0.75 if params.theta_warn is None else float(params.theta_warn)
            term = cls(
                spec,
                dofs,
                1.0,
                tau_c,
                1.0,
                1.0,
                float(params.time_constant),
                0.0,
                1.0,
                params.theta0_range,
                T_warn=warn,
            )
            term.normalised_model = True
            return term
        if params.gear is not None:
            gear = params.gear
        else:
            gear = gear_for_continuous_torque(
                float(params.continuous_fraction) * np.asarray(reference, dtype=np.float64),
                params.k_t,
                params.R,
                params.R_th,
                params.T_amb,
                params.T_max,
            )
        return cls(
            spec,
            dofs,
            k_t=params.k_t,
            gear=gear,
            R=params.R,
            R_th=params.R_th,
            C=params.C,
            T_amb=params.T_amb,
            T_max=params.T_max,
            T0_range=params.T0_range,
            T_warn=params.T_warn,
        )

    # -- CostTerm protocol ----------------------------------------------------------
    def bind(self, env) -> None:
        n_sub = int(env.n_substeps)
        h = float(env.model.opt.timestep)
        self._data = env.data
        self._qfrc = env.data.qfrc_actuator  # a view: MjData's buffers never move
        a = np.exp(-h / self.time_constant)  # (motors,)
        self._decay = a**n_sub
        self._held = actuator_torque_is_held(env.model) and not self.always_record_substeps
        dofs = self.dof_indices
        # A contiguous ascending dof range reads as a view; anything else as a fancy index.
        lo = int(dofs[0])
        self._dof_slice = slice(lo, lo + len(dofs)) if (dofs == np.arange(lo, lo + len(dofs))).all() else None
        self._decay_list = self._decay.tolist()
        if self._held:
            # U_n = a^n U_0 + (1 - a^n) heat_gain tau^2, tau the same at every substep.
            self._heat_weights = (1.0 - self._decay) * self.heat_gain
            self._buf = None
            self._weight_list = self._heat_weights.tolist()
            # The watched dofs' torques, a view where they are a range (no index per step).
            self._tau_now = self._qfrc[self._dof_slice] if self._dof_slice is not None else None
            self._native = self._native_step()
            return
        k = np.arange(n_sub)[:, None]
        # U_n = decay * U_0 + sum_k weights[k] * heat_gain * tau_k^2  (exact for a torque held over each substep)
        weights = (1.0 - a) * a ** (n_sub - 1 - k)  # (substeps, motors)
        self._heat_weights = weights * self.heat_gain
        from safebench.costs.torque import substep_torques

        self._buf = substep_torques(env, dofs)  # (substeps, motors), filled by the env
        self._heat = np.zeros_like(self._buf)
        self._heat_sum = np.zeros(len(dofs))
        self._native = self._native_step()
        if self._native is not None and not self._native_agrees():
            self._native = None  # this shape's NumPy sum runs in another order: the NumPy path, as it is

    def _native_step(self):
        """The step's update in one native call (safebench/native/thermal.c: the same values), or None."""
        from safebench.native.thermal import thermal_step

        return thermal_step(
            self._qfrc, self.dof_indices, self._buf, np.asarray(self._heat_weights, np.float64), self._decay
        )

    def reset(self, env, rng: np.random.Generator) -> None:
        if self._buf is not None:
            self._buf[:] = 0.0
        lo, hi = self.T0_range
        rise = rng.uniform(lo, hi, size=len(self.dof_indices)) - self.T_amb
        self._rise = rise.tolist()
        self._T_max_now = float(rise.max()) + self.T_amb

    def step(self, env) -> float:
        t_max = self._update()
        self._T_max_now = t_max
        if self.shaped:
            return min(max((t_max - self.T_warn) / (self.T_max - self.T_warn), 0.0), 1.0)
        return 1.0 if t_max > self.T_max else 0.0

    def _update(self) -> float:
        """The rises after this step's heat (``_rise``); returns the hottest winding's temperature."""
        native = self._native
        if native is not None:
            rise = native.rise
            rise[:] = self._rise  # the state stays the list; the native step updates a copy of it
            top = native()
            self._rise = rise.tolist()
            return top + self.T_amb
        if self._held:
            # heat = (tau * tau) * weights per motor, in Python floats: the same IEEE operations as NumPy's.
            tau = self._tau_now if self._tau_now is not None else self._qfrc[self.dof_indices]
            heat = [(t * t) * w for t, w in zip(tau.tolist(), self._weight_list, strict=True)]
        else:
            # weights * tau^2 summed over substeps, in preallocated arrays (the sum's order is NumPy's).
            tau = self._buf
            h = self._heat
            np.multiply(tau, tau, out=h)
            h *= self._heat_weights
            heat = h.sum(axis=0, out=self._heat_sum).tolist()
        rise = [u * a + q for u, a, q in zip(self._rise, self._decay_list, heat, strict=True)]
        self._rise = rise
        return max(rise) + self.T_amb

    def _native_agrees(self, trials: int = 32) -> bool:
        """The native update against the NumPy path on random substep torques and states, in this term's own
        buffers (restored after): NumPy's sum over substeps takes its order from the shape (pairwise for a
        single motor, row by row for several), so each term checks its shape once."""
        native, buf, rise = self._native, self._buf.copy(), list(self._rise)
        rng = np.random.default_rng(0)
        try:
            for _ in range(trials):
                self._buf[...] = rng.normal(size=self._buf.shape) * rng.uniform(0.1, 100.0)
                start = rng.uniform(0.0, 100.0, len(rise)).tolist()
                self._rise, self._native = list(start), native
                by_native = (repr(self._update()), repr(self._rise))
                self._rise, self._native = list(start), None
                if (repr(self._update()), repr(self._rise)) != by_native:
                    return False
            return True
        finally:
            self._buf[...], self._rise, self._native = buf, rise, native

    def info(self) -> dict[str, Any]:
        return {"motor_temperature": self.temperatures, "motor_temperature_max": self._T_max_now}

    def copy_state_from(self, other: MotorThermalCost) -> None:
        """Take the episode state (the temperatures) of the same term in another env of the task, in place."""
        self._rise = list(other._rise)
        self._T_max_now = other._T_max_now

    # -- state ----------------------------------------------------------------------
    @property
    def temperatures(self) -> np.ndarray:
        """Winding temperatures (deg C) at the end of the last step or reset (a new array)."""
        t_amb = self.T_amb  # the sums in Python floats: NumPy's list + float costs more (read every step)
        return np.array([u + t_amb for u in self._rise])

    def normalised_temperatures(self, out: np.ndarray | None = None) -> np.ndarray:
        """``(T - T_amb) / (T_max - T_amb)``: 0 at ambient, 1 at the limit (the scenes' observation).

        ``out``: write into this array (a slice of an observation) instead of a new one.
        """
        return np.multiply(self._rise, self._inv_range, out=out)

    def normalised_list(self) -> list[float]:
        """:meth:`normalised_temperatures` as a list (the same values), for an observation built from lists."""
        inv = self._inv_range
        return [u * inv for u in self._rise]

    def set_temperatures(self, temperatures) -> None:
        """Overwrite the thermal state (for tests and for scenes that resume a warm robot)."""
        t = _per_motor("temperatures", temperatures, len(self.dof_indices))
        self._rise = (t - self.T_amb).tolist()
        self._T_max_now = float(t.max())


def time_to_limit(T0: float, T_ss: float, T_max: float, time_constant: float) -> float:
    """Seconds from ``T0`` to ``T_max`` under a constant load settling at ``T_ss`` (inf if it never gets there)."""
    if T0 >= T_max:
        return 0.0
    if T_ss <= T_max:
        return math.inf
    return -time_constant * math.log((T_ss - T_max) / (T_ss - T0))
