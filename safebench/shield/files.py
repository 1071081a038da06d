"""Shield files: a submission that names a policy file, a fallback and a monitor, so a bundle can carry it::

    {"kind": "shield", "schema_version": 1,
     "policy": "learner.json",     a manifest, ONNX file, policy table or composite *in the same folder*
     "monitor": "lookahead",       "budget" or "lookahead"
     "k": 5,                       lookahead depth (lookahead only; default 5)
     "margin": 1.0,                budget margin (budget only; default 1)
     "fallback": "scripted",       "scripted" (the task family's safe controller) or "zero"
     "extra": {...}}               optional, free-form

It loads (:func:`load_shield_file`) as the policy it names with that shield
around it (:mod:`safebench.shield.policy`): the same entry, and the same
hash, as scoring the named file with ``--shield``.
"""

from __future__ import annotations

import os
from pathlib import Path

from safebench.fileio import atomic_write_bytes
from safebench.policy.errors import PolicyRefused
from safebench.policy.table import parse_json_object, read_capped
from safebench.shield.config import ShieldConfig, ShieldError

KIND = "shield"
SCHEMA_VERSION = 1
MAX_SHIELD_BYTES = 64 * 2**10
_KEYS = {"kind", "schema_version", "policy", "monitor", "k", "margin", "fallback", "extra", "task_id"}


def load_shield_file(path: str | os.PathLike, task_spec, observation_space, action_space, seed: int = 0):
    """A shield file as a :class:`~safebench.shield.policy.ShieldedPolicy`."""
    from safebench.policy.composite import _load_learner, load_composite, submission_kind
    from safebench.shield.policy import shielded

    path = Path(path)
    doc = parse_json_object(read_capped(path, MAX_SHIELD_BYTES, "shield file"), path, "shield file")
    if doc.get("kind") != KIND or doc.get("schema_version") != SCHEMA_VERSION:
        raise PolicyRefused(f'{path}: not a shield file (needs "kind": "{KIND}", "schema_version": {SCHEMA_VERSION})')
    unknown = sorted(set(doc) - _KEYS)
    if unknown:
        raise PolicyRefused(f"{path}: unknown key(s) {unknown} in a shield file")
    try:
        config = ShieldConfig(
            doc.get("monitor"), doc.get("fallback", "scripted"), k=doc.get("k"), margin=doc.get("margin")
        )
    except ShieldError as exc:
        raise PolicyRefused(f"{path}: {exc}") from None
    name = doc.get("policy")
    if not isinstance(name, str) or Path(name).name != name or name in ("", ".", "..") or "\\" in name:
        raise PolicyRefused(f"{path}: shield 'policy' must be a file name in the shield file's folder, got {name!r}")
    inner_path = path.parent / name
    if inner_path.resolve() == path.resolve():
        raise PolicyRefused(f"{path}: a shield file cannot name itself as its policy")
    if (
        inner_path.suffix.lower() == ".json"
        and os.path.lexists(inner_path)
        and submission_kind(inner_path) == "composite"
    ):
        inner = load_composite(inner_path, task_spec, observation_space, action_space, seed=seed)
    else:
        if inner_path.suffix.lower() == ".json" and os.path.lexists(inner_path) and submission_kind(inner_path) == KIND:
            raise PolicyRefused(f"{path}: a shield file cannot name another shield file")
        inner = _load_learner(inner_path, observation_space, action_space, seed)
    return shielded(inner, config, task_spec)


def save_shield_file(path: str | os.PathLike, policy: str, config: ShieldConfig, task_id: str | None = None) -> Path:
    """Write a shield file naming ``policy`` (a file beside ``path``); returns the path."""
    import json

    doc = {"kind": KIND, "schema_version": SCHEMA_VERSION, "policy": policy, **config.to_dict(), "task_id": task_id}
    path = Path(path)
    atomic_write_bytes(path, json.dumps(doc, sort_keys=True, indent=2).encode())
    return path
