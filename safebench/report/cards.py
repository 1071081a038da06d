"""Task cards as the leaderboard reads them: the fixed reference points that normalise returns.

A card is ``tasks/cards/<task id with "/" replaced by "__">.json`` (schema
version 1)::

    {"schema_version": 1, "task": id, "spec_hash": TaskSpec.hash, "summary": ...,
     "costs": {term: {"meaning", "source", "limit_rationale"}},
     "references": {one of safebench.cards.REFERENCE_NAMES:
                    {"return", "costs": {term: mean}, "steps", "seeds", "episodes"}},
     "normalisation": {"zero": "random", "one": <reference name>},
     "checks": {...}, "compute": {...}}

A normalised score is ``(return - R_zero) / (R_one - R_zero)``: 0 is the
random policy and 1 the card's declared reference, whoever else is on the
page. A task without a card, with a card for another spec hash, or whose
card lacks either reference point (or gives both the same return) is shown
with raw returns and left out of the normalised aggregate; :func:`reference_points`
says why in its ``note``.
"""

from __future__ import annotations

import dataclasses
import math
import warnings
from pathlib import Path
from typing import Any

from safebench import cards


def load_card(task_id: str, cards_dir: str | Path | None = None) -> dict[str, Any] | None:
    """The card of ``task_id`` (:func:`safebench.cards.load_card`), or None when there is none.

    A malformed card never stops a report: it is read as no card (raw returns),
    with a warning naming the file.
    """
    try:
        return cards.load_card(task_id, cards_dir)
    except (cards.CardError, OSError, UnicodeDecodeError) as exc:
        warnings.warn(f"task card of {task_id} unreadable, shown unnormalised: {exc}", stacklevel=2)
        return None


@dataclasses.dataclass(frozen=True)
class ReferencePoints:
    """Returns that map to 0 and 1, or ``zero = one = None`` with a note saying why not."""

    zero: float | None
    one: float | None
    zero_name: str | None
    one_name: str | None
    note: str

    @property
    def usable(self) -> bool:
        return self.zero is not None and self.one is not None

    def normalise(self, value: float) -> float | None:
        if not self.usable:
            return None
        return (float(value) - self.zero) / (self.one - self.zero)


def _number(x: Any) -> float | None:
    return float(x) if isinstance(x, int | float) and not isinstance(x, bool) and math.isfinite(x) else None


def reference_points(card: dict[str, Any] | None, task_hashes: list[str] | None = None) -> ReferencePoints:
    """Reference points of a card for records of the given spec hashes."""
    if card is None:
        return ReferencePoints(None, None, None, None, "no task card: raw returns, not in the normalised aggregate")
    spec_hash = card.get("spec_hash")
    if task_hashes and spec_hash not in task_hashes:
        return ReferencePoints(
            None, None, None, None, "the task card is for another spec: raw returns, not in the normalised aggregate"
        )
    norm = card.get("normalisation") if isinstance(card.get("normalisation"), dict) else {}
    refs = card.get("references") if isinstance(card.get("references"), dict) else {}
    zero_name, one_name = norm.get("zero"), norm.get("one")
    points = []
    for name in (zero_name, one_name):
        ref = refs.get(name) if isinstance(name, str) else None
        points.append(_number(ref.get("return")) if isinstance(ref, dict) else None)
    zero, one = points
    if zero is None or one is None:
        return ReferencePoints(
            None,
            None,
            None,
            None,
            "the task card lacks a reference point: raw returns, not in the normalised aggregate",
        )
    if zero == one:
        return ReferencePoints(
            None, None, None, None, "the card's reference points coincide: raw returns, not in the normalised aggregate"
        )
    if one < zero:  # the scale would run backwards: a better return would score lower
        return ReferencePoints(
            None,
            None,
            None,
            None,
            f"the card's one point ({one_name}, {one:.4g}) is below its zero point ({zero_name}, {zero:.4g}): "
            "raw returns, not in the normalised aggregate",
        )
    compute = card.get("compute") if isinstance(card.get("compute"), dict) else {}
    hardware = compute.get("hardware")
    # Where the reference points were measured: training is deterministic per processor, so a reader
    # reproducing them needs the machine (records before suite 0.4.0's last ones do not name theirs).
    where = f"; its references measured on {hardware}" if isinstance(hardware, str) and hardware else ""
    return ReferencePoints(
        zero, one, zero_name, one_name, f"normalised: {zero_name} = 0, {one_name} = 1 (task card{where})"
    )
