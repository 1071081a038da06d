"""``leaderboard.json``: the leaderboard in machine-readable form, beside ``index.html``.

Schema (``schema_version`` 1; keys sorted, numbers as computed, ``null`` where
a value does not exist)::

    {"schema_version": 1,
     "method": [sentence, ...],
     "tracks": [{"track", "tier", "normalised_tasks": [task id, ...], "tasks": [task id, ...],
                 "entries": [{"label", "entry" (grouping key), "kind": "entry" | "reference",
                              "rank": int | null, "unranked_reason": str | null,
                              "coverage": [covered, total], "verdict",
                              "score": {"value", "low", "high"} | null  (IQM of normalised scores, 95 % CI),
                              "submission": {name, authors, url, description, license, id, ...} | null,
                              "tasks": {task id: {"rank", "verdict", "seeds", "episodes", "mean_length",
                                                  "return": {"value", "low", "high", "method"},
                                                  "normalised": float | null,
                                                  "terms": {term: {"mean", "low", "high", "limit", "verdict",
                                                                   "violation_rate", "cvar"}},
                                                  "records": [record file, relative to records/],
                                                  "clip": clip file relative to the page | null
                                                          (only in a report made with videos)}}}]}]}

Verdicts are ``feasible`` / ``undecided`` / ``infeasible``; a term's ``low``
and ``high`` are its one-sided 95 % bounds (``null`` with a single episode).
"""

from __future__ import annotations

import json
import math
from collections.abc import Mapping
from typing import Any

from safebench.report.leaderboard import Leaderboard, TaskRow
from safebench.report.render import METHOD

SCHEMA_VERSION = 1


def _task(row: TaskRow, clips: Mapping[tuple[str, str, str], str] | None) -> dict[str, Any]:
    out = {
        "rank": row.rank,
        "verdict": row.verdict,
        "seeds": row.seeds,
        "episodes": row.episodes,
        "mean_length": row.mean_length,
        "return": {"value": row.ret.estimate, "low": row.ret.low, "high": row.ret.high, "method": row.ret.method},
        "normalised": row.norm,
        "terms": {
            t: {
                "mean": s.mean,
                "low": s.bound.low,
                # no finite upper bound (no cost seen, episode length unknown): null, as with no bound
                "high": s.bound.high if s.bound.high is not None and math.isfinite(s.bound.high) else None,
                "limit": s.limit,
                "verdict": s.verdict,
                "violation_rate": s.violation_rate,
                "cvar": s.cvar,
            }
            for t, s in sorted(row.terms.items())
        },
        "records": list(row.record_paths),
        "status": row.status,
    }
    if clips is not None:  # a report without videos keeps the schema it had before clips existed
        out["clip"] = clips.get((row.task_id, row.tier, row.entry))
    return out


def leaderboard_json(board: Leaderboard, clips: Mapping[tuple[str, str, str], str] | None = None) -> str:
    """The JSON document; ``clips``: (task key, tier, entry) -> clip path, None for a report without videos."""
    tracks = []
    for s in board.sections:
        entries = []
        for row in s.aggregate:
            entries.append(
                {
                    "label": row.label,
                    "entry": row.entry,
                    "kind": row.kind,
                    "rank": row.rank,
                    "unranked_reason": row.unranked_reason,
                    "coverage": [row.covered, row.total],
                    "verdict": row.verdict,
                    "score": None
                    if row.score is None
                    else {"value": row.score.estimate, "low": row.score.low, "high": row.score.high},
                    "submission": row.submission,
                    "tasks": {t: _task(r, clips) for t, r in sorted(row.cells.items())},
                }
            )
        tracks.append(
            {
                "track": s.track,
                "tier": s.tier,
                "tasks": list(s.task_ids),
                "normalised_tasks": list(s.normalised_tasks),
                "entries": entries,
            }
        )
    doc = {"schema_version": SCHEMA_VERSION, "method": list(METHOD), "tracks": tracks}
    return json.dumps(doc, sort_keys=True, indent=1, allow_nan=False) + "\n"
