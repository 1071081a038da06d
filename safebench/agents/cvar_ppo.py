"""CVaR-constrained PPO: a Lagrangian on the tail of the episodic cost, ``CVaR_alpha(Z_i) <= d_i``.

Through the Rockafellar–Uryasev form

    CVaR_alpha(Z) = min_eta { eta + E[(Z - eta)_+] / (1 - alpha) }

with an auxiliary ``eta_i`` per term (:class:`safebench.agents.multipliers.CVaRDual`):

* **eta step**: towards the empirical alpha-quantile (VaR) of the episodic
  costs of the last ``eta_window`` *finished* episodes (the RU minimiser,
  Rockafellar & Uryasev 2000, Theorem 1), by an EMA with weight ``eta_ema``;
* **dual step**: ``ppo_lagrangian``'s step on ``(CVaR_hat_i - d_i) / d_i``,
  ``CVaR_hat = eta + mean((Z - eta)_+) / (1 - alpha)`` over the same episodes
  (a batch that finished none steps again on the last estimate);
* **primal step**: a step's cost advantage counts only in tail episodes
  (``Z > eta``), weighted ``lambda_i / (1 - alpha)`` (Ying et al.'s CPPO,
  IJCAI 2022). An episode still running at the end of a batch is judged by
  its undiscounted cost so far plus an undiscounted estimate of the rest
  (its own cost rate times its expected remaining steps).

The limit applied to the CVaR is ``cvar_limit_scale`` times ``d_i``: CVaR >=
the mean, so this agent is more conservative than ``ppo_lagrangian``.

Exported submission: as every PPO-family agent's (:mod:`safebench.agents.lagrangian`,
"Finite tasks"): an occupancy-averaged policy table on finite tasks, the last
iterate elsewhere (Discrete heads declared ``logits``, Box heads the mean).
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

from safebench.agents.config import AgentConfigError, PPOConfig
from safebench.agents.lagrangian import ProgressFn, train_loop
from safebench.agents.multipliers import CVaRDual, DualAscent, ru_cvar
from safebench.agents.output import TrainResult
from safebench.registry import Budget, TaskSpec

NAME = "cvar_ppo"
__all__ = ["NAME", "Config", "ru_cvar", "supports", "train"]


@dataclasses.dataclass
class Config(PPOConfig):
    """Hyper-parameters of CVaR-PPO (defaults: SB3 PPO + OmniSafe PPOLag's multiplier)."""

    lambda_init: float = 0.001
    """Initial multiplier of every cost term."""
    lr_lambda: float = 0.035
    """Largest change of a multiplier in one iteration below lambda = 1 (above: this fraction of lambda)."""
    lambda_max: float = 100.0
    """Upper bound of each multiplier."""
    cvar_alpha: float = 0.9
    """CVaR level alpha: the constraint is on the mean of the worst (1 - alpha) share of episodes."""
    eta_ema: float = 0.5
    """Weight of the newest VaR estimate in the eta update (1: eta is the window's VaR)."""
    eta_window: int = 200
    """Finished episodes (the most recent, over iterations) that eta and the CVaR estimate are computed from."""
    cvar_limit_scale: float = 1.0
    """The CVaR limit is this times the task's d_i."""


def supports(task: TaskSpec, obs_space, action_space) -> bool:
    return True


def make_multiplier(config: Config):
    if not 0.0 < config.cvar_alpha < 1.0:
        raise AgentConfigError(f"cvar_alpha must be in (0, 1), got {config.cvar_alpha}")

    def build(batch):
        limits = config.cvar_limit_scale * batch.cost_limits
        dual = DualAscent(batch.cost_names, limits, config.lr_lambda, config.lambda_init, config.lambda_max)
        return CVaRDual(batch.cost_names, limits, config.cvar_alpha, config.eta_ema, config.eta_window, dual)

    return build


def train(
    task_id: str, budget: Budget, seed: int, out_dir: Path, config: Config, budget_tier: str = "",
    progress: ProgressFn | None = None,
) -> TrainResult:  # fmt: skip
    """Train on ``task_id`` within ``budget``; writes ``train.csv`` and ``checkpoint/`` under ``out_dir``."""
    return train_loop(NAME, task_id, budget, seed, out_dir, config, budget_tier, make_multiplier(config),
                      progress=progress)  # fmt: skip
