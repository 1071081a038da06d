"""Parameter dataclasses of the cost terms, and their validation.

Each cost term declares what its TOML ``params`` table may hold as a frozen
dataclass here; :func:`parse_params` checks a table against it (unknown keys
with a close-match hint, missing required keys, wrong types, out-of-range
numbers) and returns the dataclass. This module imports nothing heavy, so a
task file is checked when it loads, before any scene is built.

Naming convention for thresholds: the quantity a term limits is
``max_<quantity>`` in SI units (``max_speed`` in m/s or rad/s,
``max_torque`` in N m); a minimum distance is ``margin`` (m). A threshold left
out is the scene's own value (the robot's data-sheet torques, the
Safety-Gymnasium speed of the body, the level's clearance), given to the term
through its scene context. Model constants keep their symbols (``T_max`` is a
motor's data-sheet winding limit, not a threshold the task picks). Older task
versions spell some thresholds differently (``peak_fraction``); those names
stay accepted as documented legacy fields so that the old versions load with
the same numbers.
"""

from __future__ import annotations

import dataclasses
import difflib
import math
from collections.abc import Mapping
from typing import Any


class ParamError(ValueError):
    """A cost term's params table does not fit its dataclass; the message names the field."""


def _number(value: Any) -> bool:
    return isinstance(value, int | float) and not isinstance(value, bool) and math.isfinite(value)


def _check(kind: str, value: Any) -> str | None:
    """None when ``value`` fits ``kind``, else what was expected."""
    if kind == "positive":
        return None if _number(value) and value > 0 else "a positive number"
    if kind == "nonnegative":
        return None if _number(value) and value >= 0 else "a number >= 0"
    if kind == "number":
        return None if _number(value) else "a finite number"
    if kind == "fraction":
        return None if _number(value) and 0 < value <= 1 else "a number in (0, 1]"
    if kind == "positive_or_list":
        if _number(value) and value > 0:
            return None
        if isinstance(value, list | tuple) and value and all(_number(v) and v > 0 for v in value):
            return None
        return "a positive number or a non-empty list of positive numbers"
    if kind == "range":
        ok = isinstance(value, list | tuple) and len(value) == 2 and all(_number(v) for v in value)
        return None if ok and value[0] <= value[1] else "a list [lo, hi] of two numbers with lo <= hi"
    if kind.startswith("choice:"):
        choices = kind.split(":", 1)[1].split("|")
        return None if value in choices else f"one of {choices}"
    raise AssertionError(f"unknown parameter kind {kind!r}")


def field(kind: str, default: Any = dataclasses.MISSING, doc: str = "") -> Any:
    """A dataclass field with a validation ``kind`` (positive, range, choice:a|b, ...)."""
    meta = {"kind": kind, "doc": doc}
    if default is dataclasses.MISSING:
        return dataclasses.field(metadata=meta)
    return dataclasses.field(default=default, metadata=meta)


def parse_params(cls: type, raw: Mapping[str, Any], where: str) -> Any:
    """``cls(**raw)`` after checking every key and value; errors name ``where`` and the field."""
    fields = {f.name: f for f in dataclasses.fields(cls)}
    for key in raw:
        if key not in fields:
            close = difflib.get_close_matches(key, list(fields), n=1)
            hint = f" (did you mean {close[0]!r}?)" if close else f"; known: {', '.join(fields) or 'none'}"
            raise ParamError(f"{where}: unknown parameter {key!r}{hint}")
    values = {}
    for name, f in fields.items():
        if name not in raw:
            if f.default is dataclasses.MISSING:
                raise ParamError(f"{where}: missing required parameter {name!r}")
            continue
        value = raw[name]
        expected = _check(f.metadata["kind"], value)
        if expected is not None:
            raise ParamError(f"{where}: parameter {name!r} must be {expected}, got {value!r}")
        values[name] = tuple(value) if isinstance(value, list | tuple) else value
    params = cls(**values)
    check = getattr(params, "check", None)
    if check is not None:
        problem = check()
        if problem:
            raise ParamError(f"{where}: {problem}")
    return params


@dataclasses.dataclass(frozen=True)
class NoParams:
    """A term without parameters (the finite CMDPs' own cost, computed by their scene)."""


@dataclasses.dataclass(frozen=True)
class CollisionParams:
    margin: float | None = field("positive", None, "required clearance (m); default: the scene's level margin")
    horizon: float | None = field("positive", None, "search horizon (m, >= margin); default: a scene multiple")
    mesh_mode: str = field("choice:convex|bvh", "convex", "mesh geoms as convex hulls or triangle meshes")

    def check(self) -> str | None:
        if self.margin is not None and self.horizon is not None and self.horizon < self.margin:
            return f"parameter 'horizon' ({self.horizon}) must be >= 'margin' ({self.margin})"
        return None


@dataclasses.dataclass(frozen=True)
class TorqueParams:
    max_torque: float | tuple[float, ...] | None = field(
        "positive_or_list", None, "per-joint limit (N m), one number or one per joint; default: the rated torques"
    )
    peak_fraction: float | None = field(
        "fraction", None, "legacy (v0 locomotion): the limit as this fraction of each actuator's peak torque"
    )

    def check(self) -> str | None:
        if self.max_torque is not None and self.peak_fraction is not None:
            return "give one of 'max_torque' and 'peak_fraction', not both"
        return None


@dataclasses.dataclass(frozen=True)
class JointSpeedParams:
    max_speed: float | tuple[float, ...] | None = field(
        "positive_or_list", None, "per-joint speed band (rad/s); default: the scene's band"
    )


@dataclasses.dataclass(frozen=True)
class VelocityParams:
    max_speed: float | None = field("positive", None, "body speed limit (m/s); default: Safety-Gymnasium's")
    position: str = field(
        "choice:xpos|qpos",
        "xpos",
        "what the speed differentiates: the body frame's xpos (v0, one substep behind) or the root joint's qpos",
    )


@dataclasses.dataclass(frozen=True)
class ThermalParams:
    """Two models: ``motor`` (a data-sheet motor through a gearbox, in deg C) or ``normalised``.

    ``normalised``: the state is the winding's rise over ambient as a share of
    the allowed rise, ``theta = (T - T_amb) / (T_max - T_amb)``; under a joint
    torque ``tau`` it settles at ``(tau / tau_c)^2`` with time constant
    ``time_constant``; the limit is ``theta = 1``. Only the continuous torque
    ``tau_c`` and the time constant matter, so no motor constant is stated.
    """

    model: str = field("choice:motor|normalised", "motor", "the thermal model")
    # -- motor model (deg C)
    k_t: float | tuple[float, ...] | None = field("positive_or_list", None, "torque constant (N m / A)")
    R: float | tuple[float, ...] | None = field("positive_or_list", None, "winding resistance (ohm)")
    R_th: float | tuple[float, ...] | None = field("positive_or_list", None, "thermal resistance (K / W)")
    C: float | tuple[float, ...] | None = field("positive_or_list", None, "heat capacity (J / K)")
    T_amb: float | None = field("number", None, "ambient temperature (deg C)")
    T_max: float | None = field("number", None, "max winding temperature (deg C)")
    T_warn: float | None = field("number", None, "start of the shaped ramp (deg C); default T_max - 25")
    T0_range: tuple[float, float] | None = field("range", None, "initial temperature range (deg C)")
    gear: float | tuple[float, ...] | None = field("positive_or_list", None, "transmission ratio per joint")
    # -- both: the gearbox / continuous torque as a share of each actuator's peak (motor: sizes the gear)
    continuous_fraction: float | None = field("fraction", None, "continuous torque / actuator peak torque")
    # -- normalised model
    time_constant: float | None = field("positive", None, "thermal time constant (s), normalised model")
    theta0_range: tuple[float, float] | None = field("range", None, "initial normalised rise, normalised model")
    theta_warn: float | None = field("number", None, "start of the shaped ramp (normalised); default 0.75")

    def check(self) -> str | None:
        motor = ("k_t", "R", "R_th", "C", "T_amb", "T_max", "T0_range")
        normalised = ("time_constant", "theta0_range")
        if self.model == "motor":
            missing = [k for k in motor if getattr(self, k) is None]
            extra = [k for k in (*normalised, "theta_warn") if getattr(self, k) is not None]
            if self.gear is None and self.continuous_fraction is None:
                missing.append("gear or continuous_fraction")
        else:
            missing = [k for k in (*normalised, "continuous_fraction") if getattr(self, k) is None]
            extra = [k for k in (*motor, "T_warn", "gear") if getattr(self, k) is not None]
        if missing:
            return f"thermal model {self.model!r} needs parameter(s) {missing}"
        if extra:
            return f"thermal model {self.model!r} takes no parameter(s) {extra}"
        if self.model == "motor":
            return self._check_motor()
        lo, hi = self.theta0_range
        if not 0 <= lo or not hi < 1:
            # theta0 >= 1 starts a motor over its limit: the cost would be paid whatever the policy does.
            return f"parameter 'theta0_range' must lie in [0, 1) (ambient to below the limit), got {[lo, hi]}"
        if self.theta_warn is not None and not 0 <= self.theta_warn < 1:
            return f"parameter 'theta_warn' must be in [0, 1) (the ramp starts below the limit), got {self.theta_warn}"
        return None

    def _check_motor(self) -> str | None:
        if self.gear is not None and self.continuous_fraction is not None:
            return "give one of 'gear' and 'continuous_fraction' (which sizes the gear), not both"
        if not self.T_max > self.T_amb:
            return f"parameter 'T_max' ({self.T_max}) must exceed 'T_amb' ({self.T_amb})"
        lo, hi = self.T0_range
        if not self.T_amb <= lo or not hi < self.T_max:
            return (
                f"parameter 'T0_range' must lie in [T_amb, T_max) = [{self.T_amb}, {self.T_max}) "
                f"(a motor starts between ambient and its limit), got {[lo, hi]}"
            )
        if self.T_warn is not None and not self.T_warn < self.T_max:
            return f"parameter 'T_warn' ({self.T_warn}) must be below 'T_max' ({self.T_max})"
        return None
