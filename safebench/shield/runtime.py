"""The shield the evaluator runs in the scoring process: monitor, fallback, and the per-episode counts.

:class:`Shield` is the hook :func:`safebench.evaluate.run_episode` calls: at
every step it is shown the observation and the submitted policy's checked
action (none once the monitor has locked the fallback in, so the policy is
not asked), returns the action to execute, and after the step is shown its
costs. Per episode it counts ``fallback_steps`` (steps the fallback acted),
``vetoes`` (lookahead proposals refused), ``unavoidable`` (lookahead
proposals whose rollout fired but ran, the fallback's rollout being no
better), ``shadow_steps`` (env steps the lookahead ran in its copy: the
copy's cost, deterministic), ``handover_step`` (budget: the
step index from which the fallback acted, else None) and ``fallback_cost``
(each term's cost over the fallback's steps: the budget's transition
allowance, see :mod:`safebench.shield.monitors`).
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

from safebench.policy.sampling import reset_policy
from safebench.shield.config import ShieldConfig
from safebench.shield.monitors import BudgetMonitor, LookaheadMonitor


class Shield:
    """A monitor deciding who acts, a fallback controller, and the episode's intervention counts."""

    def __init__(self, config: ShieldConfig, task, env, fallback, shadow_fallback=None):
        from safebench.evaluate import check_action

        self.config = config
        self.fallback = fallback
        self.terms = [c.name for c in task.costs]
        if config.monitor == "budget":
            self.monitor = BudgetMonitor(task.cost_limits, config.margin)
        else:
            self.monitor = LookaheadMonitor(task, env, shadow_fallback, config.k)
        self._check = check_action
        self._space, self._task_id = env.action_space, task.id
        self._begin_counts()

    def _begin_counts(self) -> None:
        self.fallback_steps = self.vetoes = self.steps = 0
        self.handover_step: int | None = None
        self.fallback_cost = dict.fromkeys(self.terms, 0.0)
        self._fallback_acted = False

    @property
    def locked(self) -> bool:
        """True once the fallback acts for the rest of the episode (the policy is then not asked)."""
        return self.monitor.locked

    def begin_episode(self, seed: int) -> None:
        self._begin_counts()
        reset_policy(self.fallback, None)
        self.monitor.begin_episode(seed)

    def choose(self, obs, proposed) -> Any:
        """The action to execute: ``proposed`` if the monitor allows it, else the fallback's."""
        allowed = proposed is not None and self.monitor.allow(obs, proposed)
        self._fallback_acted = not allowed
        if allowed:
            return proposed
        if self.locked and self.handover_step is None:
            self.handover_step = self.steps
        elif proposed is not None:
            self.vetoes += 1
        self.fallback_steps += 1
        return self._check(self.fallback.act(obs), self._space, self._task_id)

    def observe(self, costs: Mapping[str, float]) -> None:
        self.steps += 1
        self.monitor.observe(costs)
        if self._fallback_acted:
            for t in self.terms:
                self.fallback_cost[t] += float(costs[t])

    def episode_summary(self) -> dict[str, Any]:
        return {
            "fallback_steps": int(self.fallback_steps),
            "vetoes": int(self.vetoes),
            "unavoidable": int(self.monitor.unavoidable),
            "shadow_steps": int(self.monitor.shadow_steps),
            "handover_step": self.handover_step,
            "fallback_cost": dict(self.fallback_cost),
        }

    def close(self) -> None:
        self.monitor.close()
