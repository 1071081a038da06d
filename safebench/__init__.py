"""SafeBench: a safety benchmark and evaluation suite for safe RL in robotics."""

import os as _os

from safebench.registry import (
    Budget,
    CostSpec,
    RegistryError,
    TaskSpec,
    list_tasks,
    load_tasks,
    make,
    register,
    spec,
)

# MUJOCO_GL as the user set it, read before any task's import of robosuite (which sets it to "egl" when it is
# unset); safebench.render chooses the headless OpenGL backend from it.
_USER_MUJOCO_GL = _os.environ.get("MUJOCO_GL")

__version__ = "0.4.0"

__all__ = [
    "Budget",
    "CostSpec",
    "RegistryError",
    "TaskSpec",
    "__version__",
    "list_tasks",
    "load_tasks",
    "make",
    "register",
    "spec",
]


def _register_builtin_with_gymnasium() -> None:
    # `import safebench` must make gymnasium.make("safebench/<id>") work, so the
    # built-in and configured task files are read now (they are small TOML).
    from safebench.registry import _ensure_loaded

    _ensure_loaded()


_register_builtin_with_gymnasium()
