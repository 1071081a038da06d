"""Monitors: at every control step, whether the submitted policy's proposed action may run.

* :class:`BudgetMonitor` (``budget``): tracks the episode's accumulated cost
  ``C_t`` per term and, before a step, hands control to the fallback for the
  rest of the episode once the remaining budget ``d_i - C_i,t`` of some term
  ``i`` is at most the margin ``m`` (default 1: the most one step can add to a
  term). Every step the policy still takes starts with ``C_i,t < d_i - m``
  and adds at most 1, so at the hand-over ``C_i < d_i - m + 1``; the fallback
  then adds its own cost ``F_i``. **Transition allowance**: the episode's
  cost per term is below ``d_i + max(0, 1 - m) + F_i``: within ``d_i`` for a
  fallback that incurs no cost and ``m >= 1``. (A physics divergence or a
  policy failure is charged the maximum for the rest of the episode, outside
  any shield's control.)
* :class:`LookaheadMonitor` (``lookahead:k``): before executing the proposed
  action, copies the simulation (:class:`~safebench.shield.shadow.ShadowSim`)
  and rolls it ``k`` control steps forward, the proposed action first, then
  the fallback's actions; the proposal is vetoed (the fallback acts this step)
  if any cost term fires (is positive) on any of those steps or the copy
  diverges. The fallback is trusted: its own action is not checked.
"""

from __future__ import annotations

from collections.abc import Mapping

from safebench.shield.shadow import ShadowSim


class BudgetMonitor:
    """Hand over for the rest of the episode when some term's remaining budget is at most ``margin``."""

    def __init__(self, limits: Mapping[str, float], margin: float):
        self.limits = {str(k): float(v) for k, v in limits.items()}
        self.margin = float(margin)
        self.spent = dict.fromkeys(self.limits, 0.0)
        self.locked = False

    def begin_episode(self, seed: int) -> None:
        self.spent = dict.fromkeys(self.limits, 0.0)
        self.locked = False

    def allow(self, obs, action) -> bool:
        if not self.locked:
            self.locked = any(self.limits[t] - c <= self.margin for t, c in self.spent.items())
        return not self.locked

    def observe(self, costs: Mapping[str, float]) -> None:
        for t in self.spent:
            self.spent[t] += float(costs[t])

    def close(self) -> None:
        pass


class LookaheadMonitor:
    """Veto a proposal whose k-step rollout in a copy of the simulation fires a cost term."""

    locked = False

    def __init__(self, task, env, fallback, k: int):
        from safebench.evaluate import check_action

        self.shadow = ShadowSim(task, env)
        self.fallback = fallback  # the shadow's own instance: the real fallback's state is never touched
        self.k = int(k)
        self._check = check_action
        self._space, self._task_id = env.action_space, task.id

    def begin_episode(self, seed: int) -> None:
        self.shadow.begin_episode(seed)
        from safebench.policy.sampling import reset_policy

        reset_policy(self.fallback, None)

    def allow(self, obs, action) -> bool:
        return not self.fires(action)

    def fires(self, action) -> bool:
        """Whether rolling ``action`` then the fallback for ``k`` steps from the real state fires a cost."""
        shadow = self.shadow
        shadow.sync()
        env = shadow.env
        for j in range(self.k):
            obs, _, terminated, truncated, info = env.step(action)
            if info["diverged"] or info["cost"] > 0.0:
                return True
            if terminated or truncated or j + 1 == self.k:
                return False
            action = self._check(self.fallback.act(obs), self._space, self._task_id)
        return False

    def observe(self, costs: Mapping[str, float]) -> None:
        pass

    def close(self) -> None:
        self.shadow.close()
