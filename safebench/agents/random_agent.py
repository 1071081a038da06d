"""``random``: uniform actions, no training; the floor of every table.

Scored as the built-in policy ``random`` (:class:`safebench.policy.base.RandomPolicy`),
seeded by the evaluation root seed, so its record is the same for every
training seed: a sweep runs it once per task.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

from safebench.agents.output import TrainResult, untrained
from safebench.registry import Budget, TaskSpec

NAME = "random"
TRAINS = False


@dataclasses.dataclass
class Config:
    """No hyper-parameters."""


def supports(task: TaskSpec, obs_space, action_space) -> bool:
    return True


def train(
    task_id: str, budget: Budget, seed: int, out_dir: Path, config: Config, budget_tier: str = ""
) -> TrainResult:
    """Nothing to train: returns a result that names the built-in policy."""
    return untrained(NAME, task_id, budget, seed, budget_tier, config)
