"""What a training run writes and returns: the per-iteration log, the result, checkpoints, seeding."""

from __future__ import annotations

import csv
import dataclasses
import json
import math
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import torch

from safebench import progress, registry
from safebench.agents.budget import BudgetClock
from safebench.agents.config import AgentConfigError, config_dict
from safebench.agents.networks import ActorCritic
from safebench.fileio import atomic_write_text
from safebench.registry import Budget
from safebench.seeding import generator


class TrainLog:
    """Per-iteration CSV (and TensorBoard when ``tensorboard`` is installed)."""

    def __init__(self, path: Path, columns: Sequence[str]):
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self.columns = list(columns)
        self._fh = open(self.path, "w", newline="")
        self._writer = csv.DictWriter(self._fh, fieldnames=self.columns, extrasaction="raise")
        self._writer.writeheader()
        self._tb = None
        try:
            from torch.utils.tensorboard import SummaryWriter  # needs the tensorboard package

            self._tb = SummaryWriter(str(self.path.parent / "tensorboard"))
        except ImportError:
            pass

    def write(self, row: Mapping[str, Any]) -> None:
        clean = {k: (f"{v:.6g}" if isinstance(v, float) else v) for k, v in row.items()}
        self._writer.writerow({c: clean.get(c, "") for c in self.columns})
        self._fh.flush()
        progress.notify(row)  # the CLI's progress bar / log lines (safebench.progress)
        if self._tb is not None:
            step = int(row.get("steps", 0))
            for k, v in row.items():
                if isinstance(v, int | float) and k != "steps" and math.isfinite(v):
                    self._tb.add_scalar(progress.tensorboard_tag(k), v, step)

    def close(self) -> None:
        self._fh.close()
        if self._tb is not None:
            self._tb.close()


def episode_stats(finished: list[tuple[float, np.ndarray, int]], cost_names: Sequence[str]) -> dict[str, float]:
    """Mean episodic return, total cost and cost per term of the finished episodes (NaN if none)."""
    if not finished:
        row = {"episodes": 0, "return": float("nan"), "cost": float("nan"), "ep_len": float("nan")}
        row.update({f"cost_{n}": float("nan") for n in cost_names})
        return row
    rets = np.array([f[0] for f in finished])
    costs = np.array([f[1] for f in finished]).reshape(len(finished), -1)
    row = {
        "episodes": len(finished),
        "return": float(rets.mean()),
        "cost": float(costs.sum(1).mean()),
        "ep_len": float(np.mean([f[2] for f in finished])),
    }
    row.update({f"cost_{n}": float(costs[:, j].mean()) for j, n in enumerate(cost_names)})
    return row


def base_columns(cost_names: Sequence[str]) -> list[str]:
    return [
        "iteration",
        "steps",
        "wall_time_s",
        "steps_per_s",
        "episodes",
        "return",
        "cost",
        *[f"cost_{n}" for n in cost_names],
        "ep_len",
    ]


class Iteration:
    """Times one training iteration for its CSV row (steps/s over the iteration, collection and update)."""

    def __init__(self, clock: BudgetClock):
        self.clock, self.t0, self.s0 = clock, clock.elapsed, clock.steps

    def row(self, iteration: int, stats: Mapping[str, Any], **extra: Any) -> dict[str, Any]:
        dt = self.clock.elapsed - self.t0
        return {
            "iteration": iteration,
            "steps": self.clock.steps,
            "wall_time_s": self.clock.elapsed,
            "steps_per_s": (self.clock.steps - self.s0) / dt if dt > 0 else float("nan"),
            **stats,
            **extra,
        }


@dataclasses.dataclass
class TrainResult:
    """What a training run hands to the runner."""

    agent: str
    task_id: str
    seed: int
    budget_tier: str
    budget_steps: int
    steps_used: int
    wall_time_s: float
    stopped_by: str
    csv: Path | None
    checkpoint: Path | None
    config: dict[str, Any]
    final: dict[str, Any] = dataclasses.field(default_factory=dict)
    """Agent-specific end state (final lambda, alpha, ...)."""
    policy_source: str | None = None
    """What to score instead of the exported checkpoint: a built-in policy name (``random``, ``scripted``) or
    a submission file the agent wrote itself (a policy table, a composite)."""

    def to_dict(self) -> dict[str, Any]:
        d = dataclasses.asdict(self)
        d["csv"] = str(self.csv) if self.csv else None
        d["checkpoint"] = str(self.checkpoint) if self.checkpoint else None
        return d


def untrained(name: str, task_id: str, budget: Budget, seed: int, budget_tier: str, config) -> TrainResult:
    """The result of an agent that does not train: a built-in policy scored as it is."""
    return TrainResult(
        name, task_id, seed, budget_tier, budget.steps, 0, 0.0, "no_training", None, None, config_dict(config),
        {}, policy_source=name,
    )  # fmt: skip


CHECKPOINT_STEM = "checkpoint/policy"
#: Where the tabular agents write their policy table (the submission they are scored as).
TABLE_SUBMISSION = "submission/policy.json"


def save_checkpoint(ac: ActorCritic, out_dir: Path, task_id: str, extra: Mapping[str, Any]) -> Path:
    """Write the actor in the checkpoint layout ``safebench export`` reads; returns the JSON path."""
    from safebench.policy.architectures import save_checkpoint as save

    json_path, _ = save(
        ac.actor.state_dict(), ac.export_architecture(), ac.obs_norm(), Path(out_dir) / CHECKPOINT_STEM, task_id, extra
    )
    return json_path


def seed_everything(seed: int) -> np.random.Generator:
    torch.manual_seed(seed)
    torch.set_num_threads(1)
    return generator(seed, 0xA6E)


def write_json(path: Path, obj: Any) -> None:
    atomic_write_text(path, json.dumps(obj, indent=2, sort_keys=True, default=str))


def finite_cmdp(task_id: str):
    """The exact FiniteCMDP of a tabular task (``env.unwrapped.cmdp``), or a clear error."""
    env = registry.make(task_id)
    cmdp = getattr(env.unwrapped, "cmdp", None)
    if cmdp is None:
        raise AgentConfigError(f"task {task_id} is not a finite CMDP (its env has no 'cmdp'); this agent is tabular")
    return env, cmdp
