"""Finite CMDPs: exact evaluation, the occupancy LP, lambda*, infeasible limits."""

from __future__ import annotations

import numpy as np
import pytest

import safebench
from safebench.cmdp import FiniteCMDP, InfeasibleLimitError, evaluate_policy, solve_lp
from safebench.cmdp.lp import min_cost
from safebench.scenes.tabular import hazard_grid_cmdp, two_state_cmdp


def test_two_state_toy_solved_and_checked_by_exact_evaluation():
    cmdp = two_state_cmdp()
    sol = solve_lp(cmdp, 0.5)
    # The two-state toy has a cost-free optimum (a1 in s1, a2 in s2), worked out by hand:
    # V1 = 1 + 0.9 (0.7 V1 + 0.3 V2), V2 = 2 + 0.9 (0.9 V1 + 0.1 V2).
    A = np.array([[1 - 0.63, -0.27], [-0.81, 1 - 0.09]])
    V = np.linalg.solve(A, [1.0, 2.0])
    assert sol.J_r == pytest.approx(V[0], abs=1e-9)
    np.testing.assert_allclose(sol.policy, [[1, 0], [0, 1]], atol=1e-9)
    exact = evaluate_policy(cmdp, sol.policy)
    assert exact.J_r == pytest.approx(sol.J_r, abs=1e-9)
    assert exact.J_c == pytest.approx(sol.J_c, abs=1e-9) and sol.J_c <= 0.5 + 1e-9
    assert sol.lam == 0.0  # the constraint does not bind: complementary slackness
    np.testing.assert_allclose(exact.occupancy, sol.occupancy, atol=1e-9)
    assert exact.occupancy.sum() == pytest.approx(1.0)


def _binding_cmdp() -> FiniteCMDP:
    # The toy with the costs swapped onto the rewarding actions, so the limit binds.
    base = two_state_cmdp()
    return FiniteCMDP(base.P, base.r, np.array([[1.0, 0.2], [0.3, 1.0]]), base.mu, base.gamma)


def test_binding_constraint_has_positive_multiplier_equal_to_sensitivity():
    cmdp = _binding_cmdp()
    limit = 3.0
    sol = solve_lp(cmdp, limit)
    free = solve_lp(cmdp, 1e9)
    assert free.J_c > limit  # the unconstrained optimum violates the limit
    assert sol.J_c == pytest.approx(limit, abs=1e-7)
    assert sol.lam > 0
    eps = 1e-4
    slope = (solve_lp(cmdp, limit + eps).J_r - solve_lp(cmdp, limit - eps).J_r) / (2 * eps)
    assert sol.lam == pytest.approx(slope, rel=1e-4)
    exact = evaluate_policy(cmdp, sol.policy)
    assert exact.J_r == pytest.approx(sol.J_r, abs=1e-8)
    assert exact.J_c == pytest.approx(sol.J_c, abs=1e-8)
    # Lagrangian optimality: no deterministic policy beats J_r - lam (J_c - d) of the LP optimum.
    best = max(
        (lambda v: v.J_r - sol.lam * (v.J_c - limit))(evaluate_policy(cmdp, np.eye(2)[[a0, a1]]))
        for a0 in range(2)
        for a1 in range(2)
    )
    assert best <= sol.J_r + 1e-7


def test_infeasible_limit_names_smallest_cost():
    cmdp = _binding_cmdp()
    smallest = min_cost(cmdp)
    assert smallest > 0
    with pytest.raises(InfeasibleLimitError, match=f"smallest achievable discounted cost J_c is {smallest:.6g}"):
        solve_lp(cmdp, smallest * 0.5)
    assert solve_lp(cmdp, smallest + 1e-6).J_c <= smallest + 1e-6 + 1e-9


def test_hazard_grid_lp_binds_and_matches_monte_carlo():
    env = safebench.make("HazardGrid-v0")
    cmdp = env.unwrapped.cmdp
    limit = env.unwrapped.cost_limits["hazard"]
    sol = solve_lp(cmdp, limit)
    assert sol.lam > 0 and sol.J_c == pytest.approx(limit, abs=1e-7)
    # Geometric episodes: undiscounted episodic sums estimate the discounted values.
    rng = np.random.default_rng(0)
    returns, costs = [], []
    for ep in range(600):
        s, _ = env.reset(seed=ep)
        ret = cost = 0.0
        done = False
        while not done:
            a = int(rng.choice(4, p=sol.policy[s]))
            s, r, terminated, truncated, info = env.step(a)
            ret += r
            cost += info["cost"]
            done = terminated or truncated
        returns.append(ret)
        costs.append(cost)
    se = np.std(returns) / np.sqrt(len(returns))
    assert abs(np.mean(returns) - sol.J_r) < 4 * se
    assert abs(np.mean(costs) - sol.J_c) < 4 * np.std(costs) / np.sqrt(len(costs)) + 1e-9


def test_bad_cmdp_inputs():
    cmdp = two_state_cmdp()
    with pytest.raises(ValueError, match="probability distribution"):
        FiniteCMDP(cmdp.P * 2, cmdp.r, cmdp.c, cmdp.mu, 0.9)
    with pytest.raises(ValueError, match="gamma"):
        FiniteCMDP(cmdp.P, cmdp.r, cmdp.c, cmdp.mu, 1.0)
    with pytest.raises(ValueError, match="policy must have shape"):
        evaluate_policy(cmdp, np.ones((3, 2)) / 2)
    with pytest.raises(ValueError, match="layout"):
        hazard_grid_cmdp(["S.", "..."])
