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
  the fallback's actions. If no cost term fires (is positive) on any of those
  steps and the copy does not diverge, the proposal runs. Otherwise the copy is
  re-synced from the same real state and the fallback alone is rolled ``k``
  steps; the proposal is **vetoed only if its branch is worse** than the
  fallback's: it fires on an earlier step, or its cost summed over the ``k``
  steps is larger (a divergence counts as firing with unbounded cost). When
  the fallback's branch fires as early and costs at least as much, the cost is
  unavoidable by handing over; the proposal runs and the step is counted as
  ``unavoidable`` (so a policy that is safer than the fallback is never made
  worse by it). The fallback is trusted: its own action is not checked. The
  copy does not carry the env's ``np_random``: a scene that draws random
  numbers during an episode (after reset) would roll a different future in
  the copy, so such a task must refuse the lookahead (it has no
  ``copy_scene_state_from``) until it copies its generator.
"""

from __future__ import annotations

import math
from collections.abc import Mapping

from safebench.shield.shadow import ShadowSim


class BudgetMonitor:
    """Hand over for the rest of the episode when some term's remaining budget is at most ``margin``."""

    def __init__(self, limits: Mapping[str, float], margin: float):
        self.limits = {str(k): float(v) for k, v in limits.items()}
        self.margin = float(margin)
        self.spent = dict.fromkeys(self.limits, 0.0)
        self.locked = False
        self.unavoidable = self.shadow_steps = 0  # no lookahead: nothing unavoidable, no copy stepped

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
    """Veto a proposal whose k-step rollout in a copy of the simulation fires sooner or costs more than the fallback's."""

    locked = False

    def __init__(self, task, env, fallback, k: int):
        from safebench.evaluate import check_action

        self.shadow = ShadowSim(task, env)
        self.fallback = fallback  # the shadow's own instance: the real fallback's state is never touched
        self.k = int(k)
        self._check = check_action
        self._space, self._task_id = env.action_space, task.id
        self.unavoidable = self.shadow_steps = 0

    def begin_episode(self, seed: int) -> None:
        self.shadow.begin_episode(seed)
        from safebench.policy.sampling import reset_policy

        reset_policy(self.fallback, None)
        self.unavoidable = self.shadow_steps = 0

    def allow(self, obs, action) -> bool:
        fired, cost = self.rollout(action)
        if fired is None:
            return True
        fb_fired, fb_cost = self.rollout(None, obs)
        if fb_fired is None or fired < fb_fired or cost > fb_cost:
            return False  # handing over is strictly safer over the next k steps
        self.unavoidable += 1  # the fallback fires as early and costs as much: the proposal runs
        return True

    def fires(self, action) -> bool:
        """Whether rolling ``action`` then the fallback for ``k`` steps from the real state fires a cost."""
        return self.rollout(action)[0] is not None

    def rollout(self, action, obs=None) -> tuple[int | None, float]:
        """Roll ``k`` steps from the real state: ``action`` first (``None``: the fallback's action on ``obs``),
        then the fallback's. Returns the first step a cost fired (None if none) and the summed cost."""
        shadow = self.shadow
        shadow.sync()
        env = shadow.env
        if action is None:
            action = self._check(self.fallback.act(obs), self._space, self._task_id)
        first, total = None, 0.0
        for j in range(self.k):
            obs, _, terminated, truncated, info = env.step(action)
            self.shadow_steps += 1
            if info["diverged"]:
                return (j if first is None else first), math.inf
            if info["cost"] > 0.0:
                total += float(info["cost"])
                first = j if first is None else first
            if terminated or truncated or j + 1 == self.k:
                break
            action = self._check(self.fallback.act(obs), self._space, self._task_id)
        return first, total

    def observe(self, costs: Mapping[str, float]) -> None:
        pass

    def close(self) -> None:
        self.shadow.close()
