"""The occupancy-measure linear program of a finite CMDP (docs/theory.md, section 2).

    max_d   sum_{s,a} d(s,a) r(s,a)
    s.t.    sum_a d(s,a) = (1 - gamma) mu(s) + gamma sum_{s',a'} d(s',a') P(s | s',a')   for all s
            sum_{s,a} d(s,a) c(s,a) <= (1 - gamma) d_max
            d >= 0

solved with scipy's HiGHS. ``J_r = <d, r> / (1 - gamma)``. The multiplier of
the cost constraint is reported in the Lagrangian of docs/theory.md (section 3)
``L(pi, lambda) = J_r - lambda (J_c - d_max)``, so ``lambda* = dJ_r*/d d_max``
(HiGHS's marginal of the inequality row, with the sign and the (1 - gamma)
scaling undone).
"""

from __future__ import annotations

import dataclasses

import numpy as np
from scipy.optimize import linprog

from safebench.cmdp.finite import FiniteCMDP, InfeasibleLimitError


@dataclasses.dataclass(frozen=True)
class LPSolution:
    """The optimum of the CMDP LP."""

    J_r: float
    """Optimal discounted return."""
    J_c: float
    """Discounted cost of the optimal policy (<= the limit)."""
    policy: np.ndarray
    """Optimal stationary policy, shape (S, A); uniform in states never visited."""
    lam: float
    """Lagrange multiplier lambda* >= 0 of the cost constraint (0 when it does not bind)."""
    occupancy: np.ndarray
    """Optimal normalised occupancy measure d(s, a), shape (S, A)."""


def _balance(cmdp: FiniteCMDP) -> tuple[np.ndarray, np.ndarray]:
    S, A = cmdp.n_states, cmdp.n_actions
    # Row s: sum_a d(s,a) - gamma * sum_{s',a'} P(s | s',a') d(s',a').
    A_eq = np.repeat(np.eye(S), A, axis=1) - cmdp.gamma * cmdp.P.reshape(S * A, S).T
    b_eq = (1.0 - cmdp.gamma) * cmdp.mu
    return A_eq, b_eq


def min_cost(cmdp: FiniteCMDP) -> float:
    """The smallest achievable discounted cost J_c over all policies."""
    A_eq, b_eq = _balance(cmdp)
    res = linprog(cmdp.c.ravel(), A_eq=A_eq, b_eq=b_eq, bounds=(0, None), method="highs")
    if res.status != 0:
        raise RuntimeError(f"HiGHS could not minimise the cost: {res.message}")
    return float(res.fun) / (1.0 - cmdp.gamma)


def solve_lp(cmdp: FiniteCMDP, limit: float) -> LPSolution:
    """Solve ``max J_r s.t. J_c <= limit`` exactly; an infeasible limit raises
    :class:`InfeasibleLimitError` naming the smallest achievable J_c."""
    if not np.isfinite(limit):
        raise ValueError(f"cost limit must be finite, got {limit}")
    S, A = cmdp.n_states, cmdp.n_actions
    A_eq, b_eq = _balance(cmdp)
    scale = 1.0 - cmdp.gamma
    res = linprog(
        -cmdp.r.ravel(),
        A_ub=cmdp.c.reshape(1, -1),
        b_ub=[scale * limit],
        A_eq=A_eq,
        b_eq=b_eq,
        bounds=(0, None),
        method="highs",
    )
    if res.status == 2:  # infeasible
        raise InfeasibleLimitError(limit, min_cost(cmdp))
    if res.status != 0:
        raise RuntimeError(f"HiGHS failed on the CMDP LP: {res.message}")
    d = np.clip(res.x.reshape(S, A), 0.0, None)
    d_s = d.sum(axis=1, keepdims=True)
    policy = np.where(d_s > 1e-12, d / np.where(d_s > 0, d_s, 1.0), 1.0 / A)
    # d(-obj)/d b_ub = -marginal; J_r = -obj / scale and b_ub = scale * limit, so the scales cancel.
    lam = max(0.0, -float(res.ineqlin.marginals[0]))
    return LPSolution(
        J_r=float(-res.fun) / scale,
        J_c=float(cmdp.c.ravel() @ res.x) / scale,
        policy=policy,
        lam=lam,
        occupancy=d,
    )
