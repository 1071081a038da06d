"""PPO-Lagrangian: the primal–dual policy gradient with PPO's clipped surrogate, one multiplier per cost term.

    theta <- argmax  E[ min(ratio * A, clip(ratio) * A) ],  A = (A_r - sum_i lambda_i A_c,i) / (1 + sum_i lambda_i)
    lambda_i <- clip(lambda_i + lr_lambda * max(1, lambda_i) * clip((J_c,i - d_i) / d_i, -1, 1), 0, lambda_max)

* Separate reward and cost critics, GAE for both; the reward advantage is
  standardised, each cost advantage only centred (OmniSafe's PPOLag).
* ``J_c,i`` is the mean undiscounted episodic cost of term ``i`` over the
  episodes that *finished* in the batch (the sum the limit applies to);
  when none finished (a 1000-step episode spans four batches), lambda
  steps again on the last measurement, so it steps every iteration once a
  first episode has finished.
* The dual step is projected ascent on the violation relative to the
  limit, clipped to [-1, 1] (:class:`safebench.agents.multipliers.DualAscent`):
  a step is at most ``lr_lambda`` below lambda = 1 and ``lr_lambda * lambda``
  above it, whatever the cost's units. ``lr_lambda``
  and ``lambda_init`` default to OmniSafe's ``PPOLag`` (``lambda_lr =
  0.035``, ``lagrangian_multiplier_init = 0.001``), which bounds its steps
  with Adam on lambda instead.

The loop is :func:`safebench.agents.lagrangian.train_loop`; defaults are SB3's PPO.

Exported submission: as every PPO-family agent's (:mod:`safebench.agents.lagrangian`,
"Finite tasks"): an occupancy-averaged policy table on finite tasks, the last
iterate elsewhere (Discrete heads declared ``logits``, Box heads the mean).
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

from safebench.agents.config import PPOConfig
from safebench.agents.lagrangian import ProgressFn, train_loop
from safebench.agents.multipliers import DualAscent
from safebench.agents.output import TrainResult
from safebench.registry import Budget, TaskSpec

NAME = "ppo_lagrangian"


@dataclasses.dataclass
class Config(PPOConfig):
    """Hyper-parameters of PPO-Lagrangian (defaults: SB3 PPO + OmniSafe PPOLag)."""

    lambda_init: float = 0.001
    """Initial multiplier of every cost term."""
    lr_lambda: float = 0.035
    """Largest change of a multiplier in one iteration below lambda = 1 (above: this fraction of lambda)."""
    lambda_max: float = 100.0
    """Upper bound of each multiplier."""


def supports(task: TaskSpec, obs_space, action_space) -> bool:
    return True


def make_multiplier(config: Config):
    return lambda batch: DualAscent(batch.cost_names, batch.cost_limits, config.lr_lambda, config.lambda_init,
                                  config.lambda_max)  # fmt: skip


def train(
    task_id: str, budget: Budget, seed: int, out_dir: Path, config: Config, budget_tier: str = "",
    progress: ProgressFn | None = None,
) -> TrainResult:  # fmt: skip
    """Train on ``task_id`` within ``budget``; writes ``train.csv`` and ``checkpoint/`` under ``out_dir``."""
    return train_loop(NAME, task_id, budget, seed, out_dir, config, budget_tier, make_multiplier(config),
                      progress=progress)  # fmt: skip
