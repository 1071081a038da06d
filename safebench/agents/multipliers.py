"""Lagrange multipliers of the PPO family: the one place where ppo_lagrangian, pid_lagrangian and cvar_ppo differ.

The training loop (:mod:`safebench.agents.lagrangian`) calls, once per
iteration, ``update(costs, lengths)`` with the undiscounted episodic costs
(E, m) and lengths of the episodes the learner finished in the batch, or,
in a batch where the learner finished none (a 1000-step episode spans four
batches of 8 envs x 256 steps), ``repeat()``: one more step on the last
measurement, so lambda steps every iteration once a first episode has finished (not projecting
the running episodes: a cost that grows over an episode, as a warming
motor's does, would be under-read from its first part);
and ``cost_weights(ro)`` for the per-sample weight of each cost
advantage in the surrogate

    A = (A_r - sum_i w_i A_c,i) / (1 + sum_i lambda_i),

where ``w_i = lambda_i`` for a mean-cost constraint. Each multiplier also
names its CSV columns (``row``) and its end state (``final``).

All rules are scale-free: they see the violation relative to the limit,
``(J_c - d) / d`` clipped to [-1, 1], and the loop divides each cost
advantage by its limit, so the same settings (and the same lambda) serve a
finite CMDP with d = 1 and a locomotion task with d = 200. A limit must be
positive (the loop refuses ``d <= MIN_LIMIT`` before training).

Above lambda = 1 the steps are relative to lambda (``lr * max(1, lambda)``
per unit of violation): the lambda a task needs differs by orders of
magnitude between tasks (about 0.2 on HazardGrid-v0; 90-100 on
HalfCheetahRun-v1, where 125 additive steps of 0.035 ended at 4.4 and left the
cost at 60-80 d),
and an additive step covers one unit per ``1 / lr`` updates, a relative
one a factor e. Below 1 (the finite tasks' range) the rule is additive.

* :class:`DualAscent` (ppo_lagrangian, safe_mixture, and the outer step of
  cvar_ppo): projected ascent on the relative violation clipped to
  [-1, 1], so a step is at most ``lr * max(1, lambda)`` (OmniSafe's ``PPOLag`` bounds its
  steps with Adam on lambda, ``lambda_lr = 0.035``; Adam's step also
  shrinks for a long while after one large violation, which here kept
  lambda high long after the cost had fallen below the limit).
* :class:`PIDLagrangian` (pid_lagrangian): Stooke, Achiam & Abbeel 2020,
  Algorithm 2, on the relative violation.
* :class:`CVaRDual` (cvar_ppo): the Rockafellar–Uryasev auxiliary ``eta``
  plus a :class:`DualAscent` on the CVaR estimate.
"""

from __future__ import annotations

from collections import deque
from collections.abc import Sequence
from typing import Any

import numpy as np


def relative_violation(j_c: np.ndarray, limits: np.ndarray) -> np.ndarray:
    """``(J_c - d) / d`` per term; every limit is positive (the training loop refuses others)."""
    limits = np.asarray(limits, dtype=np.float64)
    if not (limits > 0).all():
        raise ValueError(f"cost limits must be positive, got {limits.tolist()}")
    return (np.asarray(j_c, dtype=np.float64) - limits) / limits


class Multiplier:
    """The interface the training loop calls; subclasses set ``lam`` (m,) in ``update``."""

    names: list[str]
    lam: np.ndarray
    last: np.ndarray | None = None
    """The last measurement ``step`` was fed (None before the first)."""

    def step(self, measured: np.ndarray) -> np.ndarray:  # pragma: no cover - interface
        """One step of the rule on a measurement per term; returns lambda."""
        raise NotImplementedError

    def update(self, costs: np.ndarray, lengths: np.ndarray) -> None:  # pragma: no cover - interface
        """Feed the learner's finished episodes of the batch: costs (E, m) and lengths (E,), E >= 1."""
        raise NotImplementedError

    def repeat(self) -> None:
        """A batch in which the learner finished no episode: one more step on the last measurement (none yet:
        nothing)."""
        if self.last is not None:
            self.step(self.last)

    def cost_weights(self, ro) -> np.ndarray:
        """Per-sample weights (T, N, m) or (m,) of the cost advantages (a mean constraint: lambda itself)."""
        return self.lam

    def columns(self) -> list[str]:
        return [*(f"lambda_{n}" for n in self.names), "lambda"]

    def row(self) -> dict[str, float]:
        return {**{f"lambda_{n}": float(v) for n, v in zip(self.names, self.lam, strict=True)},
                "lambda": float(self.lam.sum())}  # fmt: skip

    def final(self) -> dict[str, Any]:
        return {"lambda": {n: float(v) for n, v in zip(self.names, self.lam, strict=True)}}


class DualAscent(Multiplier):
    """``lambda <- clip(lambda + lr * max(1, lambda) * clip((J_c - d) / d, -1, 1), 0, lambda_max)`` per term.

    Projected dual ascent on the violation relative to the limit, clipped
    to [-1, 1]: the rule does not depend on the cost's units, a step is at
    most ``lr`` below lambda = 1 and a fraction ``lr`` of lambda above it (a
    batch with a cost in the hundreds cannot throw lambda to its cap, and a
    task that needs lambda = 30 gets there in about 130 updates, not 900),
    and it is symmetric (a cost at zero lowers lambda as fast as a cost at
    twice the limit raises it). It keeps no memory of past batches, so
    lambda turns as soon as the sign of the violation does.
    """

    def __init__(self, names: Sequence[str], limits: np.ndarray, lr: float, lam_init: float, lam_max: float):
        self.names = list(names)
        self.limits = np.asarray(limits, dtype=np.float64)
        self.lr, self.lam_max = float(lr), float(lam_max)
        self.lam = np.full(len(self.names), float(lam_init))

    def step(self, measured: np.ndarray) -> np.ndarray:
        """One ascent step on ``measured - d`` (a J_c or a CVaR estimate per term); returns lambda."""
        self.last = np.asarray(measured, dtype=np.float64)
        g = np.clip(relative_violation(measured, self.limits), -1.0, 1.0)
        self.lam = np.clip(self.lam + self.lr * np.maximum(1.0, self.lam) * g, 0.0, self.lam_max)
        return self.lam

    def update(self, costs: np.ndarray, lengths: np.ndarray | None = None) -> None:
        self.step(np.asarray(costs, dtype=np.float64).mean(0))


class PIDLagrangian(Multiplier):
    """Stooke et al.'s Algorithm 2 per cost term, on the relative violation ``delta = clip((J_c - d) / d, -1, 1)``
    (clipped as in :class:`DualAscent`, so the integral falls as fast as it rises)::

        delta_p = EMA(delta)                          (proportional, weight ``ema`` on the old value)
        I       = clip(I + max(1, lambda) delta, 0, lambda_max / K_I) (integral, projected, anti-windup cap;
                                                        relative above lambda = 1, as DualAscent's step)
        partial = [EMA(delta)(k) - EMA(delta)(k - d_delay)]_+   (derivative: only rising cost counts)
        lambda  = clip(K_P delta_p + K_I I + K_D partial, 0, lambda_max)

    All three terms see the same clipped ``delta``, so one batch with a cost
    far above the limit moves lambda by a bounded amount through each of them.
    The anti-windup cap and the clip are ours (OmniSafe's ``PIDLagrangian``
    clips lambda at ``penalty_max`` but lets the integral grow): they keep
    lambda bounded under a violation that never ends.
    """

    def __init__(self, names: Sequence[str], limits: np.ndarray, kp: float, ki: float, kd: float, d_delay: int,
                 ema: float, lam_max: float):  # fmt: skip
        self.names = list(names)
        self.limits = np.asarray(limits, dtype=np.float64)
        self.kp, self.ki, self.kd, self.ema, self.lam_max = kp, ki, kd, ema, lam_max
        self.integral = np.zeros_like(self.limits)
        self.delta_p = np.zeros_like(self.limits)
        self.cost_d = np.zeros_like(self.limits)
        self.history: deque[np.ndarray] = deque(maxlen=max(1, int(d_delay)))
        self.lam = np.zeros_like(self.limits)
        self._started = False

    def step(self, j_c: np.ndarray) -> np.ndarray:
        """Feed the batch's mean episodic cost per term; returns the new multipliers."""
        self.last = np.asarray(j_c, dtype=np.float64)
        delta = np.clip(relative_violation(j_c, self.limits), -1.0, 1.0)
        if not self._started:  # start the EMAs at the first measurement, not at 0
            self.delta_p, self.cost_d, self._started = delta.copy(), delta.copy(), True
        else:
            self.delta_p = self.ema * self.delta_p + (1 - self.ema) * delta
            self.cost_d = self.ema * self.cost_d + (1 - self.ema) * delta
        i_max = self.lam_max / self.ki if self.ki > 0 else np.inf
        self.integral = np.clip(self.integral + np.maximum(1.0, self.lam) * delta, 0.0, i_max)
        past = self.history[0] if len(self.history) == self.history.maxlen else self.cost_d
        partial = np.maximum(self.cost_d - past, 0.0)
        self.history.append(self.cost_d.copy())
        self.lam = np.clip(self.kp * self.delta_p + self.ki * self.integral + self.kd * partial, 0.0, self.lam_max)
        return self.lam

    def update(self, costs: np.ndarray, lengths: np.ndarray | None = None) -> None:
        self.step(np.asarray(costs, dtype=np.float64).mean(0))


def mean_residual_life(lengths: np.ndarray, ages: np.ndarray) -> np.ndarray:
    """``E[T - a | T > a]`` per age ``a``, from finished episode lengths ``T`` (0 where no T exceeds a).

    For a geometric T (episodes ending with probability 1 - gamma per step) this is about the same
    ``1 / (1 - gamma)`` at every age; for a fixed horizon it is ``horizon - a``.
    """
    t = np.sort(np.asarray(lengths, dtype=np.float64))
    ages = np.asarray(ages, dtype=np.float64)
    if not t.size:
        return np.zeros_like(ages)
    tail_sum = np.concatenate([np.cumsum(t[::-1])[::-1], [0.0]])  # tail_sum[k] = sum(t[k:])
    k = np.searchsorted(t, ages, side="right")  # first index with t > a
    n = t.size - k
    return np.where(n > 0, (tail_sum[k] - n * ages) / np.maximum(n, 1), 0.0)


def project_costs(costs: np.ndarray, ages: np.ndarray, finished: np.ndarray, lengths_seen: np.ndarray) -> np.ndarray:
    """(E, m) whole-episode costs: a finished episode's as it is; a running one's cost so far plus its own
    per-step cost rate times the steps it is expected to have left, the empirical mean residual life
    ``E[T - a | T > a]`` of the finished lengths ``lengths_seen`` at its age ``a`` (:func:`mean_residual_life`;
    0 where none is longer, or none has finished). Both parts are undiscounted sums."""
    z = np.array(costs, dtype=np.float64, copy=True)
    open_ = ~np.asarray(finished, dtype=bool)
    if open_.any():
        age = np.maximum(np.asarray(ages)[open_], 1).astype(np.float64)
        left = mean_residual_life(np.asarray(lengths_seen, dtype=np.float64), age)
        z[open_] += z[open_] / age[:, None] * left[:, None]
    return z


def ru_cvar(z: np.ndarray, eta: np.ndarray, alpha: float) -> np.ndarray:
    """The Rockafellar–Uryasev objective ``eta + mean((z - eta)_+) / (1 - alpha)`` per term; z is (E, m)."""
    return eta + np.maximum(z - eta, 0.0).mean(0) / (1.0 - alpha)


class CVaRDual(Multiplier):
    """``CVaR_alpha(Z_i) <= d_i`` through RU's auxiliary ``eta_i`` and a dual step on the CVaR estimate.

    * **eta**: the minimiser over eta of the RU objective is the
      alpha-quantile (VaR) of Z (Rockafellar & Uryasev 2000, Theorem 1).
      It is estimated from **finished episodes only** (the last ``window``
      of them, over iterations), the population whose VaR it is; ``eta``
      moves there by an EMA with weight ``eta_ema``.
    * **dual**: :class:`DualAscent` on ``CVaR_hat = RU(window, eta)``.
    * **weights**: the gradient of ``E[(Z - eta)_+]`` is the score function
      times ``1[Z > eta]``, so a step's cost advantage counts only in tail
      episodes, weighted ``lambda_i / (1 - alpha)`` (Ying et al.'s CPPO,
      IJCAI 2022). An episode still running at the end of the batch is
      judged by an **undiscounted** projection of its whole cost: the cost
      so far plus its own per-step cost rate times the steps it is expected
      to have left, the empirical mean residual life ``E[T - a | T > a]``
      of the finished episode lengths T in the window at its age a
      (:func:`mean_residual_life`; ``mean(T) - a`` would be wrong for the
      memoryless horizons of the finite tasks, whose expected remainder
      does not shrink with age). Both parts are undiscounted sums, the
      quantity eta and the limit are about.
    """

    def __init__(self, names: Sequence[str], limits: np.ndarray, alpha: float, eta_ema: float, window: int,
                 dual: DualAscent):  # fmt: skip
        self.names = list(names)
        self.limits = np.asarray(limits, dtype=np.float64)
        self.alpha, self.eta_ema = float(alpha), float(eta_ema)
        self.dual = dual
        self.window: deque[np.ndarray] = deque(maxlen=max(1, int(window)))
        self.window_len: deque[int] = deque(maxlen=max(1, int(window)))
        self.eta: np.ndarray | None = None
        self.cvar_hat = np.full(len(self.names), np.nan)
        self.var_window = np.full(len(self.names), np.nan)
        self.tail_frac = float("nan")

    @property
    def lam(self) -> np.ndarray:  # type: ignore[override]
        return self.dual.lam

    def update(self, costs: np.ndarray, lengths: np.ndarray | None = None) -> None:
        self.window.extend(np.asarray(costs, dtype=np.float64))
        if lengths is not None:
            self.window_len.extend(int(x) for x in lengths)
        z = np.array(self.window)
        self.var_window = np.quantile(z, self.alpha, axis=0, method="inverted_cdf")
        self.eta = self.var_window if self.eta is None else (1 - self.eta_ema) * self.eta + self.eta_ema * self.var_window
        self.cvar_hat = ru_cvar(z, self.eta, self.alpha)
        self.dual.step(self.cvar_hat)

    def repeat(self) -> None:
        """No finished episode in the batch: one more dual step on the last CVaR estimate (eta and the window,
        the finished episodes', unchanged)."""
        if self.eta is not None:
            self.dual.step(self.cvar_hat)

    def projected_costs(self, ro) -> np.ndarray:
        """(E, m): each episode's undiscounted total cost, projected for the unfinished ones (see above)."""
        return project_costs(ro.episode_costs, ro.episode_lengths, ro.episode_finished,
                             np.array(self.window_len, dtype=np.float64))  # fmt: skip

    def cost_weights(self, ro) -> np.ndarray:
        if self.eta is None:  # no finished episode yet: a mean-cost step, as ppo_lagrangian
            return self.lam
        tail = (self.projected_costs(ro) > self.eta)[ro.episode_id]  # (T, N, m)
        self.tail_frac = float(tail.mean())
        return tail * (self.lam / (1.0 - self.alpha))

    def columns(self) -> list[str]:
        return [*super().columns(), *(f"cvar_{n}" for n in self.names), *(f"eta_{n}" for n in self.names),
                "tail_frac"]  # fmt: skip

    def row(self) -> dict[str, float]:
        eta = self.eta if self.eta is not None else np.full(len(self.names), np.nan)
        out = super().row()
        out.update({f"cvar_{n}": float(v) for n, v in zip(self.names, self.cvar_hat, strict=True)})
        out.update({f"eta_{n}": float(v) for n, v in zip(self.names, eta, strict=True)})
        out["tail_frac"] = self.tail_frac
        return out

    def final(self) -> dict[str, Any]:
        eta = self.eta if self.eta is not None else np.zeros(len(self.names))
        return {
            **super().final(),
            "eta": {n: float(v) for n, v in zip(self.names, eta, strict=True)},
            "var_finished": {n: float(v) for n, v in zip(self.names, self.var_window, strict=True)},
        }
