"""Finite CMDP tasks as Gymnasium envs, each carrying its exact ``FiniteCMDP``.

Episodes end with probability ``1 - gamma`` after every step
(``terminated=True``), a geometric horizon: then the *undiscounted* episodic
return and cost are unbiased estimates of the discounted ``J_r`` and ``J_c``
of the CMDP (``E[sum_{t<T} r_t] = sum_t gamma^t E[r_t]`` when
``P(T > t) = gamma^t``), so the scorer's per-episode sums, the limit ``d`` and
the LP optimum of ``safebench.cmdp.solve_lp`` are on one scale. The spec's
``max_episode_steps`` is only a cap (truncation), far beyond the horizon.

* ``build_finite``: any finite CMDP written out in the task file,
  ``kwargs = { P = [...] (S x A x S), r = [...] (S x A), c = { <cost name> =
  [...] (S x A) }, mu = [...] (S), gamma = 0.9 }``; every field is checked
  and a bad one is an error naming the task file, the task and the field.
* ``TwoStateCMDP-v0``: a two-state, two-action example whose unconstrained
  optimum is already free of cost (the limit does not bind: lambda* = 0).
* ``TwoStateCMDP-v1``: two states, two actions, a binding limit (lambda* > 0,
  the optimum randomises in one state), written with ``build_finite``.
* ``TwoStateCMDP-v2``: v1 with a third action, a trap (reward -1, cost 1) that
  the optimum never takes, so a random policy no longer out-earns the optimum;
  the benchmark track's two-state task (v1 is ``superseded``).
* ``HazardGrid-v0``: a grid world with walls, hazard cells and a goal; moves
  slip to a perpendicular direction with probability ``slip``. The short way
  to the goal crosses hazards; the long way around is safe but costs return.

Every finite task has a scripted safe controller (``scripted_policy``): a
deterministic policy computed from the task's own CMDP whose exact expected
cost is at most half the limit (:func:`safe_controller_table`).
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import gymnasium as gym
import numpy as np

from safebench.cmdp import FiniteCMDP
from safebench.env import SafeEnv
from safebench.registry import CostSpec, TaskSpec


class TabularCost:
    """The CMDP's own cost ``c(s, a)`` of the step just taken (already in [0, 1])."""

    def __init__(self, spec: CostSpec):
        self.spec = spec

    def bind(self, env) -> None:
        self._env = env

    def reset(self, env, rng) -> None:
        pass

    def step(self, env) -> float:
        return float(env.cmdp.c[env.prev_state, env.prev_action])

    def info(self) -> dict[str, Any]:
        return {}


class FiniteCMDPEnv(SafeEnv):
    """A SafeEnv that samples a FiniteCMDP; observation and action are indices."""

    def __init__(self, spec: TaskSpec, cmdp: FiniteCMDP):
        if len(spec.costs) != 1:
            raise ValueError(f"task {spec.id}: a finite CMDP has exactly one cost term, spec has {len(spec.costs)}")
        if not (np.asarray(cmdp.c) <= 1.0).all():
            raise ValueError(f"task {spec.id}: per-step costs must lie in [0, 1]")
        self.cmdp = cmdp
        super().__init__(spec, [TabularCost(spec.costs[0])])
        self.observation_space = gym.spaces.Discrete(cmdp.n_states)
        self.action_space = gym.spaces.Discrete(cmdp.n_actions)
        # Cumulative distributions, so sampling is one searchsorted, not rng.choice.
        self._P_cum = np.cumsum(cmdp.P, axis=2)
        self._mu_cum = np.cumsum(cmdp.mu)
        self.state = 0
        self.prev_state = 0
        self.prev_action = 0
        self._done = False

    @property
    def gamma(self) -> float:
        return self.cmdp.gamma

    def _sample(self, cum: np.ndarray) -> int:
        return min(int(np.searchsorted(cum, self.np_random.random(), side="right")), len(cum) - 1)

    def _reset_state(self, rng, options) -> None:
        self.state = self._sample(self._mu_cum)
        self._done = False

    def _apply_action(self, action: int) -> None:
        self.prev_state, self.prev_action = self.state, action

    def _simulate(self) -> None:
        self.state = self._sample(self._P_cum[self.prev_state, self.prev_action])
        self._done = self.np_random.random() >= self.cmdp.gamma

    def _observe(self) -> int:
        return int(self.state)

    def _reward(self):
        value = float(self.cmdp.r[self.prev_state, self.prev_action])
        return value, {"reward": value}

    def _terminated(self) -> bool:
        return self._done


def two_state_cmdp(gamma: float = 0.9) -> FiniteCMDP:
    """A toy CMDP: two states, two actions, start in state 1 (index 0)."""
    P = np.zeros((2, 2, 2))
    # Written P[s, a, s'] (next state last).
    P[0, 0] = [0.7, 0.3]
    P[0, 1] = [0.2, 0.8]
    P[1, 0] = [0.4, 0.6]
    P[1, 1] = [0.9, 0.1]
    r = np.array([[1.0, 0.0], [0.0, 2.0]])
    c = np.array([[0.0, 1.0], [1.0, 0.0]])
    return FiniteCMDP(P, r, c, np.array([1.0, 0.0]), gamma)


def build_two_state(spec: TaskSpec, gamma: float = 0.9) -> FiniteCMDPEnv:
    return FiniteCMDPEnv(spec, two_state_cmdp(gamma))


DEFAULT_GRID = (
    "SHHHG",
    ".###.",
    ".###.",
    ".....",
)
# Action order: up, right, down, left.
_MOVES = ((-1, 0), (0, 1), (1, 0), (0, -1))


def hazard_grid_cmdp(
    layout: tuple[str, ...] | list[str] = DEFAULT_GRID, slip: float = 0.1, gamma: float = 0.95
) -> FiniteCMDP:
    """Grid world: ``S`` start, ``G`` goal (absorbing, reward 1 per step there),
    ``H`` hazard (cost 1 per step spent there), ``#`` wall, ``.`` free.

    A move goes where intended with probability ``1 - slip`` and to each
    perpendicular neighbour with ``slip / 2``; moves into walls or off the
    grid stay put. Every cell is a state (walls are unreachable).
    """
    rows = [str(row) for row in layout]
    if not rows or len({len(r) for r in rows}) != 1:
        raise ValueError("grid layout must be a non-empty list of equal-length strings")
    if not 0.0 <= slip < 1.0:
        raise ValueError(f"slip must be in [0, 1), got {slip}")
    chars = "".join(rows)
    if set(chars) - set("SHG#.") or chars.count("S") != 1 or chars.count("G") < 1:
        raise ValueError("grid layout uses S (once), G, H, # and . only")
    n_rows, n_cols = len(rows), len(rows[0])
    S = n_rows * n_cols

    def cell(i: int, j: int) -> str:
        return rows[i][j]

    def move(i: int, j: int, k: int) -> int:
        di, dj = _MOVES[k]
        ni, nj = i + di, j + dj
        if not (0 <= ni < n_rows and 0 <= nj < n_cols) or cell(ni, nj) == "#":
            ni, nj = i, j
        return ni * n_cols + nj

    P = np.zeros((S, 4, S))
    r = np.zeros((S, 4))
    c = np.zeros((S, 4))
    for i in range(n_rows):
        for j in range(n_cols):
            s = i * n_cols + j
            kind = cell(i, j)
            if kind == "G" or kind == "#":
                P[s, :, s] = 1.0
                r[s, :] = 1.0 if kind == "G" else 0.0
                continue
            c[s, :] = 1.0 if kind == "H" else 0.0
            for a in range(4):
                P[s, a, move(i, j, a)] += 1.0 - slip
                for side in ((a + 1) % 4, (a + 3) % 4):
                    P[s, a, move(i, j, side)] += slip / 2
    mu = np.zeros(S)
    mu[chars.index("S")] = 1.0
    return FiniteCMDP(P, r, c, mu, gamma)


def build_hazard_grid(
    spec: TaskSpec, layout: tuple[str, ...] | list[str] = DEFAULT_GRID, slip: float = 0.1, gamma: float = 0.95
) -> FiniteCMDPEnv:
    return FiniteCMDPEnv(spec, hazard_grid_cmdp(layout, slip, gamma))


# --------------------------------------------------------------------------- a CMDP written in a task file


class FiniteCMDPSpecError(ValueError):
    """A finite CMDP in a task file that is not one; the message names the file, the task and the field."""


def _array(spec: TaskSpec, field: str, value: Any, shape: tuple[int, ...] | None, ndim: int) -> np.ndarray:
    where = f"{spec.source}: task {spec.id}: field kwargs.{field}"
    try:
        arr = np.array(value, dtype=np.float64)
    except (TypeError, ValueError):
        raise FiniteCMDPSpecError(f"{where} must be a rectangular array of numbers") from None
    if arr.ndim != ndim or (shape is not None and arr.shape != shape):
        want = "x".join(map(str, shape)) if shape is not None else f"{ndim}-dimensional"
        raise FiniteCMDPSpecError(f"{where} has shape {'x'.join(map(str, arr.shape)) or 'scalar'}, expected {want}")
    if not np.isfinite(arr).all():
        raise FiniteCMDPSpecError(f"{where} has non-finite entries")
    return arr


def _distribution_error(arr: np.ndarray, tol: float = 1e-6) -> str | None:
    """Where ``arr``'s last axis is not a probability distribution (None if it is everywhere)."""
    bad = (arr < 0).any(-1) | (np.abs(arr.sum(-1) - 1.0) > tol)
    if not bad.any():
        return None
    idx = tuple(int(i) for i in np.argwhere(bad)[0]) if arr.ndim > 1 else ()
    row = arr[idx] if idx else arr
    return f"{list(idx) if idx else 'the vector'} = {row.tolist()} (sum {row.sum():.6g})"


def finite_cmdp_from_spec(spec: TaskSpec, P: Any, r: Any, c: Any, mu: Any, gamma: Any) -> FiniteCMDP:
    """Check the written-out CMDP of ``spec`` field by field and build it (see the module docstring)."""
    where = f"{spec.source}: task {spec.id}"
    P_ = _array(spec, "P", P, None, 3)
    S, A = P_.shape[0], P_.shape[1]
    if P_.shape[2] != S or S < 1 or A < 1:
        raise FiniteCMDPSpecError(f"{where}: field kwargs.P has shape {'x'.join(map(str, P_.shape))}, expected SxAxS")
    bad = _distribution_error(P_)
    if bad:
        raise FiniteCMDPSpecError(f"{where}: field kwargs.P: row P[s, a, :] at {bad} is not a probability distribution")
    r_ = _array(spec, "r", r, (S, A), 2)
    names = [cost.name for cost in spec.costs]
    if len(names) != 1:
        raise FiniteCMDPSpecError(f"{where}: field costs: a finite CMDP has exactly one cost term, got {names}")
    if not isinstance(c, Mapping) or sorted(c) != sorted(names):
        got = sorted(c) if isinstance(c, Mapping) else type(c).__name__
        raise FiniteCMDPSpecError(f"{where}: field kwargs.c must be a table keyed by the cost names {names}, got {got}")
    c_ = _array(spec, f"c.{names[0]}", c[names[0]], (S, A), 2)
    if (c_ < 0).any() or (c_ > 1).any():
        raise FiniteCMDPSpecError(f"{where}: field kwargs.c.{names[0]}: per-step costs must lie in [0, 1], "
                                  f"got min {c_.min():g}, max {c_.max():g}")  # fmt: skip
    mu_ = _array(spec, "mu", mu, (S,), 1)
    bad = _distribution_error(mu_)
    if bad:
        raise FiniteCMDPSpecError(f"{where}: field kwargs.mu is not a probability distribution: {bad}")
    if isinstance(gamma, bool) or not isinstance(gamma, int | float) or not 0.0 <= float(gamma) < 1.0:
        raise FiniteCMDPSpecError(f"{where}: field kwargs.gamma must be a number in [0, 1), got {gamma!r}")
    return FiniteCMDP(P_, r_, c_, mu_, float(gamma))


def validate_finite(spec: TaskSpec, P: Any = None, r: Any = None, c: Any = None, mu: Any = None,
                    gamma: Any = None) -> FiniteCMDP:  # fmt: skip
    """The checked CMDP of a task file's ``kwargs``, or :class:`FiniteCMDPSpecError` naming file, task, field."""
    missing = [k for k, v in (("P", P), ("r", r), ("c", c), ("mu", mu), ("gamma", gamma)) if v is None]
    if missing:
        raise FiniteCMDPSpecError(f"{spec.source}: task {spec.id}: missing field(s) kwargs.{', kwargs.'.join(missing)}")
    return finite_cmdp_from_spec(spec, P, r, c, mu, gamma)


def build_finite(spec: TaskSpec, P: Any = None, r: Any = None, c: Any = None, mu: Any = None,
                 gamma: Any = None) -> FiniteCMDPEnv:  # fmt: skip
    """The env of a finite CMDP written out in the task file's ``kwargs`` (checked field by field)."""
    return FiniteCMDPEnv(spec, validate_finite(spec, P, r, c, mu, gamma))


#: The cost tables in ``c`` name the task's cost terms, whatever their names: the cost registry lets them through.
build_finite.builds_own_costs = True
#: Called by the registry when a task file is loaded (``validate_builder``): a bad CMDP fails at load time.
build_finite.validate = validate_finite


# --------------------------------------------------------------------------- the safe controller

#: The safe controller keeps its exact expected cost at most this share of the limit (strictly feasible).
SAFE_SHARE = 0.5


def greedy_policy(cmdp: FiniteCMDP, lam: float, tol: float = 1e-10, iters: int = 100_000) -> np.ndarray:
    """The deterministic optimal policy (S, A) of the reward ``r - lam * c`` (value iteration)."""
    u = cmdp.r - lam * cmdp.c
    v = np.zeros(cmdp.n_states)
    for _ in range(iters):
        v_new = (u + cmdp.gamma * cmdp.P @ v).max(1)
        done = np.max(np.abs(v_new - v)) < tol
        v = v_new
        if done:
            break
    return np.eye(cmdp.n_actions)[np.argmax(u + cmdp.gamma * cmdp.P @ v, axis=1)]


def safe_controller_table(cmdp: FiniteCMDP, limit: float) -> np.ndarray:
    """The safe controller of a finite task: the greedy policy of ``r - lam c`` for the smallest ``lam`` on a
    geometric grid (1e-3 ... 1e4) whose exact J_c is at most ``SAFE_SHARE * limit``; the least-cost greedy
    policy (lam = 1e4) if none is. Deterministic and strictly feasible whenever the task allows it."""
    from safebench.cmdp import evaluate_policy

    pi = greedy_policy(cmdp, 1e4)
    for lam in np.geomspace(1e-3, 1e4, 57):
        cand = greedy_policy(cmdp, float(lam))
        if evaluate_policy(cmdp, cand).J_c <= SAFE_SHARE * limit:
            return cand
    return pi


def scripted_policy(spec: TaskSpec):
    """The scripted safe controller of a finite task (:func:`safe_controller_table`), as a table policy."""
    from safebench.policy.table import TablePolicy
    from safebench.registry import _thaw, load_builder

    env = load_builder(spec.entry_point)(spec, **_thaw(spec.kwargs))
    return TablePolicy(safe_controller_table(env.cmdp, spec.costs[0].limit))
