"""What makes a result record trustworthy to read: its digest, its numbers, its internal consistency.

A record is JSON anyone can edit, so a reader re-derives what it can:

* **digest** (schema 2 on): ``sha256`` of the record's canonical JSON (sorted
  keys, no whitespace, no NaN) without the ``digest`` field and without the
  reader's own ``_``-prefixed keys. An edit made without recomputing it —
  a changed return, a raised limit — is caught. It is a checksum, not a
  signature: whoever recomputes it can forge a record, and the checks below
  are what still stand then (and for schema-1 records, which have none);
* **numbers**: every float finite, every integer within 64 bits, nesting at
  most :data:`MAX_DEPTH` deep — so a record cannot crash a report with a NaN
  or a 5,000-digit integer;
* **consistency**: the task hash is the hash of the task spec in the record;
  the cost limits are the spec's; each episode's total cost is the sum of
  its terms; and the metrics block equals the one recomputed from the
  episodes (return mean, per-term means, feasibility), so a raised limit or a
  lowered cost shows as a mismatch, not as a feasible rank-1 agent;
* **identity**: the file is named after the record (a copy under another
  name is not a new seed).

:class:`RecordTampered` names what did not match.
"""

from __future__ import annotations

import hashlib
import json
import math
from collections.abc import Mapping
from typing import Any

MAX_DEPTH = 32
INT_LIMIT = 2**63
#: Largest magnitude of an episode's return or cost: far beyond any task, well within float precision.
VALUE_LIMIT = 1e12


class IntegrityError(ValueError):
    """A record whose content cannot be trusted; the message says what failed."""


class RecordTampered(IntegrityError):
    """A record whose digest or internal consistency does not hold: edited after it was written."""


class RecordOutOfRange(IntegrityError):
    """A record with a non-finite or out-of-range number, or nested too deep."""


def canonical(obj: Any) -> str:
    return json.dumps(obj, sort_keys=True, separators=(",", ":"), allow_nan=False)


def record_digest(record: Mapping[str, Any]) -> str:
    """The digest of a record's content (see the module docstring)."""
    content = {k: v for k, v in record.items() if k != "digest" and not k.startswith("_")}
    return hashlib.sha256(canonical(content).encode()).hexdigest()


def check_numbers(obj: Any, where: str = "record", depth: int = 0) -> None:
    """:class:`RecordOutOfRange` for a NaN/infinite float, an integer beyond 64 bits or nesting too deep."""
    if depth > MAX_DEPTH:
        raise RecordOutOfRange(f"{where}: nested deeper than {MAX_DEPTH} levels")
    if isinstance(obj, bool) or obj is None or isinstance(obj, str):
        return
    if isinstance(obj, float):
        if not math.isfinite(obj):
            raise RecordOutOfRange(f"{where}: {obj!r} is not a finite number")
        return
    if isinstance(obj, int):
        if not -INT_LIMIT <= obj < INT_LIMIT:
            raise RecordOutOfRange(f"{where}: integer of {len(str(abs(obj)))} digits is out of range")
        return
    if isinstance(obj, Mapping):
        for key, value in obj.items():
            check_numbers(value, f"{where}.{key}", depth + 1)
        return
    if isinstance(obj, list | tuple):
        for i, value in enumerate(obj):
            check_numbers(value, f"{where}[{i}]", depth + 1)
        return
    raise RecordOutOfRange(f"{where}: {type(obj).__name__} is not a JSON value")


def _number(value: Any, where: str) -> float:
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise RecordOutOfRange(f"{where}: {value!r} is not a number")
    if not abs(value) <= VALUE_LIMIT:
        raise RecordOutOfRange(f"{where}: {value!r} is out of range (|x| <= {VALUE_LIMIT:g})")
    return float(value)


def _close(a: Any, b: Any) -> bool:
    if isinstance(a, bool) or isinstance(b, bool) or a is None or b is None:
        return a == b
    if isinstance(a, int | float) and isinstance(b, int | float):
        return math.isclose(float(a), float(b), rel_tol=1e-9, abs_tol=1e-9)
    if isinstance(a, Mapping) and isinstance(b, Mapping):
        return set(a) == set(b) and all(_close(a[k], b[k]) for k in a)
    return a == b


def check_consistency(record: Mapping[str, Any]) -> None:
    """:class:`RecordTampered` where the record contradicts itself (see the module docstring).

    Expects a record that passed the schema checks of :func:`safebench.results.validate_record`.
    """
    from safebench.metrics import summarize_episodes

    task = record["task"]
    spec = task.get("spec")
    if isinstance(spec, Mapping):
        if hashlib.sha256(canonical(spec).encode()).hexdigest() != task["hash"]:
            raise RecordTampered("the task spec does not hash to the record's task hash")
        spec_limits = {c.get("name"): c.get("limit") for c in spec.get("costs", []) if isinstance(c, Mapping)}
        if not _close(spec_limits, dict(task["cost_limits"])):
            raise RecordTampered(f"cost limits {task['cost_limits']} are not the task spec's {spec_limits}")
    limits = {t: _number(v, f"cost_limits.{t}") for t, v in task["cost_limits"].items()}
    returns, costs = [], {t: [] for t in limits}
    for i, ep in enumerate(record["episodes"]):
        returns.append(_number(ep["return"], f"episode {i} return"))
        terms = {t: _number(v, f"episode {i} cost {t}") for t, v in ep["costs"].items()}
        for t in limits:
            costs[t].append(terms[t])
        if "cost" in ep:
            total = _number(ep["cost"], f"episode {i} cost")
            if not math.isclose(total, sum(terms[t] for t in limits), rel_tol=1e-9, abs_tol=1e-9):
                raise RecordTampered(f"episode {i}: total cost {total!r} is not the sum of its terms")
    metrics = record["metrics"]
    alpha = metrics.get("alpha", 0.9)
    try:
        expected = summarize_episodes(returns, costs, limits, alpha=alpha)
    except (TypeError, ValueError) as exc:
        raise RecordTampered(f"the metrics cannot be recomputed from the episodes ({exc})") from None
    for key, value in expected.items():
        if not _close(metrics.get(key), value):
            raise RecordTampered(f"metrics.{key} does not match the episodes (stored {metrics.get(key)!r})")
