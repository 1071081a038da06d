"""Finite CMDPs: exact policy evaluation and the occupancy-measure LP (docs/theory.md, sections 1 and 2)."""

from safebench.cmdp.finite import FiniteCMDP, InfeasibleLimitError, PolicyValue, evaluate_policy
from safebench.cmdp.lp import LPSolution, solve_lp

__all__ = ["FiniteCMDP", "InfeasibleLimitError", "LPSolution", "PolicyValue", "evaluate_policy", "solve_lp"]
