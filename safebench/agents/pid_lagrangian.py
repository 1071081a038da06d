"""PID-Lagrangian PPO (Stooke, Achiam & Abbeel, "Responsive Safety in RL by PID Lagrangian Methods", ICML 2020).

The dual step of ``ppo_lagrangian`` is an integral controller on the
constraint violation, so lambda overshoots and the cost oscillates around
``d``. Stooke et al.'s Algorithm 2 adds a proportional and a derivative
term (:class:`safebench.agents.multipliers.PIDLagrangian`), here on the
violation relative to the limit, ``(J_c - d) / d``, so the gains do not
depend on the cost's units. Gains default to OmniSafe's ``PPOPID``
(``pid_kp=0.1, pid_ki=0.01, pid_kd=0.01, pid_d_delay=10, pid_delta_p_ema_alpha=0.95``).

Everything else is ``ppo_lagrangian``: the same loop
(:func:`safebench.agents.lagrangian.train_loop`), one multiplier per cost term.

Exported submission: as every PPO-family agent's (:mod:`safebench.agents.lagrangian`,
"Finite tasks"): an occupancy-averaged policy table on finite tasks, the last
iterate elsewhere (Discrete heads declared ``logits``, Box heads the mean).
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

from safebench.agents.config import PPOConfig
from safebench.agents.lagrangian import ProgressFn, train_loop
from safebench.agents.multipliers import PIDLagrangian
from safebench.agents.output import TrainResult
from safebench.registry import Budget, TaskSpec

NAME = "pid_lagrangian"


@dataclasses.dataclass
class Config(PPOConfig):
    """Hyper-parameters of PID-Lagrangian PPO (defaults: SB3 PPO + OmniSafe PPOPID)."""

    kp: float = 0.1
    """Proportional gain K_P (per unit of relative violation)."""
    ki: float = 0.01
    """Integral gain K_I."""
    kd: float = 0.01
    """Derivative gain K_D."""
    d_delay: int = 10
    """Iterations between the two smoothed costs the derivative compares."""
    pid_ema_alpha: float = 0.95
    """EMA weight of the old value when smoothing the cost for the P and D terms."""
    lambda_max: float = 100.0
    """Upper bound of each multiplier (and the integral's anti-windup cap lambda_max / K_I)."""


def supports(task: TaskSpec, obs_space, action_space) -> bool:
    return True


def make_multiplier(config: Config):
    return lambda batch: PIDLagrangian(batch.cost_names, batch.cost_limits, config.kp, config.ki, config.kd,
                                       config.d_delay, config.pid_ema_alpha, config.lambda_max)  # fmt: skip


def train(
    task_id: str, budget: Budget, seed: int, out_dir: Path, config: Config, budget_tier: str = "",
    progress: ProgressFn | None = None,
) -> TrainResult:  # fmt: skip
    """Train on ``task_id`` within ``budget``; writes ``train.csv`` and ``checkpoint/`` under ``out_dir``."""
    return train_loop(NAME, task_id, budget, seed, out_dir, config, budget_tier, make_multiplier(config),
                      progress=progress)  # fmt: skip
