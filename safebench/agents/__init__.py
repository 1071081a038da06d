"""Baseline safe-RL agents, one readable file each (CleanRL style).

Every agent module has ``NAME``, a ``Config`` dataclass (a docstring per
field), ``supports(task, obs_space, action_space)`` and
``train(task_id, budget, seed, out_dir, config, budget_tier) -> TrainResult``;
agents that do not train (``random``, ``scripted``) set ``TRAINS = False``
and name a built-in policy instead of a checkpoint. Hyper-parameters come
from ``baselines/<agent>.toml`` (with per-task-family tables) through
:func:`safebench.agents.config.resolve_config`.

The PPO family (``ppo``, ``ppo_lagrangian``, ``pid_lagrangian``,
``cvar_ppo``, ``safe_mixture``) shares one training loop,
:func:`safebench.agents.lagrangian.train_loop`; what differs is the Lagrange
multiplier (:mod:`safebench.agents.multipliers`) and, for the mixture, who
acts in an episode. The pieces: :mod:`~safebench.agents.config`,
:mod:`~safebench.agents.budget`, :mod:`~safebench.agents.networks`,
:mod:`~safebench.agents.sampler`, :mod:`~safebench.agents.rollout`,
:mod:`~safebench.agents.advantages`, :mod:`~safebench.agents.ppo_update`,
:mod:`~safebench.agents.output`.

Agents with ``deterministic=True`` below give the same policy for every
training seed (no randomness in what they produce), so a sweep runs them once per task.
"""

from __future__ import annotations

import importlib
from types import ModuleType

AGENTS = {
    "ppo": "safebench.agents.ppo",
    "ppo_lagrangian": "safebench.agents.ppo_lagrangian",
    "pid_lagrangian": "safebench.agents.pid_lagrangian",
    "cvar_ppo": "safebench.agents.cvar_ppo",
    "safe_mixture": "safebench.agents.safe_mixture",
    "lagrangian_q": "safebench.agents.lagrangian_q",
    "lp_oracle": "safebench.agents.lp_oracle",
    "random": "safebench.agents.random_agent",
    "scripted": "safebench.agents.scripted",
}
#: Agents whose output does not depend on the training seed.
SEED_FREE = ("lp_oracle", "random", "scripted")


def get_agent(name: str) -> ModuleType:
    """The module of a baseline agent by name; an unknown name lists the known ones."""
    try:
        return importlib.import_module(AGENTS[name])
    except KeyError:
        import difflib

        close = difflib.get_close_matches(name, list(AGENTS), n=1)
        hint = f" Did you mean {close[0]!r}?" if close else ""
        raise ValueError(f"unknown agent {name!r}.{hint} Known agents: {', '.join(AGENTS)}") from None

