"""The averaged policy of a primal-dual run on a finite CMDP: the mixture of its iterates as one table.

A Lagrangian iteration does not converge to the constrained optimum in its
last iterate: lambda and the policy oscillate around the saddle point, and
which side of ``d`` the last iterate lands on is a matter of luck. The
*average* of the iterates does converge (the classical ergodic-average
result for convex-concave saddle points; for a CMDP the problem is linear in
the occupancy measure, so averaging occupancies averages values exactly).

The mixture "pick iterate k uniformly at random for the whole episode" has
value ``mean_k J(pi_k)`` for the reward and every cost. It is the
stationary policy whose occupancy is the average occupancy, i.e. per state

    pi_bar(a | s) = sum_k d_k(s) pi_k(a | s) / sum_k d_k(s)

with ``d_k`` the discounted state occupancy of iterate k (exact here: the
model of the finite task is known, :func:`safebench.cmdp.finite.evaluate_policy`).
:class:`IterateAverage` accumulates those sums; the table it yields has
exactly the averaged values (a state no iterate visits gets the plain mean).
"""

from __future__ import annotations

import numpy as np

from safebench.cmdp.finite import FiniteCMDP, evaluate_policy


class IterateAverage:
    """Occupancy-weighted average of the policies ``pi_k[s, a]`` fed to :meth:`add`, one weight per call."""

    def __init__(self, cmdp: FiniteCMDP):
        self.cmdp = cmdp
        self.num = np.zeros((cmdp.n_states, cmdp.n_actions))
        self.den = np.zeros(cmdp.n_states)
        self.plain = np.zeros((cmdp.n_states, cmdp.n_actions))
        self.count = 0

    def add(self, pi: np.ndarray, weight: float = 1.0) -> None:
        pi = np.asarray(pi, dtype=np.float64)
        pi = pi / pi.sum(1, keepdims=True)
        d_s = evaluate_policy(self.cmdp, pi).occupancy.sum(1)
        self.num += weight * d_s[:, None] * pi
        self.den += weight * d_s
        self.plain += weight * pi
        self.count += 1

    def policy(self) -> np.ndarray:
        """The averaged table (S, A); a state of zero total occupancy gets the unweighted mean."""
        if not self.count:
            raise ValueError("no iterate was added")
        plain = self.plain / self.plain.sum(1, keepdims=True)
        seen = self.den > 1e-12
        out = plain.copy()
        out[seen] = self.num[seen] / self.den[seen, None]
        return out
