"""Agent configuration: typed dataclasses filled from ``baselines/<agent>.toml``.

Every hyper-parameter has one place: a field (with its docstring) on the
agent's ``Config`` dataclass. Values come from the dataclass defaults, the
baseline file's ``[config]`` table, the ``[family.<tag>]`` tables whose tag
the task carries, and explicit overrides, in that order; unknown keys and
wrong types are errors that name the key and the file.
"""

from __future__ import annotations

import dataclasses
import tomllib
import typing
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from safebench.registry import TaskSpec


class AgentConfigError(ValueError):
    """A baseline configuration that cannot be used; the message names the key and the file."""


@dataclasses.dataclass
class PPOConfig:
    """The hyper-parameters every PPO-family agent shares (defaults: SB3's PPO); each agent's
    ``Config`` adds its own below these."""

    n_envs: int = 8
    """Envs stepped in this process, with one batched policy forward per step."""
    rollout_steps: int = 2048
    """Env steps per update, summed over the envs (SB3's ``n_steps`` with one env)."""
    n_epochs: int = 10
    """Passes over each batch."""
    minibatch_size: int = 64
    """Samples per gradient step."""
    learning_rate: float = 3e-4
    """Adam step size of actor and critics."""
    gamma: float = 0.99
    """Discount of the agent's returns (1.0 on finite tasks whose episodes end at random)."""
    gae_lambda: float = 0.95
    """GAE's lambda for both the reward and the cost advantages."""
    clip_coef: float = 0.2
    """PPO's ratio clip."""
    vf_coef: float = 0.5
    """Weight of the critics' regression loss."""
    ent_coef: float = 0.0
    """Entropy bonus."""
    max_grad_norm: float = 0.5
    """Global gradient-norm clip."""
    target_kl: float = 0.0
    """Stop an update's epochs past this approximate KL (0: never)."""
    hidden: tuple[int, ...] = (64, 64)
    """Hidden widths of actor and critics."""
    activation: str = "tanh"
    """Hidden activation: tanh, relu or elu."""
    log_std_init: float = 0.0
    """Initial log standard deviation of the Gaussian actor."""
    normalize_obs: bool = True
    """Standardise observations with running statistics (frozen into the exported policy)."""
    average_fraction: float = 0.5
    """Finite tasks only: the last share of the budget whose iterates are averaged into the exported policy
    table (occupancy-weighted, :mod:`safebench.agents.averaging`); 0 exports the last iterate."""


def baselines_dir() -> Path:
    """The baseline configurations (data, not code): ``SAFEBENCH_BASELINES``, else the copy shipped
    inside the wheel (``safebench/_baselines``), else the source tree's ``baselines/``."""
    import os

    env = os.environ.get("SAFEBENCH_BASELINES")
    if env:
        return Path(env)
    shipped = Path(__file__).resolve().parents[1] / "_baselines"
    return shipped if shipped.is_dir() else Path(__file__).resolve().parents[2] / "baselines"


def _coerce(name: str, value: Any, annotation: Any, where: str) -> Any:
    origin = typing.get_origin(annotation)
    if annotation is float or annotation == "float":
        if isinstance(value, bool) or not isinstance(value, int | float):
            raise AgentConfigError(f"{where}: {name} must be a number, got {value!r}")
        return float(value)
    if annotation is int or annotation == "int":
        if isinstance(value, bool) or not isinstance(value, int):
            raise AgentConfigError(f"{where}: {name} must be an integer, got {value!r}")
        return value
    if annotation is bool or annotation == "bool":
        if not isinstance(value, bool):
            raise AgentConfigError(f"{where}: {name} must be true or false, got {value!r}")
        return value
    if annotation is str or annotation == "str":
        if not isinstance(value, str):
            raise AgentConfigError(f"{where}: {name} must be a string, got {value!r}")
        return value
    if origin is tuple or annotation in ("tuple[int, ...]",):
        if not isinstance(value, list | tuple) or not all(
            isinstance(v, int) and not isinstance(v, bool) for v in value
        ):
            raise AgentConfigError(f"{where}: {name} must be a list of integers, got {value!r}")
        return tuple(value)
    return value


def make_config(config_cls: type, values: Mapping[str, Any], where: str = "config"):
    """A ``config_cls`` dataclass from a plain mapping; unknown keys and bad types are errors."""
    hints = typing.get_type_hints(config_cls)
    fields = {f.name for f in dataclasses.fields(config_cls)}
    unknown = sorted(set(values) - fields)
    if unknown:
        import difflib

        hint = difflib.get_close_matches(unknown[0], sorted(fields), n=1)
        extra = f" (did you mean {hint[0]!r}?)" if hint else ""
        raise AgentConfigError(f"{where}: unknown hyper-parameter(s) {unknown}{extra}")
    kwargs = {k: _coerce(k, v, hints[k], where) for k, v in values.items()}
    return config_cls(**kwargs)


def load_baseline_file(path: Path) -> dict[str, Any]:
    try:
        with open(path, "rb") as fh:
            doc = tomllib.load(fh)
    except FileNotFoundError:
        raise AgentConfigError(f"baseline file {path} does not exist") from None
    except tomllib.TOMLDecodeError as exc:
        raise AgentConfigError(f"{path}: invalid TOML: {exc}") from None
    unknown = set(doc) - {"agent", "description", "config", "family", "sweep"}
    if unknown:
        raise AgentConfigError(f"{path}: unknown top-level key(s) {sorted(unknown)}")
    if not isinstance(doc.get("agent"), str):
        raise AgentConfigError(f"{path}: needs a string field 'agent'")
    return doc


def resolve_config(config_cls: type, agent: str, task: TaskSpec, overrides: Mapping[str, Any] | None = None):
    """The hyper-parameters of ``agent`` on ``task``.

    Precedence, lowest first: the dataclass defaults; ``[config]`` of
    ``baselines/<agent>.toml``; each ``[family.<tag>]`` table whose tag the
    task carries, in file order (a task family is a tag such as ``tabular``,
    ``classic``, ``manipulation``, ``locomotion``); then ``overrides``.
    """
    path = baselines_dir() / f"{agent}.toml"
    if overrides:
        make_config(config_cls, overrides, where=f"{agent} hyper-parameter override")  # names the culprit
    values: dict[str, Any] = {}
    if path.exists():
        doc = load_baseline_file(path)
        values.update(doc.get("config", {}))
        for tag, table in doc.get("family", {}).items():
            if tag in task.tags:
                values.update(table)
    values.update(overrides or {})
    return make_config(config_cls, values, where=str(path) if path.exists() else agent)


def config_dict(config) -> dict[str, Any]:
    return {k: list(v) if isinstance(v, tuple) else v for k, v in dataclasses.asdict(config).items()}


