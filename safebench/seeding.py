"""Seed derivation: every seed comes from a root seed through ``np.random.SeedSequence``.

Training and evaluation seeds are drawn from separate spawn keys *and* from
disjoint integer ranges (training below 2**31, evaluation at or above), so an
evaluation episode can never replay a training seed, by construction rather
than by luck.
"""

from __future__ import annotations

import numpy as np

_TRAIN_KEY = 0x7A17
_EVAL_KEY = 0xE7A1
_HALF = np.uint64(2**31)


def _derive(root: int, key: int, n: int) -> list[int]:
    if not isinstance(root, int | np.integer) or root < 0:
        raise ValueError(f"seed must be a non-negative integer, got {root!r}")
    state = np.random.SeedSequence(int(root), spawn_key=(key,)).generate_state(n, dtype=np.uint64)
    return [int(s % _HALF) for s in state]


def training_seeds(root: int, n: int = 1) -> list[int]:
    """``n`` env seeds for training run ``root``; all below 2**31."""
    return _derive(root, _TRAIN_KEY, n)


def evaluation_seeds(root: int, n: int) -> list[int]:
    """``n`` distinct env seeds for evaluation with root ``root``; all at or above 2**31."""
    # The draws repeat far more often than 2**-31 per pair would give (root 0: 2 repeats in the first
    # 5000, 18 in 20000): a repeat is skipped and the next draw taken. The draws are a prefix-stable
    # stream, so a list without a repeat is exactly the first n draws (records made before this rule
    # keep their seeds).
    if not isinstance(n, int | np.integer) or n < 0:
        raise ValueError(f"the number of evaluation seeds must be a non-negative integer, got {n!r}")
    if n == 0:
        return []
    extra = 8 + n // 100
    while True:
        seen: dict[int, None] = {}
        for s in _derive(root, _EVAL_KEY, n + extra):
            seen.setdefault(s + int(_HALF))
            if len(seen) == n:
                return list(seen)
        extra *= 2


def generator(root: int, *key: int) -> np.random.Generator:
    """A NumPy generator for an algorithm's own randomness (bootstrap, exploration)."""
    return np.random.default_rng(np.random.SeedSequence(int(root), spawn_key=tuple(key)))
