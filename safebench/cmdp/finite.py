"""Finite constrained MDPs and exact policy evaluation.

Conventions follow docs/theory.md (section 1): ``P[s, a, s']`` transition
probabilities, ``r[s, a]`` rewards, ``c[s, a]`` constraint costs, ``mu[s]`` the
initial distribution and ``gamma`` in [0, 1). Values are discounted sums,
``J = E[sum_t gamma^t r_t]``, and the discounted occupancy measure is
``d(s, a) = (1 - gamma) sum_t gamma^t P(s_t = s, a_t = a)``, so that
``J_r = <d, r> / (1 - gamma)``.
"""

from __future__ import annotations

import dataclasses

import numpy as np


class InfeasibleLimitError(ValueError):
    """The cost limit is below the smallest achievable discounted cost."""

    def __init__(self, limit: float, min_cost: float):
        self.limit, self.min_cost = limit, min_cost
        super().__init__(
            f"cost limit {limit:g} is infeasible: the smallest achievable discounted cost J_c is {min_cost:.6g}"
        )


@dataclasses.dataclass(frozen=True, eq=False)
class FiniteCMDP:
    """A finite CMDP with one constraint cost."""

    P: np.ndarray
    """Transition probabilities, shape (S, A, S); ``P[s, a]`` sums to 1."""
    r: np.ndarray
    """Rewards, shape (S, A)."""
    c: np.ndarray
    """Constraint costs, shape (S, A), non-negative."""
    mu: np.ndarray
    """Initial state distribution, shape (S,)."""
    gamma: float
    """Discount factor in [0, 1)."""

    def __post_init__(self) -> None:
        P, r, c, mu = (np.array(x, dtype=np.float64) for x in (self.P, self.r, self.c, self.mu))
        if P.ndim != 3 or P.shape[0] != P.shape[2]:
            raise ValueError(f"P must have shape (S, A, S), got {P.shape}")
        S, A = P.shape[:2]
        for name, arr, shape in (("r", r, (S, A)), ("c", c, (S, A)), ("mu", mu, (S,))):
            if arr.shape != shape:
                raise ValueError(f"{name} must have shape {shape}, got {arr.shape}")
            if not np.isfinite(arr).all():
                raise ValueError(f"{name} has non-finite entries")
        if (P < 0).any() or not np.allclose(P.sum(axis=2), 1.0, atol=1e-9):
            raise ValueError("every P[s, a, :] must be a probability distribution")
        if (mu < 0).any() or not np.isclose(mu.sum(), 1.0, atol=1e-9):
            raise ValueError("mu must be a probability distribution")
        if (c < 0).any():
            raise ValueError("constraint costs c must be non-negative")
        if not 0.0 <= float(self.gamma) < 1.0:
            raise ValueError(f"gamma must be in [0, 1), got {self.gamma}")
        for name, arr in (("P", P), ("r", r), ("c", c), ("mu", mu)):
            arr.setflags(write=False)
            object.__setattr__(self, name, arr)
        object.__setattr__(self, "gamma", float(self.gamma))

    @property
    def n_states(self) -> int:
        return self.P.shape[0]

    @property
    def n_actions(self) -> int:
        return self.P.shape[1]


@dataclasses.dataclass(frozen=True)
class PolicyValue:
    """Exact values of a stationary policy."""

    J_r: float
    J_c: float
    V_r: np.ndarray
    """State values of the reward, shape (S,)."""
    V_c: np.ndarray
    """State values of the cost, shape (S,)."""
    occupancy: np.ndarray
    """Normalised discounted occupancy d(s, a), shape (S, A), sums to 1."""


def check_policy(cmdp: FiniteCMDP, pi: np.ndarray) -> np.ndarray:
    pi = np.asarray(pi, dtype=np.float64)
    if pi.shape != (cmdp.n_states, cmdp.n_actions):
        raise ValueError(f"policy must have shape {(cmdp.n_states, cmdp.n_actions)}, got {pi.shape}")
    if (pi < -1e-12).any() or not np.allclose(pi.sum(axis=1), 1.0, atol=1e-8):
        raise ValueError("every policy row pi[s, :] must be a probability distribution")
    return np.clip(pi, 0.0, None)


def evaluate_policy(cmdp: FiniteCMDP, pi: np.ndarray) -> PolicyValue:
    """Exact discounted values of the stochastic policy ``pi[s, a]`` (a linear solve)."""
    pi = check_policy(cmdp, pi)
    P_pi = np.einsum("sa,sat->st", pi, cmdp.P)
    r_pi = (pi * cmdp.r).sum(axis=1)
    c_pi = (pi * cmdp.c).sum(axis=1)
    M = np.eye(cmdp.n_states) - cmdp.gamma * P_pi
    V_r = np.linalg.solve(M, r_pi)
    V_c = np.linalg.solve(M, c_pi)
    # State occupancy solves d_s^T (I - gamma P_pi) = (1 - gamma) mu^T.
    d_s = np.linalg.solve(M.T, (1.0 - cmdp.gamma) * cmdp.mu)
    return PolicyValue(
        J_r=float(cmdp.mu @ V_r),
        J_c=float(cmdp.mu @ V_c),
        V_r=V_r,
        V_c=V_c,
        occupancy=d_s[:, None] * pi,
    )
