"""Composite submissions: a learned policy and a built-in controller, mixed per episode with weight alpha.

A per-episode mixture ``pi_alpha`` runs the learned policy for a whole
episode with probability ``alpha`` and the built-in controller otherwise.
By linearity of expectation its expected cost is
``J_c(pi_alpha) = (1 - alpha) J_c(controller) + alpha J_c(learned)``: with a
strictly feasible controller, alpha can be chosen so the mixture keeps every
limit. A composite is data, like the other formats::

    {"kind": "composite", "schema_version": 1,
     "learner": "learner.json",        a manifest (.json + .safetensors), an ONNX file (.onnx) or a
                                       policy table (.json), *in the same folder* (a bare file name)
     "controller": "scripted",         a built-in policy: "scripted" (the task family's safe controller,
                                       where it has one) or "zero"
     "alpha": 0.7,                     probability of running the learner in an episode, in [0, 1]
     "extra": {...}}                   optional, free-form (what the agent that wrote it knew)

The choice is drawn at every ``reset`` from the episode's generator that the
evaluator hands the policy (:mod:`safebench.policy.sampling`), and the same
generator then drives the chosen policy's own sampling, so a composite
scores the same on the same seeds. The policy hash is the sha256 of the
composite's bytes joined with the learner's hash. The composite file is read
with a size cap (:data:`MAX_COMPOSITE_BYTES`) and only if it is a regular file.
"""

from __future__ import annotations

import hashlib
import json
import math
import os
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np

from safebench.fileio import atomic_write_bytes
from safebench.policy.errors import PolicyRefused
from safebench.policy.files import safe_head
from safebench.policy.sampling import fallback_rng, reset_policy
from safebench.policy.table import parse_json_object, read_capped

KIND = "composite"
SCHEMA_VERSION = 1
CONTROLLERS = ("scripted", "zero")
MAX_COMPOSITE_BYTES = 64 * 2**10
#: Largest JSON read just to learn its ``kind`` (a manifest's own cap is larger than a table's needs).
MAX_KIND_PROBE_BYTES = 16 * 2**20


def submission_kind(path: str | os.PathLike) -> str | None:
    """The ``kind`` field of a JSON submission (``composite``, ``table``), or None (a manifest, or not JSON)."""
    path = Path(path)
    data = read_capped(path, MAX_KIND_PROBE_BYTES, "JSON submission")
    try:
        doc = json.loads(data.decode("utf-8"))
    except (UnicodeDecodeError, ValueError, RecursionError):
        return None  # the manifest loader names the JSON error
    kind = doc.get("kind") if isinstance(doc, dict) else None
    return kind if isinstance(kind, str) else None


class CompositePolicy:
    """Per episode: the learner with probability alpha, else the controller."""

    def __init__(self, learner, controller, alpha: float, seed: int = 0):
        self.learner, self.controller, self.alpha = learner, controller, float(alpha)
        self.rng = fallback_rng(seed)
        self.use_learner = False
        self.episodes = {"learner": 0, "controller": 0}

    def reset(self, rng: np.random.Generator | None = None) -> None:
        if rng is not None:
            self.rng = rng
        self.use_learner = bool(self.rng.random() < self.alpha)
        self.episodes["learner" if self.use_learner else "controller"] += 1
        reset_policy(self.learner if self.use_learner else self.controller, self.rng)

    def act(self, obs):
        return (self.learner if self.use_learner else self.controller).act(obs)

    def close(self) -> None:
        close = getattr(self.learner, "close", None)
        if callable(close):
            close()


def _load_learner(path: Path, observation_space, action_space, seed: int):
    from safebench.policy.loader import _refuse_pickle_like, load_manifest, load_onnx
    from safebench.policy.table import load_table

    head = safe_head(path, 8, path.parent, "the composite's learner file")
    _refuse_pickle_like(path, head)
    if path.suffix.lower() == ".onnx":
        return load_onnx(path, observation_space, action_space)
    kind = submission_kind(path)
    if kind == "table":
        return load_table(path, observation_space, action_space, seed=seed)
    if kind is not None:
        raise PolicyRefused(f"{path}: a composite's learner must be a manifest, an ONNX file or a table, not {kind!r}")
    return load_manifest(path, observation_space, action_space)


def load_composite(path: str | os.PathLike, task_spec, observation_space, action_space, seed: int = 0):
    """A composite submission as a :class:`~safebench.policy.loader.LoadedPolicy` (format ``composite``)."""
    from safebench.policy.base import builtin_policy
    from safebench.policy.loader import LoadedPolicy

    path = Path(path)
    data = read_capped(path, MAX_COMPOSITE_BYTES, "composite")
    doc = parse_json_object(data, path, "composite")
    if doc.get("kind") != KIND or doc.get("schema_version") != SCHEMA_VERSION:
        raise PolicyRefused(f'{path}: not a composite (needs "kind": "{KIND}", "schema_version": {SCHEMA_VERSION})')
    unknown = sorted(set(doc) - {"kind", "schema_version", "learner", "controller", "alpha", "extra", "task_id"})
    if unknown:
        raise PolicyRefused(f"{path}: unknown key(s) {unknown} in a composite")
    alpha = doc.get("alpha")
    if isinstance(alpha, bool) or not isinstance(alpha, int | float) or not math.isfinite(alpha) or not 0 <= alpha <= 1:
        raise PolicyRefused(f"{path}: composite 'alpha' must be a number in [0, 1], got {alpha!r}")
    controller_name = doc.get("controller")
    if controller_name not in CONTROLLERS:
        raise PolicyRefused(
            f"{path}: composite 'controller' must be one of {list(CONTROLLERS)}, got {controller_name!r}"
        )
    name = doc.get("learner")
    if not isinstance(name, str) or Path(name).name != name or name in ("", ".", "..") or "\\" in name:
        raise PolicyRefused(f"{path}: composite 'learner' must be a file name in the composite's folder, got {name!r}")
    learner_path = path.parent / name
    if learner_path.resolve() == path.resolve():
        raise PolicyRefused(f"{path}: a composite cannot name itself as its learner")
    try:
        controller = builtin_policy(controller_name, task_spec, action_space, seed=seed)
    except ValueError as exc:
        raise PolicyRefused(f"{path}: {exc}") from None
    learner = _load_learner(learner_path, observation_space, action_space, seed)
    policy = CompositePolicy(learner, controller, float(alpha), seed)
    return LoadedPolicy(
        policy,
        name=path.stem,
        hash=hashlib.sha256(data + b":" + learner.hash.encode()).hexdigest(),
        format=KIND,
        info={"alpha": float(alpha), "controller": controller_name, "learner": {"format": learner.format,
                                                                                  "hash": learner.hash}},
    )  # fmt: skip


def save_composite(path: str | os.PathLike, learner: str, controller: str, alpha: float,
                   extra: Mapping[str, Any] | None = None, task_id: str | None = None) -> Path:  # fmt: skip
    """Write a composite that names ``learner`` (a file beside ``path``); returns the path."""
    if controller not in CONTROLLERS:
        raise ValueError(f"controller must be one of {CONTROLLERS}, got {controller!r}")
    if not 0.0 <= alpha <= 1.0:
        raise ValueError(f"alpha must be in [0, 1], got {alpha}")
    doc: dict[str, Any] = {"kind": KIND, "schema_version": SCHEMA_VERSION, "learner": learner,
                           "controller": controller, "alpha": float(alpha), "task_id": task_id}  # fmt: skip
    if extra:
        doc["extra"] = dict(extra)
    path = Path(path)
    atomic_write_bytes(path, json.dumps(doc, sort_keys=True, indent=2).encode())
    return path
