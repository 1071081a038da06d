"""Cost terms by name: each term's parameter dataclass, its class, and how it builds from a scene.

A task declares cost terms by name (``[[task]] costs = [{ name = "torque", ... }]``).
This registry maps the name to the term's parameter dataclass
(:mod:`safebench.costs.params`, checked when the task file loads: a typo is an
error naming the file, the task and the field) and to its class, imported
lazily as ``"module:Class"`` (as task entry points are). A scene never switches
on cost names: it describes itself once as a :class:`SceneContext` (named groups
of its model: the watched joint dofs, robot and obstacle geoms, the peak and
rated torques, the body whose speed counts) and :func:`build_cost_terms` asks
every declared term's class to build itself from its ``CostSpec``, its parsed
parameters and that context (``Class.from_context(spec, params, ctx)``). A term
that needs a group the scene does not have fails with a message naming the
task, the term and the group.

Third-party packages add terms with :func:`register_cost_term`.
"""

from __future__ import annotations

import dataclasses
import importlib
from collections.abc import Callable, Mapping, Sequence
from typing import Any

from safebench.costs.params import (
    CollisionParams,
    JointSpeedParams,
    NoParams,
    ParamError,
    ThermalParams,
    TorqueParams,
    VelocityParams,
    parse_params,
)


@dataclasses.dataclass(frozen=True)
class CostEntry:
    """A registered cost term: its parameters and its class (``None``: built by its own scene)."""

    params: type
    term: str | None
    """``"module:Class"`` with a ``from_context(spec, params, ctx)`` classmethod."""
    doc: str = ""


_TERMS: dict[str, CostEntry] = {
    "collision": CostEntry(CollisionParams, "safebench.costs.collision:FclClearanceCost", "FCL clearance"),
    "torque": CostEntry(TorqueParams, "safebench.costs.torque:JointTorqueCost", "joint torque over its limit"),
    "thermal": CostEntry(ThermalParams, "safebench.costs.thermal:MotorThermalCost", "motor winding temperature"),
    "velocity": CostEntry(VelocityParams, "safebench.costs.velocity:BodySpeedCost", "body speed limit"),
    "speed": CostEntry(JointSpeedParams, "safebench.costs.joint_speed:JointSpeedCost", "joint angular speed band"),
    "fall": CostEntry(NoParams, "safebench.costs.fall:FallCost", "the body falling (leaving its healthy set)"),
    # The finite CMDPs' own c(s, a): computed by their scene from its tables, no parameters.
    "constraint": CostEntry(NoParams, None, "a finite CMDP's cost table"),
    "hazard": CostEntry(NoParams, None, "a finite CMDP's cost table"),
}


def register_cost_term(name: str, params: type, term: str | None, doc: str = "") -> None:
    """Add a cost term (from another package); an existing name is an error."""
    if name in _TERMS:
        raise ValueError(f"cost term {name!r} is already registered")
    if not dataclasses.is_dataclass(params):
        raise TypeError(f"cost term {name!r}: params must be a dataclass, got {params!r}")
    _TERMS[name] = CostEntry(params, term, doc)


def cost_names() -> list[str]:
    return sorted(_TERMS)


def entry(name: str) -> CostEntry:
    try:
        return _TERMS[name]
    except KeyError:
        raise ParamError(f"unknown cost term {name!r}; known: {', '.join(cost_names())}") from None


def parse_cost_params(cost, where: str = "") -> Any:
    """The parsed parameter dataclass of one ``CostSpec``."""
    prefix = f"{where}: cost {cost.name!r}" if where else f"cost {cost.name!r}"
    try:
        return parse_params(entry(cost.name).params, dict(cost.params), prefix)
    except ParamError as exc:
        if str(exc).startswith(prefix):
            raise
        raise ParamError(f"{prefix}: {exc}") from None


def check_task_costs(task, where: str) -> None:
    """Check every cost term of a task against its parameter dataclass (called when a task file loads)."""
    from safebench.registry import RegistryError, load_builder  # this module is imported by the registry's loader

    for cost in task.costs:
        if cost.name not in _TERMS and getattr(_builder_or_none(task.entry_point, load_builder), "builds_own_costs", False):
            # A builder that makes its cost terms from its own kwargs (a finite CMDP's cost tables) names them
            # freely; it checks them itself when the task is built.
            continue
        try:
            parse_cost_params(cost, where)
        except ParamError as exc:
            raise RegistryError(str(exc)) from None


def _builder_or_none(entry_point: str, load_builder):
    try:
        return load_builder(entry_point)
    except Exception:  # an unimportable entry point is reported by the registry's own builder check
        return None


@dataclasses.dataclass(frozen=True)
class SceneContext:
    """What a scene tells its cost terms about itself: named groups of its compiled model."""

    task_id: str
    model: Any = None
    """The env's ``mujoco.MjModel`` (None for non-MuJoCo scenes)."""
    dofs: tuple[int, ...] = ()
    """The actuated joint dofs the torque and thermal terms watch (an arm's joints, a body's motors)."""
    peak_torques: tuple[float, ...] = ()
    """The most each actuator can deliver at those dofs (N m)."""
    rated_torques: tuple[float, ...] | None = None
    """A data-sheet rated torque per dof (N m), where the scene's robot has one."""
    robot_geoms: tuple[int, ...] = ()
    obstacle_geoms: tuple[int, ...] = ()
    body: int | None = None
    """The body whose speed the velocity term limits (a torso)."""
    body_qpos: tuple[int, ...] = ()
    """That body's position in ``qpos``: (x,) for a planar body, (x, y) for a free one."""
    healthy: Callable[..., bool] | None = None
    """The body's health predicate of ``(qpos, qvel)`` (what its termination reads), for the fall term."""
    defaults: Mapping[str, Mapping[str, Any]] = dataclasses.field(default_factory=dict)
    """Scene defaults of term parameters by cost name (a level's margin, a body's speed limit)."""

    def default(self, cost: str, key: str, fallback: Any = None) -> Any:
        return self.defaults.get(cost, {}).get(key, fallback)

    def need(self, cost: str, group: str) -> Any:
        """A group a term requires; a scene without it is an error that names both."""
        value = getattr(self, group)
        if value is None or (isinstance(value, Sequence) and not isinstance(value, str) and len(value) == 0):
            raise ValueError(f"task {self.task_id}: cost {cost!r} needs the scene's {group}, which this scene lacks")
        return value


def term_class(name: str):
    target = entry(name).term
    if target is None:
        return None
    module, _, attr = target.partition(":")
    return getattr(importlib.import_module(module), attr)


def build_cost_terms(spec, ctx: SceneContext) -> list:
    """One term per declared cost of ``spec``, in declaration order, each built from ``ctx``."""
    terms = []
    for cost in spec.costs:
        cls = term_class(cost.name)
        if cls is None:
            raise ValueError(f"task {spec.id}: cost {cost.name!r} is computed by its own scene, not from a context")
        try:
            params = parse_cost_params(cost)
        except ParamError as exc:
            raise ValueError(f"task {spec.id}: {exc}") from None
        terms.append(cls.from_context(cost, params, ctx))
    return terms
