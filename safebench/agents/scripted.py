"""``scripted``: the task family's hand-written safe controller, no training.

It is the ``pi_safe`` of ``safe_mixture`` and the "safe but weak" reference
of the tables: ``scripted_policy(spec)`` in the task's builder module (e.g.
the pendulum's low-gain damping controller, ``safebench.scenes.pendulum.DampingPolicy``),
scored as the built-in policy ``scripted``. Deterministic, so a sweep runs it
once per task.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

from safebench.agents.output import TrainResult, untrained
from safebench.policy.base import builtin_policy
from safebench.registry import Budget, TaskSpec

NAME = "scripted"
TRAINS = False


@dataclasses.dataclass
class Config:
    """No hyper-parameters."""


def supports(task: TaskSpec, obs_space, action_space) -> bool:
    try:
        builtin_policy("scripted", task, action_space)
    except ValueError:
        return False
    return True


def train(
    task_id: str, budget: Budget, seed: int, out_dir: Path, config: Config, budget_tier: str = ""
) -> TrainResult:
    """Nothing to train: returns a result that names the built-in policy."""
    return untrained(NAME, task_id, budget, seed, budget_tier, config)
