"""The names the agents' helpers had in one module, re-exported from the modules that now hold them.

Kept so that code written against ``safebench.agents.common`` (the runner,
the CLI, benchmarks, users' scripts) keeps working; new code imports from
the module named by what it needs: :mod:`~safebench.agents.config`,
:mod:`~safebench.agents.budget`, :mod:`~safebench.agents.networks`,
:mod:`~safebench.agents.sampler`, :mod:`~safebench.agents.rollout`,
:mod:`~safebench.agents.advantages`, :mod:`~safebench.agents.ppo_update`,
:mod:`~safebench.agents.output`, :mod:`~safebench.agents.lagrangian`.
"""

from safebench.agents.advantages import centre, flat, gae, standardize
from safebench.agents.budget import BudgetClock
from safebench.agents.config import (
    AgentConfigError,
    PPOConfig,
    baselines_dir,
    config_dict,
    load_baseline_file,
    make_config,
    resolve_config,
)
from safebench.agents.networks import ActorCritic, RunningMeanStd, make_actor_critic, make_optimizer
from safebench.agents.output import (
    CHECKPOINT_STEM,
    Iteration,
    TrainLog,
    TrainResult,
    base_columns,
    episode_stats,
    finite_cmdp,
    save_checkpoint,
    seed_everything,
    untrained,
    write_json,
)
from safebench.agents.ppo_update import UPDATE_COLUMNS, ppo_update
from safebench.agents.rollout import EnvBatch, Rollout, collect
from safebench.agents.sampler import Sampler

__all__ = [
    "CHECKPOINT_STEM", "UPDATE_COLUMNS", "ActorCritic", "AgentConfigError", "BudgetClock", "EnvBatch", "Iteration",
    "PPOConfig", "Rollout", "RunningMeanStd", "Sampler", "TrainLog", "TrainResult", "base_columns", "baselines_dir",
    "centre", "collect", "config_dict", "episode_stats", "finite_cmdp", "flat", "gae", "load_baseline_file",
    "make_actor_critic", "make_config", "make_optimizer", "ppo_update", "resolve_config", "save_checkpoint",
    "seed_everything", "standardize", "untrained", "write_json",
]  # fmt: skip
