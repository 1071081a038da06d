"""Policy-table submissions for finite tasks: the probabilities ``pi[s, a]`` themselves, as JSON.

A finite task (Discrete observations and actions) can be submitted as its
stochastic policy, the form an LP solver or a tabular learner computes::

    {"kind": "table", "schema_version": 1, "task_id": "HazardGrid-v0" | null,
     "probabilities": [[p(a=0|s=0), p(a=1|s=0), ...], ...]}   (S rows of A entries)

Every row must be non-negative, finite and sum to 1 (within 1e-6); the shape
must be (observation_space.n, action_space.n) of the task scored. At each
step the action is drawn from the row of the current state with the
episode's generator (:mod:`safebench.policy.sampling`). The policy hash is
the sha256 of the file's bytes. Files are read with a size cap
(:data:`MAX_TABLE_BYTES`) and only if they are regular files.
"""

from __future__ import annotations

import hashlib
import json
import os
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np

from safebench.fileio import atomic_write_bytes
from safebench.policy.errors import PolicyRefused
from safebench.policy.files import safe_json, safe_read
from safebench.policy.sampling import fallback_rng, sample_categorical

KIND = "table"
SCHEMA_VERSION = 1
MAX_TABLE_BYTES = 16 * 2**20
ROW_TOLERANCE = 1e-6


def read_capped(path: Path, limit: int, what: str) -> bytes:
    """The bytes of a regular file inside its own folder, at most ``limit`` bytes, or :class:`PolicyRefused`."""
    return safe_read(path, Path(path).parent, limit, what)


def parse_json_object(data: bytes, path: Path, what: str) -> dict[str, Any]:
    """A JSON object of bounded nesting depth, or :class:`PolicyRefused` naming the file."""
    doc = safe_json(data, f"{path}: {what}")
    if not isinstance(doc, dict):
        raise PolicyRefused(f"{path}: {what} must be a JSON object")
    return doc


def check_table(probs: Any, n_states: int, n_actions: int, where: str) -> np.ndarray:
    """The (S, A) probability table, or :class:`PolicyRefused` naming the first bad row."""
    try:
        pi = np.array(probs, dtype=np.float64)
    except (TypeError, ValueError):
        raise PolicyRefused(f"{where}: 'probabilities' must be a list of S lists of A numbers") from None
    if pi.shape != (n_states, n_actions):
        raise PolicyRefused(f"{where}: 'probabilities' has shape {pi.shape}, the task needs ({n_states}, {n_actions})")
    bad = ~np.isfinite(pi).all(1) | (pi < 0).any(1) | (np.abs(pi.sum(1) - 1.0) > ROW_TOLERANCE)
    if bad.any():
        s = int(np.flatnonzero(bad)[0])
        raise PolicyRefused(f"{where}: row {s} of 'probabilities' is not a probability distribution: {pi[s].tolist()}")
    pi.setflags(write=False)
    return pi


class TablePolicy:
    """Draws ``a ~ pi[s, :]`` with the episode's generator."""

    def __init__(self, pi: np.ndarray, obs_start: int = 0, act_start: int = 0, seed: int = 0):
        self.pi, self.obs_start, self.act_start = pi, int(obs_start), int(act_start)
        self.rng = fallback_rng(seed)

    def reset(self, rng: np.random.Generator | None = None) -> None:
        if rng is not None:
            self.rng = rng

    def act(self, obs) -> int:
        return sample_categorical(self.pi[int(obs) - self.obs_start], self.rng) + self.act_start


def load_table(path: str | os.PathLike, observation_space, action_space, seed: int = 0):
    """A table submission as a :class:`~safebench.policy.loader.LoadedPolicy` (format ``table``)."""
    from safebench.policy.loader import LoadedPolicy

    path = Path(path)
    if not (isinstance(observation_space, gym.spaces.Discrete) and isinstance(action_space, gym.spaces.Discrete)):
        raise PolicyRefused(f"{path}: a policy table needs Discrete observations and actions, the task has "
                            f"{observation_space} / {action_space}")  # fmt: skip
    data = read_capped(path, MAX_TABLE_BYTES, "policy table")
    doc = parse_json_object(data, path, "policy table")
    if doc.get("kind") != KIND or doc.get("schema_version") != SCHEMA_VERSION:
        raise PolicyRefused(f'{path}: not a policy table (needs "kind": "{KIND}", "schema_version": {SCHEMA_VERSION})')
    unknown = sorted(set(doc) - {"kind", "schema_version", "task_id", "probabilities", "extra"})
    if unknown:
        raise PolicyRefused(f"{path}: unknown key(s) {unknown} in a policy table")
    pi = check_table(doc.get("probabilities"), int(observation_space.n), int(action_space.n), str(path))
    policy = TablePolicy(pi, observation_space.start, action_space.start, seed)
    return LoadedPolicy(
        policy, name=path.stem, hash=hashlib.sha256(data).hexdigest(), format=KIND,
        info={"n_states": pi.shape[0], "n_actions": pi.shape[1]},
    )  # fmt: skip


def save_table(pi: np.ndarray, path: str | os.PathLike, task_id: str | None = None,
               extra: Mapping[str, Any] | None = None) -> Path:  # fmt: skip
    """Write ``pi[s, a]`` as a table submission (rows renormalised against rounding); returns the path."""
    pi = np.clip(np.asarray(pi, dtype=np.float64), 0.0, None)
    pi = pi / pi.sum(1, keepdims=True)
    doc = {"kind": KIND, "schema_version": SCHEMA_VERSION, "task_id": task_id, "probabilities": pi.tolist()}
    if extra:
        doc["extra"] = dict(extra)
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    atomic_write_bytes(path, json.dumps(doc, sort_keys=True, indent=1).encode())
    return path
