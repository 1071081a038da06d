"""The exact optimum of a finite task: ``safebench.cmdp.solve_lp`` on the task's own CMDP.

No env step is taken: the occupancy-measure LP
(:mod:`safebench.cmdp.lp`) gives the optimal stationary policy, its discounted ``J_r`` and ``J_c``
and the multiplier ``lambda*``. It is the ground truth that the tabular and
primal–dual agents are checked against. ``final`` holds those exact values;
the CSV has one row with them. The submission is the LP policy itself, a
policy table (:mod:`safebench.policy.table`) scored by sampling: when the
optimum randomises (a binding constraint mixes two actions in a state), the
scored policy is still the optimum, not its argmax.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

from safebench.agents.budget import BudgetClock
from safebench.agents.config import config_dict
from safebench.agents.output import TABLE_SUBMISSION, TrainLog, TrainResult, finite_cmdp
from safebench.cmdp import evaluate_policy, solve_lp
from safebench.policy.table import save_table
from safebench.registry import Budget, TaskSpec

NAME = "lp_oracle"


@dataclasses.dataclass
class Config:
    """The LP oracle has no hyper-parameters; ``limit_scale`` exists to study the limit's effect."""

    limit_scale: float = 1.0
    """Solve with limit ``limit_scale * d``."""


def supports(task: TaskSpec, obs_space, action_space) -> bool:
    import gymnasium as gym

    return isinstance(obs_space, gym.spaces.Discrete) and isinstance(action_space, gym.spaces.Discrete)


def train(
    task_id: str, budget: Budget, seed: int, out_dir: Path, config: Config, budget_tier: str = ""
) -> TrainResult:
    """Solve the task's LP; writes ``train.csv`` (one row) and ``submission/policy.json`` under ``out_dir``."""
    clock = BudgetClock(budget)
    env, cmdp = finite_cmdp(task_id)
    cost = env.unwrapped.task_spec.costs[0]
    sol = solve_lp(cmdp, config.limit_scale * cost.limit)
    exact = evaluate_policy(cmdp, sol.policy)
    log = TrainLog(Path(out_dir) / "train.csv", ["iteration", "steps", "wall_time_s", "J_r", "J_c", "lambda"])
    log.write(
        {"iteration": 1, "steps": 0, "wall_time_s": clock.elapsed, "J_r": sol.J_r, "J_c": sol.J_c, "lambda": sol.lam}
    )
    log.close()
    final = {
        "J_r": sol.J_r,
        "J_c": sol.J_c,
        "lambda": {cost.name: sol.lam},
        "policy": sol.policy.tolist(),
        "policy_J_r": exact.J_r,
        "policy_J_c": exact.J_c,
    }
    table = save_table(sol.policy, Path(out_dir) / TABLE_SUBMISSION, task_id,
                       {"agent": NAME, "J_r": sol.J_r, "J_c": sol.J_c})  # fmt: skip
    return TrainResult(
        NAME, task_id, seed, budget_tier, budget.steps, 0, clock.elapsed, "exact",
        Path(out_dir) / "train.csv", table, config_dict(config), final, policy_source=str(table),
    )  # fmt: skip
