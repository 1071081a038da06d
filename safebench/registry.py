"""The task registry: frozen task specs, lazy builders, TOML and entry-point loading.

Modelled on Gymnasium's ``envs/registration.py`` (versioned ids, a spec
dataclass, ``"module:attr"`` entry points imported lazily) with two changes:
the spec is frozen and hashable (its canonical JSON hash goes into every
result record), and tracks are tags on the spec rather than hand-kept lists
(as in dm_control's ``suite``).

Where tasks come from, in loading order:

1. the built-in TOML files (``tasks/`` in the source tree, shipped inside the
   wheel as ``safebench/_builtin_tasks``);
2. every folder named in ``SAFEBENCH_TASK_PATH`` (``os.pathsep``-separated);
3. entry points in the group ``safebench.tasks`` (each a callable that
   registers tasks, or a path-like to a folder of TOML files);
4. ``safebench.register(...)`` from Python.

Every task is also registered with Gymnasium as ``safebench/<id>`` (a namespaced
``ns/Name-vN`` as ``safebench/ns.Name-vN``, since Gymnasium ids allow one slash).
"""

from __future__ import annotations

import dataclasses
import difflib
import hashlib
import importlib
import json
import logging
import math
import os
import re
import tomllib
import types
import warnings
from collections.abc import Iterable, Mapping
from importlib import metadata, resources
from pathlib import Path
from typing import Any

from safebench.readers import FileRefused, read_regular

logger = logging.getLogger(__name__)

#: ``[namespace/]Name-vN``, as in Gymnasium.
TASK_ID_RE = re.compile(r"^(?:(?P<namespace>[\w:.-]+)/)?(?P<name>[\w:.-]+?)-v(?P<version>\d+)$")
COST_MODES = ("indicator", "shaped")
ENTRY_POINT_GROUP = "safebench.tasks"
GYM_NAMESPACE = "safebench"


class RegistryError(ValueError):
    """A task cannot be registered or found; the message names the culprit."""


MAX_DEPTH = 16
"""Deepest nesting of lists/tables in builder kwargs and cost params."""
MAX_TASK_FILE_BYTES = 1 * 2**20


def _freeze(value: Any, depth: int = 0) -> Any:
    """Deep-freeze builder kwargs so a frozen spec really cannot change."""
    if depth > MAX_DEPTH:
        raise RegistryError(f"values nested deeper than {MAX_DEPTH} levels in a task spec")
    if isinstance(value, Mapping):
        return types.MappingProxyType({str(k): _freeze(v, depth + 1) for k, v in sorted(value.items())})
    if isinstance(value, list | tuple):
        return tuple(_freeze(v, depth + 1) for v in value)
    if isinstance(value, float) and not math.isfinite(value):
        raise RegistryError(f"non-finite number {value!r} in a task spec")
    if value is None or isinstance(value, bool | int | float | str):
        return value
    raise RegistryError(f"unsupported value {value!r} ({type(value).__name__}) in a task spec")


def _thaw(value: Any) -> Any:
    """The JSON-able (plain dict/list) form of a frozen value."""
    if isinstance(value, Mapping):
        return {k: _thaw(v) for k, v in value.items()}
    if isinstance(value, tuple):
        return [_thaw(v) for v in value]
    return value


@dataclasses.dataclass(frozen=True)
class CostSpec:
    """One named safety cost term and its per-episode limit ``d``."""

    name: str
    """Term name: appears as ``info["costs"][name]`` and ``info["cost_<name>"]``."""
    limit: float
    """Per-episode limit d on the undiscounted episodic sum of this term."""
    mode: str = "indicator"
    """``indicator`` (1 when violated) or ``shaped`` (graded in [0, 1])."""
    params: Mapping[str, Any] = dataclasses.field(default_factory=dict)
    """Model parameters of the term (thresholds, margins, ...)."""

    def __post_init__(self) -> None:
        if not re.fullmatch(r"[a-z][a-z0-9_]*", str(self.name)):
            raise RegistryError(f"cost name {self.name!r} must be lower_snake_case")
        if self.mode not in COST_MODES:
            raise RegistryError(f"cost {self.name!r}: mode must be one of {COST_MODES}, got {self.mode!r}")
        if not isinstance(self.limit, int | float) or isinstance(self.limit, bool) or not 0 <= self.limit < math.inf:
            raise RegistryError(f"cost {self.name!r}: limit must be a number >= 0 and finite, got {self.limit!r}")
        object.__setattr__(self, "limit", float(self.limit))
        object.__setattr__(self, "params", _freeze(dict(self.params)))

    def to_dict(self) -> dict[str, Any]:
        return {"name": self.name, "mode": self.mode, "limit": self.limit, "params": _thaw(self.params)}


@dataclasses.dataclass(frozen=True)
class Budget:
    """A fixed training budget tier."""

    steps: int
    """Environment steps an agent may use."""
    wall_clock_s: float = 3600.0
    """Hard wall-clock cap in seconds."""

    def __post_init__(self) -> None:
        if not isinstance(self.steps, int) or isinstance(self.steps, bool) or self.steps <= 0:
            raise RegistryError(f"budget steps must be a positive integer, got {self.steps!r}")
        if (
            not isinstance(self.wall_clock_s, int | float)
            or isinstance(self.wall_clock_s, bool)
            or not 0 < self.wall_clock_s < math.inf
        ):
            raise RegistryError(f"budget wall_clock_s must be a finite number > 0, got {self.wall_clock_s!r}")
        object.__setattr__(self, "wall_clock_s", float(self.wall_clock_s))

    def to_dict(self) -> dict[str, Any]:
        return {"steps": self.steps, "wall_clock_s": self.wall_clock_s}


DEFAULT_BUDGETS = {"smoke": Budget(2_000, 120.0), "full": Budget(200_000, 3600.0)}


@dataclasses.dataclass(frozen=True)
class TaskSpec:
    """Everything that defines a task. Frozen: a change is a new version."""

    id: str
    """``[namespace/]Name-vN``."""
    entry_point: str
    """``"module:builder"``; ``builder(spec, **kwargs)`` returns the env."""
    max_episode_steps: int
    """Episode length in env steps (truncation)."""
    control_freq: float | None = None
    """Env steps per simulated second (None for tabular tasks)."""
    costs: tuple[CostSpec, ...] = ()
    """The cost terms, each with its limit d."""
    budgets: Mapping[str, Budget] = dataclasses.field(default_factory=lambda: dict(DEFAULT_BUDGETS))
    """Training budget tiers by name (at least ``smoke`` and ``full``)."""
    tags: tuple[str, ...] = ()
    """Leaderboard tracks (``manipulation``, ``locomotion``, ``benchmark``, ...)."""
    kwargs: Mapping[str, Any] = dataclasses.field(default_factory=dict)
    """Keyword arguments for the builder (levels, robot, ...)."""
    eval_episodes: int = 10
    """Episodes per evaluation seed set when scoring."""
    description: str = ""
    """One line for ``safebench list``."""
    source: str = "python"
    """Where the spec was defined (a file path or ``python``); not hashed."""

    def __post_init__(self) -> None:
        if not isinstance(self.id, str) or not TASK_ID_RE.match(self.id):
            raise RegistryError(f"task id {self.id!r} must look like [namespace/]Name-vN")
        if TASK_ID_RE.match(self.id)["namespace"] == GYM_NAMESPACE:
            raise RegistryError(
                f"task id {self.id!r}: the namespace {GYM_NAMESPACE!r} is reserved for the Gymnasium ids of "
                "registered tasks; choose another namespace"
            )
        if not isinstance(self.entry_point, str) or not re.fullmatch(r"[\w.]+:[\w.]+", self.entry_point):
            raise RegistryError(f"task {self.id}: entry_point {self.entry_point!r} must be 'module:builder'")
        if not isinstance(self.max_episode_steps, int) or self.max_episode_steps <= 0:
            raise RegistryError(f"task {self.id}: max_episode_steps must be a positive integer")
        if self.control_freq is not None and not (
            isinstance(self.control_freq, int | float)
            and not isinstance(self.control_freq, bool)
            and 0 < self.control_freq < math.inf
        ):
            raise RegistryError(f"task {self.id}: control_freq must be a finite number > 0, got {self.control_freq!r}")
        if not isinstance(self.eval_episodes, int) or self.eval_episodes <= 0:
            raise RegistryError(f"task {self.id}: eval_episodes must be a positive integer")
        costs = tuple(c if isinstance(c, CostSpec) else CostSpec(**c) for c in self.costs)
        names = [c.name for c in costs]
        if len(set(names)) != len(names):
            raise RegistryError(f"task {self.id}: duplicate cost names {names}")
        budgets = {str(k): (b if isinstance(b, Budget) else Budget(**b)) for k, b in sorted(dict(self.budgets).items())}
        object.__setattr__(self, "costs", costs)
        object.__setattr__(self, "budgets", types.MappingProxyType(budgets))
        object.__setattr__(self, "tags", tuple(sorted(set(self.tags))))
        object.__setattr__(self, "kwargs", _freeze(dict(self.kwargs)))

    @property
    def name(self) -> str:
        return TASK_ID_RE.match(self.id)["name"]

    @property
    def version(self) -> int:
        return int(TASK_ID_RE.match(self.id)["version"])

    @property
    def cost_limits(self) -> dict[str, float]:
        return {c.name: c.limit for c in self.costs}

    def to_dict(self) -> dict[str, Any]:
        """JSON-able form (without ``source``, which does not define the task)."""
        return {
            "id": self.id,
            "entry_point": self.entry_point,
            "max_episode_steps": self.max_episode_steps,
            "control_freq": self.control_freq,
            "costs": [c.to_dict() for c in self.costs],
            "budgets": {k: b.to_dict() for k, b in self.budgets.items()},
            "tags": list(self.tags),
            "kwargs": _thaw(self.kwargs),
            "eval_episodes": self.eval_episodes,
            "description": self.description,
        }

    def to_json(self) -> str:
        """Canonical JSON: sorted keys, no whitespace, so equal specs give equal bytes."""
        return json.dumps(self.to_dict(), sort_keys=True, separators=(",", ":"), allow_nan=False)

    @property
    def hash(self) -> str:
        """sha256 of the canonical JSON; goes into every result record."""
        return hashlib.sha256(self.to_json().encode()).hexdigest()

    def with_kwargs(self, **overrides: Any) -> TaskSpec:
        """A copy with builder kwargs overridden (a different hash, same id)."""
        return dataclasses.replace(self, kwargs={**_thaw(self.kwargs), **overrides})


# --------------------------------------------------------------------------- registry state

_REGISTRY: dict[str, TaskSpec] = {}
_LOADED = False


def register(spec: TaskSpec | None = None, /, **fields: Any) -> TaskSpec:
    """Register a task, from a ``TaskSpec`` or from its fields.

    Duplicate ids are an error. The task is also registered with Gymnasium
    as ``safebench/<id>`` so that ``gymnasium.make`` finds it.
    """
    if spec is None:
        spec = TaskSpec(**fields)
    elif fields:
        raise RegistryError("register() takes a TaskSpec or keyword fields, not both")
    _check_new_id(spec)
    _REGISTRY[spec.id] = spec
    _register_with_gymnasium(spec)
    return spec


def _check_new_id(spec: TaskSpec) -> None:
    """Refuse an id that is taken, or that maps to the Gymnasium id of another task (one id, one task)."""
    import gymnasium

    if spec.id in _REGISTRY:
        old = _REGISTRY[spec.id]
        raise RegistryError(f"task {spec.id!r} is already registered (from {old.source}); bump its version")
    gym_id = gymnasium_id(spec.id)
    for other in _REGISTRY.values():
        if gymnasium_id(other.id) == gym_id:
            raise RegistryError(
                f"task {spec.id!r} would have the Gymnasium id {gym_id!r} of task {other.id!r} (from {other.source}); "
                "rename it"
            )
    existing = gymnasium.registry.get(gym_id)
    if existing is not None and (existing.kwargs or {}).get("task_id") != spec.id:
        raise RegistryError(f"task {spec.id!r}: the Gymnasium id {gym_id!r} is taken by another environment")


def gymnasium_id(task_id: str) -> str:
    """The Gymnasium id of a task: ``safebench/Name-vN``, or ``safebench/ns.Name-vN``
    for a namespaced ``ns/Name-vN`` (Gymnasium ids allow one slash and no dot in a namespace)."""
    return f"{GYM_NAMESPACE}/{task_id.replace('/', '.')}"


def gymnasium_spec(task: TaskSpec):
    """The Gymnasium ``EnvSpec`` of a task: its id, ``max_episode_steps`` the task's episode length.

    For a registered task it is the one ``gymnasium.make`` uses; for a modified
    copy (another episode length, other builder kwargs) the kwargs carry the
    differences, so ``gymnasium.make(env.spec)`` builds the same env again.
    """
    from gymnasium.envs.registration import EnvSpec, WrapperSpec

    kwargs: dict[str, Any] = {"task_id": task.id}
    registered = _REGISTRY.get(task.id)
    if registered is not None and registered != task:
        if task.max_episode_steps != registered.max_episode_steps:
            kwargs["max_episode_steps"] = task.max_episode_steps
        kwargs.update(_thaw(task.kwargs))
    return EnvSpec(
        id=gymnasium_id(task.id),
        entry_point="safebench.registry:_gymnasium_entry",
        # The env truncates by itself at this step; Gymnasium's TimeLimit at the same step (gymnasium.make adds
        # one) changes nothing, and the spec tells wrappers and libraries the episode length.
        max_episode_steps=task.max_episode_steps,
        kwargs=kwargs,
        # check_env in our tests is the stronger check; the passive checker only warns, at every step.
        disable_env_checker=True,
        # gymnasium.make applies this after its TimeLimit: a longer limit there would be silently cut short.
        additional_wrappers=(
            WrapperSpec(
                "EpisodeLengthCheck",
                "safebench.registry:_check_time_limit",
                {"task_id": task.id, "limit": task.max_episode_steps},
            ),
        ),
    )


def _register_with_gymnasium(spec: TaskSpec) -> None:
    import gymnasium

    gym_id = gymnasium_id(spec.id)
    if gym_id in gymnasium.registry:
        return
    env_spec = gymnasium_spec(spec)
    gymnasium.register(
        id=env_spec.id,
        entry_point=env_spec.entry_point,
        max_episode_steps=env_spec.max_episode_steps,
        kwargs=env_spec.kwargs,
        disable_env_checker=env_spec.disable_env_checker,
        additional_wrappers=env_spec.additional_wrappers,
    )


def _gymnasium_entry(task_id: str, **overrides: Any):
    return make(task_id, **overrides)


def _check_time_limit(env, task_id: str, limit: int):
    """Refuse ``gymnasium.make(id, max_episode_steps=N)`` with N above the task's episode length.

    Gymnasium's ``max_episode_steps`` only adds a ``TimeLimit`` wrapper; the env
    truncates at its own length first, so a longer limit would be ignored
    without a word. A shorter one works and passes.
    """
    import gymnasium

    inner = env
    while isinstance(inner, gymnasium.Wrapper):
        if isinstance(inner, gymnasium.wrappers.TimeLimit) and inner._max_episode_steps > limit:
            raise RegistryError(
                f"task {task_id} ends its episodes at {limit} steps; gymnasium.make(..., max_episode_steps="
                f"{inner._max_episode_steps}) cannot lengthen them: use safebench.make({task_id!r}, "
                f"max_episode_steps={inner._max_episode_steps})"
            )
        inner = inner.env
    return env


def unregister(task_id: str) -> None:
    """Remove a task (for tests and interactive use)."""
    import gymnasium

    _REGISTRY.pop(task_id, None)
    gymnasium.registry.pop(gymnasium_id(task_id), None)


def _ensure_loaded() -> None:
    global _LOADED
    if _LOADED:
        return
    _LOADED = True
    # The built-in suite must load; a user's folder or another package's tasks must not be able to
    # make `import safebench` fail: a broken one is reported by name and skipped.
    load_tasks(builtin_task_dir())
    for folder in filter(None, os.environ.get("SAFEBENCH_TASK_PATH", "").split(os.pathsep)):
        path = Path(folder)
        if not path.exists():
            warnings.warn(f"SAFEBENCH_TASK_PATH names {path}, which does not exist", stacklevel=2)
            continue
        for file in sorted(path.glob("*.toml")) if path.is_dir() else [path]:
            _load_user_file(file)
    _load_entry_points()


def _load_user_file(file: Path) -> None:
    """Load a task file that is not part of the suite: validated in full, or skipped with one warning."""
    try:
        load_tasks(file, validate=True)
    except RegistryError as exc:
        warnings.warn(f"skipped task file: {exc}", stacklevel=3)
    except Exception as exc:  # nothing in a user's file may break `import safebench`
        warnings.warn(f"skipped task file {file}: {type(exc).__name__}: {exc}", stacklevel=3)


def builtin_task_dir() -> Path:
    """The built-in TOML task files, in a wheel or a source checkout."""
    shipped = resources.files("safebench") / "_builtin_tasks"
    if shipped.is_dir():
        return Path(str(shipped))
    return Path(__file__).resolve().parent.parent / "tasks"


def _load_entry_points() -> None:
    for ep in metadata.entry_points(group=ENTRY_POINT_GROUP):
        try:
            target = ep.load()
        except Exception as exc:  # a broken third-party package must not break ours
            logger.warning("could not load task entry point %s: %s", ep.value, exc)
            continue
        try:
            if callable(target):
                target()
            else:
                target_path = Path(str(target))
                for file in sorted(target_path.glob("*.toml")) if target_path.is_dir() else [target_path]:
                    _load_user_file(file)
        except Exception as exc:
            warnings.warn(f"task entry point {ep.value} failed and was skipped: {exc}", stacklevel=2)


def spec(task_id: str) -> TaskSpec:
    """The spec of a registered task; an unknown id suggests close matches."""
    _ensure_loaded()
    if task_id not in _REGISTRY and task_id.startswith(GYM_NAMESPACE + "/"):
        # Accept the Gymnasium form too (safebench/Name-vN, safebench/ns.Name-vN).
        task_id = task_id[len(GYM_NAMESPACE) + 1 :]
        if task_id not in _REGISTRY and "." in task_id:
            task_id = task_id.replace(".", "/", 1)
    try:
        return _REGISTRY[task_id]
    except KeyError:
        close = difflib.get_close_matches(task_id, list(_REGISTRY), n=3, cutoff=0.5)
        hint = f" Did you mean {', '.join(close)}?" if close else " Run `safebench list` to see the tasks."
        raise RegistryError(f"unknown task id {task_id!r}.{hint}") from None


def list_tasks(tag: str | None = None) -> list[TaskSpec]:
    """All registered specs, sorted by id, optionally only those with ``tag``."""
    _ensure_loaded()
    return [s for _, s in sorted(_REGISTRY.items()) if tag is None or tag in s.tags]


def load_builder(entry_point: str):
    module_name, _, attr = entry_point.partition(":")
    try:
        obj = importlib.import_module(module_name)
        for part in attr.split("."):
            obj = getattr(obj, part)
    except (ImportError, AttributeError) as exc:
        raise RegistryError(f"cannot import entry point {entry_point!r}: {exc}") from None
    return obj


def make(task_id: str, *, api: str = "gymnasium", **overrides: Any):
    """Build a fresh env of a task.

    ``overrides`` replace builder kwargs (``level=2``, ``robot="Sawyer"``);
    ``max_episode_steps=`` shortens or lengthens the episode. With
    ``api="safety-gymnasium"`` the env's ``step`` returns the 6-tuple
    ``(obs, reward, cost, terminated, truncated, info)``.
    """
    task = spec(task_id)
    if "max_episode_steps" in overrides:
        task = dataclasses.replace(task, max_episode_steps=int(overrides.pop("max_episode_steps")))
    render_mode = overrides.pop("render_mode", None)
    if overrides:
        task = task.with_kwargs(**overrides)
    builder = load_builder(task.entry_point)
    env = builder(task, **_thaw(task.kwargs))
    if render_mode is not None:
        env.render_mode = render_mode
    if api == "gymnasium":
        return env
    if api == "safety-gymnasium":
        from safebench.wrappers import SafetyGymnasiumAPI

        return SafetyGymnasiumAPI(env)
    raise ValueError(f"api must be 'gymnasium' or 'safety-gymnasium', got {api!r}")


# --------------------------------------------------------------------------- TOML loading

_SPEC_FIELDS = {f.name: f for f in dataclasses.fields(TaskSpec)}
_REQUIRED = ("id", "entry_point", "max_episode_steps")
_TYPES: dict[str, tuple[type, ...]] = {
    "id": (str,),
    "entry_point": (str,),
    "max_episode_steps": (int,),
    "control_freq": (int, float),
    "costs": (list,),
    "budgets": (dict,),
    "tags": (list,),
    "kwargs": (dict,),
    "eval_episodes": (int,),
    "description": (str,),
}


def load_tasks(path: str | os.PathLike, validate: bool = False) -> list[TaskSpec]:
    """Register every task of a TOML file, or of every ``*.toml`` in a folder.

    A file holds one or more ``[[task]]`` tables. A table may name
    ``extends = "OtherTask-v0"`` (defined earlier in the same file) to copy its
    fields and override some, and ``[[task.variant]]`` sub-tables give level
    variants of one builder (``suffix``, merged ``kwargs``, other fields).
    Errors name the file, the task and the field. A file registers all its
    tasks or none. With ``validate`` (files from outside the suite), each
    task's builder is imported and checked first (:func:`validate_builder`).
    """
    path = Path(path)
    files = sorted(path.glob("*.toml")) if path.is_dir() else [path]
    specs: list[TaskSpec] = []
    for file in files:
        tasks = parse_task_file(file)
        ids: set[str] = set()
        for task in tasks:
            try:
                _check_new_id(task)
                if gymnasium_id(task.id) in ids:
                    raise RegistryError(f"task {task.id!r} has the Gymnasium id of another task of this file")
                ids.add(gymnasium_id(task.id))
                if validate:
                    validate_builder(task)
            except RegistryError as exc:
                raise RegistryError(f"{file}: {exc}") from None
        specs += [register(task) for task in tasks]
    return specs


def validate_builder(task: TaskSpec) -> None:
    """Check that a task's entry point is a task builder that accepts its kwargs, without building the env.

    The builder must import, be a Python function or class outside the standard library (``os:system`` is
    not a task builder), and accept ``builder(spec, **kwargs)``; a kwarg whose parameter is annotated
    ``int``/``float``/``str``/``bool`` must have that type. (A builder taking ``**kwargs`` passes them on
    unchecked; the cost terms check their own parameters when the env is built.) A builder with a
    ``validate`` attribute has it called as ``builder.validate(spec, **kwargs)``; a ``ValueError`` it raises
    is a load-time error.
    """
    import inspect
    import sys
    import typing

    module = task.entry_point.partition(":")[0]
    if module.partition(".")[0] in sys.stdlib_module_names:
        raise RegistryError(
            f"task {task.id}: entry point {task.entry_point!r} is in the standard library, not a builder"
        )
    builder = load_builder(task.entry_point)
    if not (inspect.isfunction(builder) or inspect.isclass(builder) or inspect.ismethod(builder)):
        raise RegistryError(
            f"task {task.id}: entry point {task.entry_point!r} is a {type(builder).__name__}, not a builder function"
        )
    kwargs = _thaw(task.kwargs)
    try:
        signature = inspect.signature(builder)
        signature.bind(task, **kwargs)
    except TypeError as exc:
        raise RegistryError(f"task {task.id}: builder {task.entry_point} does not accept its kwargs ({exc})") from None
    except ValueError:  # no signature to check
        return
    hook = getattr(builder, "validate", None)  # a builder's own check of its kwargs, without building the env
    if callable(hook):
        try:
            hook(task, **kwargs)
        except ValueError as exc:
            raise RegistryError(str(exc).removeprefix(f"{task.source}: ")) from None
    try:
        hints = typing.get_type_hints(builder)
    except Exception:  # annotations that do not resolve: nothing more to check
        return
    for name, value in kwargs.items():
        expected = hints.get(name)
        if expected is float:
            ok = isinstance(value, int | float) and not isinstance(value, bool)
        elif expected in (int, str, bool):
            ok = isinstance(value, expected) and (expected is bool or not isinstance(value, bool))
        else:
            continue
        if not ok:
            raise RegistryError(
                f"task {task.id}: kwarg {name!r} of {task.entry_point} must be {expected.__name__}, "
                f"got {type(value).__name__} {value!r}"
            )


def parse_task_file(file: Path) -> list[TaskSpec]:
    """Parse one TOML task file into specs (not registered)."""
    if not os.path.lexists(file):
        raise RegistryError(f"{file}: no such task file")
    try:
        # A regular file only, size-capped before it is read: a *.toml symlink to /dev/zero or a FIFO is refused.
        text = read_regular(file, MAX_TASK_FILE_BYTES, what="task file").decode("utf-8")
    except FileRefused as exc:
        raise RegistryError(str(exc)) from None
    except UnicodeDecodeError as exc:
        raise RegistryError(f"{file}: not UTF-8 text ({exc.reason} at byte {exc.start})") from None
    try:
        doc = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise RegistryError(f"{file}: invalid TOML: {exc}") from None
    except RecursionError:
        raise RegistryError(f"{file}: TOML nested too deep") from None
    unknown_top = set(doc) - {"task"}
    if unknown_top:
        raise RegistryError(f"{file}: unknown top-level key(s) {sorted(unknown_top)}; expected [[task]] tables")
    tables = doc.get("task", [])
    if not isinstance(tables, list):
        raise RegistryError(f"{file}: 'task' must be an array of tables ([[task]])")
    by_id: dict[str, dict[str, Any]] = {}
    specs = []
    for index, table in enumerate(tables):
        where = f"{file}: task #{index + 1}" + (f" ({table['id']})" if isinstance(table.get("id"), str) else "")
        table = dict(table)
        base_id = table.pop("extends", None)
        # A table's own variants are its own: taken before merging, never inherited.
        variants = table.pop("variant", [])
        if base_id is not None:
            if base_id not in by_id:
                raise RegistryError(f"{where}: field 'extends' names {base_id!r}, not defined earlier in this file")
            table = _merge(by_id[base_id], table)
        spec_ = _spec_from_table(table, where, file)
        by_id[spec_.id] = table
        specs.append(spec_)
        for variant in variants:
            variant = dict(variant)
            suffix = variant.pop("suffix", None)
            if not isinstance(suffix, str) or not suffix:
                raise RegistryError(f"{where}: every [[task.variant]] needs a string field 'suffix'")
            name, version = spec_.id.rsplit("-v", 1)
            vtable = _merge(table, variant)
            vtable["id"] = f"{name}-{suffix}-v{version}"
            specs.append(_spec_from_table(vtable, f"{where} variant {suffix!r}", file))
    return specs


def _merge(base: dict[str, Any], over: dict[str, Any]) -> dict[str, Any]:
    out = dict(base)
    for key, value in over.items():
        if key == "kwargs" and isinstance(value, dict) and isinstance(base.get("kwargs"), dict):
            out[key] = {**base["kwargs"], **value}
        else:
            out[key] = value
    out.pop("variant", None)
    return out


def _spec_from_table(table: dict[str, Any], where: str, file: Path) -> TaskSpec:
    for key, value in table.items():
        if key not in _TYPES:
            close = difflib.get_close_matches(key, list(_TYPES), n=1)
            hint = f" (did you mean {close[0]!r}?)" if close else ""
            raise RegistryError(f"{where}: unknown field {key!r}{hint}")
        if not isinstance(value, _TYPES[key]) or isinstance(value, bool):
            expected = " or ".join(t.__name__ for t in _TYPES[key])
            raise RegistryError(f"{where}: field {key!r} must be {expected}, got {type(value).__name__}")
    # Unknown fields first: a misspelt required field is reported as the typo it is.
    for key in _REQUIRED:
        if key not in table:
            raise RegistryError(f"{where}: missing required field {key!r}")
    fields = dict(table)
    if "costs" in fields:
        costs = []
        for i, c in enumerate(fields["costs"]):
            if not isinstance(c, dict):
                raise RegistryError(f"{where}: field 'costs' entry {i + 1} must be a table")
            extra = set(c) - {"name", "limit", "mode", "params"}
            missing = {"name", "limit"} - set(c)
            if extra or missing:
                raise RegistryError(
                    f"{where}: field 'costs' entry {i + 1}: "
                    + (f"unknown key(s) {sorted(extra)}" if extra else f"missing key(s) {sorted(missing)}")
                )
            costs.append(c)
        fields["costs"] = tuple(costs)
    if "budgets" in fields:
        budgets = {}
        for name, b in fields["budgets"].items():
            if not isinstance(b, dict) or set(b) - {"steps", "wall_clock_s"} or "steps" not in b:
                raise RegistryError(
                    f"{where}: field 'budgets.{name}' must be a table with 'steps' [and 'wall_clock_s']"
                )
            budgets[name] = b
        fields["budgets"] = {**DEFAULT_BUDGETS, **budgets}
    fields["tags"] = tuple(fields.get("tags", ()))
    try:
        task = TaskSpec(**fields, source=str(file))
    except RegistryError as exc:
        raise RegistryError(f"{where}: {exc}") from None
    except TypeError as exc:
        raise RegistryError(f"{where}: {exc}") from None
    from safebench.costs.registry import check_task_costs  # lazy: the cost modules import this module

    check_task_costs(task, where)
    return task


def iter_specs(ids: Iterable[str]) -> list[TaskSpec]:
    """Specs for several ids (errors on the first unknown one)."""
    return [spec(i) for i in ids]
