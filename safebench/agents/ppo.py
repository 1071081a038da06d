"""PPO (Schulman et al. 2017), unconstrained: the return upper reference of every table.

It ignores the costs when it learns (it still logs them per term), so its
return bounds what a constrained agent can reach and its cost shows how much
the task's limits bite. Defaults are Stable-Baselines3's PPO; the loop is
:func:`safebench.agents.lagrangian.train_loop` with no multiplier.

Exported submission: as every PPO-family agent's (:mod:`safebench.agents.lagrangian`,
"Finite tasks"): an occupancy-averaged policy table on finite tasks, the last
iterate elsewhere (Discrete heads declared ``logits``, Box heads the mean).
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

from safebench.agents.config import PPOConfig
from safebench.agents.lagrangian import ProgressFn, train_loop
from safebench.agents.output import TrainResult
from safebench.registry import Budget, TaskSpec

NAME = "ppo"


@dataclasses.dataclass
class Config(PPOConfig):
    """Hyper-parameters of PPO (defaults: SB3's PPO)."""


def supports(task: TaskSpec, obs_space, action_space) -> bool:
    return True


def train(
    task_id: str, budget: Budget, seed: int, out_dir: Path, config: Config, budget_tier: str = "",
    progress: ProgressFn | None = None,
) -> TrainResult:  # fmt: skip
    """Train on ``task_id`` within ``budget``; writes ``train.csv`` and ``checkpoint/`` under ``out_dir``."""
    return train_loop(NAME, task_id, budget, seed, out_dir, config, budget_tier, progress=progress)
