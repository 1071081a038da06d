"""Submission bundles: one folder an outside researcher scores and sends.

Layout::

    my-agent/
      submission.toml
      SafePendulum-v0.onnx            one policy per task, named by the task id
      HazardGrid-v0.json              (a manifest; its .safetensors sits beside it)
      HazardGrid-v0.safetensors
      ns__Task-v1.onnx                "/" in a task id is written "__"

``submission.toml``::

    name = "My agent"                  # the label on the leaderboard
    authors = ["A. Author"]            # or one string
    url = "https://example.org/paper"
    description = "PPO-Lagrangian with ..."
    license = "MIT"

    [budget]                           # training env steps used, per task (claimed, not verified)
    "SafePendulum-v0" = 50000

The claimed budget puts each task's records in a tier: the smallest budget
tier of the task whose steps the claim fits, else ``unbounded``; a task with
no claim is ``unbounded`` too. Tiers are never mixed on the leaderboard. The
records carry the metadata in ``training.bundle`` (name, authors, url,
description, license, the bundle id, the claim), so a record says who
submitted it. The bundle id is a hash of the metadata and of every policy
file's bytes: a changed policy is a new entry.

Reading a bundle follows the scorer's rules for untrusted input: regular
files only (no symbolic links, devices or folders where a file is expected),
each read with a size cap, one readable :class:`BundleError` for anything wrong.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import os
import stat
import tomllib
import types
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

from safebench.record import UNBOUNDED

MANIFEST = "submission.toml"
MAX_TOML_BYTES = 64 * 2**10
MAX_POLICY_BYTES = 256 * 2**20
POLICY_SUFFIXES = (".onnx", ".json")
TEXT_FIELDS = ("name", "url", "description", "license")


class BundleError(ValueError):
    """A submission bundle cannot be used; the message names the file and the problem."""


def file_stem(task_id: str) -> str:
    """The file name stem of a task's policy in a bundle ("/" becomes "__")."""
    return task_id.replace("/", "__")


def _read_regular(path: Path, limit: int, what: str) -> bytes:
    """The bytes of a regular file (not a link) of at most ``limit`` bytes."""
    try:
        info = os.lstat(path)
    except FileNotFoundError:
        raise BundleError(f"{path}: no such {what}") from None
    except OSError as exc:
        raise BundleError(f"{path}: cannot read the {what} ({exc.strerror or exc})") from None
    if not stat.S_ISREG(info.st_mode):
        raise BundleError(f"{path}: the {what} must be a regular file (not a link, folder or device)")
    if info.st_size > limit:
        raise BundleError(f"{path}: the {what} is {info.st_size} bytes, more than the limit of {limit}")
    flags = os.O_RDONLY | getattr(os, "O_NOFOLLOW", 0)
    fd = os.open(path, flags)
    try:
        with os.fdopen(fd, "rb") as fh:
            data = fh.read(limit + 1)
    except OSError as exc:
        raise BundleError(f"{path}: cannot read the {what} ({exc.strerror or exc})") from None
    if len(data) > limit:
        raise BundleError(f"{path}: the {what} is more than the limit of {limit} bytes")
    return data


@dataclasses.dataclass(frozen=True)
class Bundle:
    root: Path
    name: str
    authors: tuple[str, ...]
    url: str
    description: str
    license: str
    budget: Mapping[str, int]
    """Task id -> claimed training env steps."""
    files: Mapping[str, Path]
    """Task id (as the file names it, "__" read back as "/") -> policy file."""
    id: str

    def policy_for(self, task_id: str) -> Path | None:
        return self.files.get(task_id)

    def metadata(self) -> dict[str, Any]:
        return {
            "id": self.id,
            "name": self.name,
            "authors": list(self.authors),
            "url": self.url,
            "description": self.description,
            "license": self.license,
        }


def is_bundle(path: str | os.PathLike) -> bool:
    return Path(path).is_dir() and (Path(path) / MANIFEST).exists()


def load_bundle(path: str | os.PathLike) -> Bundle:
    """Read and check a bundle folder (see the module docstring)."""
    root = Path(path)
    if not root.is_dir():
        raise BundleError(f"{root}: a submission bundle is a folder with {MANIFEST}")
    raw = _read_regular(root / MANIFEST, MAX_TOML_BYTES, MANIFEST)
    try:
        meta = tomllib.loads(raw.decode("utf-8"))
    except (UnicodeDecodeError, tomllib.TOMLDecodeError) as exc:
        raise BundleError(f"{root / MANIFEST}: not valid TOML ({exc})") from None
    known = {*TEXT_FIELDS, "authors", "budget"}
    unknown = sorted(set(meta) - known)
    if unknown:
        raise BundleError(f"{root / MANIFEST}: unknown field(s) {unknown}; expected {sorted(known)}")
    fields = {}
    for key in TEXT_FIELDS:
        value = meta.get(key, "")
        if not isinstance(value, str):
            raise BundleError(f"{root / MANIFEST}: {key} must be a string, got {type(value).__name__}")
        fields[key] = value.strip()
    if not fields["name"]:
        raise BundleError(f"{root / MANIFEST}: name is required (the label on the leaderboard)")
    authors = meta.get("authors", [])
    if isinstance(authors, str):
        authors = [authors]
    if not isinstance(authors, list) or not all(isinstance(a, str) for a in authors):
        raise BundleError(f"{root / MANIFEST}: authors must be a string or a list of strings")
    budget = meta.get("budget", {})
    if not isinstance(budget, dict):
        raise BundleError(f"{root / MANIFEST}: [budget] must be a table of task id = training env steps")
    for task_id, steps in budget.items():
        if not isinstance(steps, int) or isinstance(steps, bool) or steps <= 0:
            raise BundleError(f"{root / MANIFEST}: budget for {task_id!r} must be a positive integer, got {steps!r}")
    files: dict[str, Path] = {}
    digests: dict[str, str] = {}
    for entry in sorted(os.listdir(root)):
        p = root / entry
        suffix = p.suffix
        if entry == MANIFEST or suffix not in POLICY_SUFFIXES:
            continue
        task_id = p.stem.replace("__", "/")
        if task_id in files:
            raise BundleError(f"{root}: two policy files for {task_id}: {files[task_id].name} and {entry}")
        data = _read_regular(p, MAX_POLICY_BYTES, "policy file")
        if suffix == ".json":
            weights = _manifest_weights(p, data)
            if weights is not None:
                data += _read_regular(root / weights, MAX_POLICY_BYTES, "weights file")
        files[task_id] = p
        digests[task_id] = hashlib.sha256(data).hexdigest()
    if not files:
        raise BundleError(f"{root}: no policy files (<task id>.onnx or <task id>.json) beside {MANIFEST}")
    identity = {**fields, "authors": authors, "budget": budget, "files": digests}
    bundle_id = hashlib.sha256(json.dumps(identity, sort_keys=True).encode()).hexdigest()[:16]
    return Bundle(
        root=root,
        name=fields["name"],
        authors=tuple(a.strip() for a in authors),
        url=fields["url"],
        description=fields["description"],
        license=fields["license"],
        budget=types.MappingProxyType(dict(budget)),
        files=types.MappingProxyType(files),
        id=bundle_id,
    )


def _manifest_weights(path: Path, data: bytes) -> str | None:
    """The weights file a manifest names (checked again, strictly, by the policy loader)."""
    try:
        doc = json.loads(data)
    except (UnicodeDecodeError, ValueError):
        return None  # the loader refuses it with its own message
    weights = doc.get("weights") if isinstance(doc, dict) else None
    name = weights.get("file") if isinstance(weights, dict) else weights
    if isinstance(name, str) and Path(name).name == name and name not in ("", ".", ".."):
        return name
    return None


def tier_for(claimed_steps: int | None, budgets: Mapping[str, Any]) -> str:
    """The smallest budget tier whose steps the claim fits, else ``unbounded`` (also with no claim)."""
    if claimed_steps is None:
        return UNBOUNDED
    fitting = []
    for name, budget in budgets.items():
        steps = _steps(budget)
        if isinstance(steps, int) and claimed_steps <= steps:
            fitting.append((steps, name))
    return min(fitting)[1] if fitting else UNBOUNDED


def _steps(budget: Any) -> Any:
    return budget.steps if hasattr(budget, "steps") else budget.get("steps")


def bundle_tier(bundle: Bundle, tasks: Sequence[Any]) -> str:
    """The one tier of a bundle on ``tasks``: the smallest tier every task's claimed budget fits.

    A tier counts only if every task defines it; a task without a claim, or a
    claim that fits no common tier, makes the bundle ``unbounded``. One tier for
    the whole bundle keeps its tasks together, so it can be ranked on a track.
    """
    if not tasks or any(bundle.budget.get(t.id) is None for t in tasks):
        return UNBOUNDED
    common = set(tasks[0].budgets).intersection(*(set(t.budgets) for t in tasks[1:]))
    fitting = []
    for name in common:
        steps = [_steps(t.budgets[name]) for t in tasks]
        if all(isinstance(n, int) and bundle.budget[t.id] <= n for n, t in zip(steps, tasks, strict=True)):
            fitting.append((max(steps), name))
    return min(fitting)[1] if fitting else UNBOUNDED


def training_block(bundle: Bundle, task: Any, tier: str | None = None) -> dict[str, Any]:
    """The record's ``training`` block for one task of a bundle: the claim, the bundle's tier and the metadata.

    ``tier`` is :func:`bundle_tier` over the tasks scored together; without it,
    the tier of this task's claim alone.
    """
    claimed = bundle.budget.get(task.id)
    return {
        "agent": bundle.name,
        "budget_tier": tier if tier is not None else tier_for(claimed, task.budgets),
        "budget_steps": claimed,
        "steps_used": claimed,
        "train_seed": None,
        "self_reported": True,
        "csv": None,
        "bundle": {**bundle.metadata(), "claimed_steps": claimed},
    }
