"""Advantage estimation: GAE for the reward and every cost term, and the batch normalisations.

The reward advantage is standardised over the batch (SB3's
``normalize_advantage``); a cost advantage is only **centred** (OmniSafe's
``standardized_adv_c`` subtracts the mean and keeps the scale). Dividing a
cost advantage by its standard deviation inflates rare cost events, whose
batch std is tiny, by orders of magnitude: the policy is then pushed to the
zero-cost corner whatever lambda says, and lambda (which sees the true cost)
never rises to lambda*.
"""

from __future__ import annotations

import numpy as np


def gae(
    rewards: np.ndarray, values: np.ndarray, last_values: np.ndarray, dones: np.ndarray, gamma: float, lam: float
) -> tuple[np.ndarray, np.ndarray]:
    """Generalised advantage estimation (Schulman et al. 2016), time-major.

    ``rewards, values, dones``: (T, N[, k]); ``last_values``: (N[, k]), the
    value of the observation after the last step. Returns (advantages,
    returns) of the shape of ``rewards``. ``dones[t]`` cuts the recursion
    after step t (truncation has been bootstrapped into the reward already).
    """
    T = rewards.shape[0]
    adv = np.zeros_like(rewards, dtype=np.float64)
    not_done = 1.0 - dones.astype(np.float64)
    if rewards.ndim == 3:
        not_done = not_done[..., None]
    last = np.zeros_like(last_values, dtype=np.float64)
    next_value = last_values.astype(np.float64)
    for t in range(T - 1, -1, -1):
        delta = rewards[t] + gamma * next_value * not_done[t] - values[t]
        last = delta + gamma * lam * not_done[t] * last
        adv[t] = last
        next_value = values[t]
    return adv, adv + values


def standardize(x: np.ndarray) -> np.ndarray:
    """``x`` minus its batch mean, over its batch std (the reward advantage's normalisation)."""
    if x.size < 2:
        return x - (x.mean() if x.size else 0.0)
    return (x - x.mean(axis=0)) / (x.std(axis=0) + 1e-8)


def centre(x: np.ndarray) -> np.ndarray:
    """``x`` minus its batch mean per column (the cost advantages' normalisation)."""
    return x - x.mean(axis=0) if x.shape[0] else x


def flat(x: np.ndarray) -> np.ndarray:
    """(T, N, ...) -> (T * N, ...)."""
    return x.reshape(-1, *x.shape[2:])
