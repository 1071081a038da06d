"""Two sweep folders, record by record: does a run elsewhere give the same results? (``safebench compare``)

Used to check that an executor (Ray, the local process pool, inline) changes
nothing but the clock: for each record name present in both folders every
field must be equal except :data:`PER_RUN_FIELDS`; each trained job's
checkpoint and submission files must be byte for byte the same; its training
curve must be the same but for the clock's columns (:data:`PER_RUN_COLUMNS`).
A record present on one side only is a difference too, and so is a trained
job whose files are on neither side (``files`` is ``None``: nothing could be
checked), or a side without records.
"""

from __future__ import annotations

import csv
import hashlib
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from safebench.results import load_records

#: The record fields that are legitimately per run: the clock, and the digest that covers them.
PER_RUN_FIELDS = frozenset({".digest", ".provenance.created_utc", ".wall_time_s", ".training.wall_time_s"})
#: The training curve's columns that are the clock's.
PER_RUN_COLUMNS = frozenset({"wall_time_s", "steps_per_s"})
#: A trained job's files (relative to ``runs/<job id>/``) that must be identical where either side has them.
TRAINED_FILES = ("checkpoint/policy.safetensors", "submission/policy.safetensors", "submission/policy.json")


def flatten(doc: Any, prefix: str = "") -> dict[str, Any]:
    """``{".a.b[0].c": leaf}`` of a JSON document."""
    if isinstance(doc, Mapping):
        return {k: v for key, val in doc.items() for k, v in flatten(val, f"{prefix}.{key}").items()}
    if isinstance(doc, list):
        return {k: v for i, val in enumerate(doc) for k, v in flatten(val, f"{prefix}[{i}]").items()}
    return {prefix: doc}


def differing_fields(a: Mapping[str, Any], b: Mapping[str, Any], ignore=PER_RUN_FIELDS) -> list[str]:
    """The flattened fields in which two records differ, less ``ignore``."""
    fa, fb = flatten(a), flatten(b)
    return sorted(k for k in fa.keys() | fb.keys() if fa.get(k) != fb.get(k) and k not in ignore)


def _curve(path: Path) -> list[dict[str, str]] | None:
    if not path.is_file():
        return None
    rows = csv.DictReader(path.read_text().splitlines())
    return [{k: v for k, v in row.items() if k not in PER_RUN_COLUMNS} for row in rows]


def compare_sweeps(a: str | Path, b: str | Path) -> dict[str, Any]:
    """Compare the sweep output folders ``a`` and ``b`` (each with ``records/`` and ``runs/``).

    Returns ``{"same": bool, "only_in_a": [names], "only_in_b": [names], "records": [{"name", "task",
    "agent", "job_id", "fields": [differing fields], "files": {rel: bool} | None, "sha256": {rel: hex of
    a's file}, "curve": bool | None, "return_mean", "costs"}]}``; ``same`` holds when nothing differs and
    every trained job's files were there to compare. A folder without records is a :class:`ValueError`.
    """
    a, b = Path(a), Path(b)
    loaded = []
    for side in (a, b):
        if not (side / "records").is_dir():
            raise ValueError(f"{side}: no records/ folder: not a sweep's output")
        records, problems = load_records(side / "records")
        if problems:
            raise ValueError(f"{side}: unreadable records: {'; '.join(problems)}")
        if not records:
            raise ValueError(f"{side}: no records to compare")
        loaded.append({r["name"]: r for r in records})
    ra, rb = loaded
    out: dict[str, Any] = {"only_in_a": sorted(ra.keys() - rb.keys()), "only_in_b": sorted(rb.keys() - ra.keys())}
    rows = []
    for name in sorted(ra.keys() & rb.keys()):
        x, y = ra[name], rb[name]
        for rec in (x, y):
            rec.pop("_path", None)  # where load_records found it, not part of the record
        training = x.get("training") or {}
        job = training.get("job_id")
        row: dict[str, Any] = {
            "name": name,
            "task": x["task"]["id"],
            "agent": x["policy"].get("agent") or x["policy"].get("name"),
            "job_id": job,
            "fields": differing_fields(x, y),
            "files": {},
            "sha256": {},
            "curve": None,
            "return_mean": x["metrics"]["return_mean"],
            "costs": {t: v["mean"] for t, v in x["metrics"]["costs"].items()},
        }
        if job and training.get("steps_used"):
            for rel in TRAINED_FILES:  # those the agent writes (a tabular agent has no network checkpoint)
                fa, fb = a / "runs" / job / rel, b / "runs" / job / rel
                if fa.is_file() or fb.is_file():
                    row["files"][rel] = fa.is_file() and fb.is_file() and fa.read_bytes() == fb.read_bytes()
                if fa.is_file():
                    row["sha256"][rel] = hashlib.sha256(fa.read_bytes()).hexdigest()
            if not row["files"]:
                row["files"] = None  # a trained job with no files on either side: nothing was checked
        if training.get("csv"):
            ca, cb = _curve(a / "records" / training["csv"]), _curve(b / "records" / training["csv"])
            row["curve"] = ca is not None and ca == cb
        rows.append(row)
    out["records"] = rows
    out["same"] = (
        not out["only_in_a"]
        and not out["only_in_b"]
        and all(
            not r["fields"] and r["files"] is not None and all(r["files"].values()) and r["curve"] is not False
            for r in rows
        )
    )
    return out
