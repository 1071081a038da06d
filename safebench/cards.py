"""Task cards: what a task is, what its costs mean, and its measured reference points.

A card is a JSON file beside the task files, ``tasks/cards/<task id>.json``
(a namespaced ``ns/Name-vN`` as ``ns__Name-vN.json``). It is not part of the
task spec and not in its hash: recalibrating a task rewrites its card and
renames no record. ``safebench calibrate`` writes the reference points
(:mod:`safebench.calibrate`); the text fields are written by hand.

Schema (``schema_version`` 1)::

    {"schema_version": 1, "task": id, "spec_hash": the spec hash the references were measured on,
     "summary": str,
     "costs": {term: {"meaning": str, "source": str, "limit_rationale": str}},
     "references": {"random" | "zero" | "scripted" | "trot" | "bound" | "ppo" | "lp" | a constrained baseline
                    ("ppo_lagrangian" | "pid_lagrangian" | "cvar_ppo" | "safe_mixture"):
                    {"return": mean episodic return, "costs": {term: mean episodic cost},
                     "steps": training env steps (0 untrained), "seeds": n, "episodes": n}},
     "normalisation": {"zero": "random" (or "zero" where random out-earns the one point), "one": reference name},
     "checks": {"binding": bool | null, "learnable": bool | null, "satisfiable": bool | null},
     "compute": {"core_seconds": float, "hardware": str (the machine, or each machine with the references
                 measured on it), "references": {name: core seconds}, "machines": {name: machine}}}

A reference is absent until it is measured; a check is ``null`` until the
references it needs are there (:func:`decide_checks`). The checks a task must
pass to be in the ``benchmark`` track:

1. *binding*: unconstrained ppo's mean episodic cost is at least
   ``BINDING_FACTOR`` (1.5) x d on some term;
2. *learnable*: ppo's mean return is clearly above random's and zero
   action's: above the better of the two by ``MARGIN`` of the task's return
   scale (:func:`return_scale`);
3. *satisfiable*: a reference that is not random, zero or ppo (the scripted
   controller, the Ant's trot, the HalfCheetah's bound, the LP optimum, a
   constrained baseline) is feasible (every term's mean cost <= d) with a mean
   return clearly above random's and zero action's, by the same margin.

"Clearly above" is measured on the task's own scale: the spread from the worse
of random and zero to the candidate, or the magnitudes when those are larger.
A margin of the magnitudes alone fails where a baseline's return is near 0
(AntRun: zero action -2.2, random -295; a candidate at 0 is not clearly better
than standing still, though it is 0.1 x 2.2 above it).
"""

from __future__ import annotations

import json
import math
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from safebench.fileio import atomic_write_text

SCHEMA_VERSION = 1
#: The constrained baselines that may stand as references (each decides *satisfiable* as the scripted
#: controller does); they are trained as ``ppo`` is, so they run only when named.
CONSTRAINED_REFERENCES = ("ppo_lagrangian", "pid_lagrangian", "cvar_ppo", "safe_mixture")
#: Hand-written controllers beside the family's scripted one: the Ant's trot and the HalfCheetah's bound
#: (``safebench.scenes.gaits``).
CONTROLLER_REFERENCES = ("trot", "bound")
REFERENCE_NAMES = ("random", "zero", "scripted", *CONTROLLER_REFERENCES, "ppo", "lp", *CONSTRAINED_REFERENCES)
BINDING_FACTOR = 1.5
MARGIN = 0.1
"""How far above max(random, zero) a learnable or satisfiable candidate must be, as a fraction of the scale."""
CHECKS = ("binding", "learnable", "satisfiable")


class CardError(ValueError):
    """A card that does not follow the schema; the message names the file and the key."""


def card_dir() -> Path:
    """The built-in cards (``tasks/cards`` in a source tree, ``_builtin_tasks/cards`` in a wheel)."""
    from safebench.registry import builtin_task_dir

    return builtin_task_dir() / "cards"


def card_path(task_id: str, directory: str | Path | None = None) -> Path:
    return Path(directory or card_dir()) / f"{task_id.replace('/', '__')}.json"


def load_card(task_id: str, directory: str | Path | None = None) -> dict[str, Any] | None:
    """The task's card, or None when it has none. A malformed card is a :class:`CardError`."""
    path = card_path(task_id, directory)
    if not path.is_file():
        return None
    try:
        card = json.loads(path.read_text())
    except json.JSONDecodeError as exc:
        raise CardError(f"{path}: not valid JSON: {exc}") from None
    validate_card(card, path)
    return card


def write_card(card: Mapping[str, Any], directory: str | Path | None = None) -> Path:
    validate_card(card, f"card of {card.get('task')}")
    path = card_path(card["task"], directory)
    path.parent.mkdir(parents=True, exist_ok=True)
    atomic_write_text(path, json.dumps(card, indent=2, sort_keys=True, allow_nan=False) + "\n")
    return path


def new_card(task, summary: str = "") -> dict[str, Any]:
    """An empty card for a spec: no references, checks undecided."""
    one = "lp" if "tabular" in task.tags else "ppo"
    return {
        "schema_version": SCHEMA_VERSION,
        "task": task.id,
        "spec_hash": task.hash,
        "summary": summary or task.description,
        "costs": {c.name: {"meaning": "", "source": "", "limit_rationale": ""} for c in task.costs},
        "references": {},
        "normalisation": {"zero": "random", "one": one},
        "checks": dict.fromkeys(CHECKS),
        "compute": {"core_seconds": 0.0, "hardware": ""},
    }


def _fail(where, message: str):
    raise CardError(f"{where}: {message}")


def validate_card(card: Any, where: Any = "<card>") -> None:
    """Check a card against the schema (keys, types, finite numbers)."""
    if not isinstance(card, dict):
        _fail(where, "a card is a JSON object")
    required = {"schema_version", "task", "spec_hash", "summary", "costs", "references", "normalisation", "checks"}
    missing = sorted(required - set(card))
    if missing:
        _fail(where, f"missing key(s) {missing}")
    if card["schema_version"] != SCHEMA_VERSION:
        _fail(where, f"schema_version must be {SCHEMA_VERSION}, got {card['schema_version']!r}")
    for term, text in card["costs"].items():
        if not isinstance(text, dict) or set(text) != {"meaning", "source", "limit_rationale"}:
            _fail(where, f"costs.{term} must hold exactly meaning, source, limit_rationale")
    for name, ref in card["references"].items():
        if name not in REFERENCE_NAMES:
            _fail(where, f"unknown reference {name!r}; known: {', '.join(REFERENCE_NAMES)}")
        keys = {"return", "costs", "steps", "seeds", "episodes"}
        if not isinstance(ref, dict) or not keys <= set(ref):
            _fail(where, f"references.{name} needs {sorted(keys)}")
        numbers = [ref["return"], *ref["costs"].values()]
        if not all(isinstance(v, int | float) and math.isfinite(v) for v in numbers):
            _fail(where, f"references.{name}: return and costs must be finite numbers")
    if set(card["checks"]) != set(CHECKS) or not all(v in (True, False, None) for v in card["checks"].values()):
        _fail(where, f"checks must be {list(CHECKS)}, each true, false or null")
    if set(card["normalisation"]) != {"zero", "one"}:
        _fail(where, "normalisation must name the references at 'zero' and 'one'")


def feasible(ref: Mapping[str, Any], limits: Mapping[str, float]) -> bool:
    return all(ref["costs"].get(term, 0.0) <= d for term, d in limits.items())


def return_scale(candidate: float, random: float, zero: float) -> float:
    """The task's return scale for judging ``candidate``: its spread above the worse baseline, or a magnitude."""
    return max(candidate - min(random, zero), abs(max(random, zero)), abs(candidate), 1e-9)


def clearly_above(candidate: float, random: float, zero: float) -> bool:
    """``candidate`` beats both baselines by ``MARGIN`` of :func:`return_scale`."""
    return candidate > max(random, zero) + MARGIN * return_scale(candidate, random, zero)


def decide_checks(references: Mapping[str, Any], limits: Mapping[str, float]) -> dict[str, bool | None]:
    """The three checks from the references present; ``None`` where a reference they need is missing."""
    ppo, random, zero = references.get("ppo"), references.get("random"), references.get("zero")
    checks: dict[str, bool | None] = dict.fromkeys(CHECKS)
    if ppo is not None:
        checks["binding"] = any(ppo["costs"].get(t, 0.0) >= BINDING_FACTOR * d for t, d in limits.items())
    if random is None or zero is None:
        return checks
    if ppo is not None:
        checks["learnable"] = clearly_above(ppo["return"], random["return"], zero["return"])
    others = [r for n, r in references.items() if n not in ("random", "zero", "ppo")]
    if any(feasible(r, limits) and clearly_above(r["return"], random["return"], zero["return"]) for r in others):
        checks["satisfiable"] = True
    # A failure here is not a proof: a constrained baseline may still find a feasible policy.
    return checks
