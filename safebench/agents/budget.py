"""The budget of one training run: env steps and wall clock, asked before either is spent."""

from __future__ import annotations

import time

from safebench.registry import Budget


class BudgetClock:
    """Env steps and wall clock of one training run; an agent asks before it spends either."""

    def __init__(self, budget: Budget):
        self.budget = budget
        self.steps = 0
        self.start = time.perf_counter()
        self.deadline = self.start + budget.wall_clock_s
        self.stopped_by = ""

    def out_of_time(self) -> bool:
        if time.perf_counter() >= self.deadline:
            self.stopped_by = self.stopped_by or "wall_clock"
            return True
        return False

    def done(self, n_envs: int) -> bool:
        """True when another batched step of ``n_envs`` envs would pass the steps or the clock."""
        if self.steps + n_envs > self.budget.steps:
            self.stopped_by = self.stopped_by or "steps"
            return True
        return self.out_of_time()

    @property
    def elapsed(self) -> float:
        return time.perf_counter() - self.start
