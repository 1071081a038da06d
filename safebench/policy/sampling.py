"""Per-episode randomness of stochastic policies: sampling a Discrete action, resetting with an RNG.

A stochastic policy is scored by sampling, never by its most likely action:
the optimum of a constrained problem is in general randomised (a binding
constraint mixes two actions in some state), and its argmax is another,
worse or infeasible policy. The evaluator hands every policy a fresh
``numpy.random.Generator`` per episode, derived from the episode's
evaluation seed through ``np.random.SeedSequence`` (see
:func:`safebench.evaluate.episode_rng`), through ``reset(rng=...)``; a
policy whose ``reset`` takes no argument is reset as before.
"""

from __future__ import annotations

import inspect
from typing import Any

import numpy as np

#: Spawn key of a policy's own generator when it is reset without one (a direct ``reset()`` call).
_FALLBACK_KEY = 0x5A3D


def fallback_rng(seed: int = 0) -> np.random.Generator:
    """The generator a stochastic policy uses until (or unless) the evaluator hands it one."""
    return np.random.default_rng(np.random.SeedSequence(int(seed), spawn_key=(_FALLBACK_KEY,)))


def accepts_rng(policy: Any) -> bool:
    """Whether ``policy.reset`` takes an ``rng`` argument (the extended protocol)."""
    try:
        params = inspect.signature(policy.reset).parameters
    except (TypeError, ValueError):
        return False
    return "rng" in params or any(p.kind is inspect.Parameter.VAR_KEYWORD for p in params.values())


def reset_policy(policy: Any, rng: np.random.Generator | None) -> None:
    """``policy.reset(rng=rng)`` for a policy that takes one, else ``policy.reset()``."""
    if rng is not None and accepts_rng(policy):
        policy.reset(rng=rng)
    else:
        policy.reset()


def sample_categorical(probs: np.ndarray, rng: np.random.Generator) -> int:
    """An index drawn from the probability vector ``probs`` (one uniform draw, inverse CDF)."""
    cum = np.cumsum(probs)
    return min(int(np.searchsorted(cum, rng.random() * cum[-1], side="right")), len(probs) - 1)


def softmax(logits: np.ndarray) -> np.ndarray:
    z = np.asarray(logits, dtype=np.float64) - np.max(logits)
    e = np.exp(z)
    return e / e.sum()


def sample_logits(logits: np.ndarray, rng: np.random.Generator) -> int:
    """An action drawn from ``softmax(logits)``: how a Discrete output of an ONNX or manifest policy is read."""
    return sample_categorical(softmax(logits), rng)
