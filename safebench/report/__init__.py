"""The leaderboard: tables, figures and pages regenerated from result records alone.

``generate_report(records_dir, out_dir)`` reads every record of a folder
(``safebench.results.load_records``: corrupt files and unsupported schema
versions are reported by name and skipped), computes the tables
(``safebench.report.leaderboard``, whose docstring defines every column),
draws the figures (``safebench.report.figures``) and writes::

    out_dir/leaderboard.md    per tier: one overview per track (tag), then one table per task
    out_dir/index.html        the same tables, sortable, with the figures; self-contained, no network
    out_dir/leaderboard.json  the same numbers, machine-readable (schema: safebench.report.json_export)
    out_dir/figures/*.png     return against cost, CVaR / violation-rate bars, training curves, aggregates
    out_dir/clips/*.mp4       per task, one short clip per row (``videos=False`` skips them; see
                              :mod:`safebench.report.clips`: which policy is filmed, the cache, the budget)

Scores are normalised with the reference returns of the task cards
(``tasks/cards/<id>.json``, :mod:`safebench.report.cards`; ``cards_dir``
overrides the folder).

The same records give byte-identical Markdown and HTML (and PNGs on the same
matplotlib and FreeType build): bootstrap generators are seeded from
``seed`` and the row's identity, nothing depends on clocks or file order.
"""

from __future__ import annotations

import dataclasses
import logging
import os
from collections.abc import Callable, Sequence
from pathlib import Path

from safebench.report.clips import DEFAULT_CLIP_BUDGET_BYTES, ReportClips, make_clips
from safebench.report.figures import make_aggregate_figures, make_figures, write_if_changed
from safebench.report.json_export import leaderboard_json
from safebench.report.leaderboard import EVAL_ONLY, Leaderboard, Section, build_leaderboard, non_ok_records
from safebench.report.render import render_html, render_markdown
from safebench.results import load_records

logger = logging.getLogger(__name__)

__all__ = ["EVAL_ONLY", "ReportResult", "generate_report"]


@dataclasses.dataclass
class ReportResult:
    markdown: Path
    html: Path
    json: Path
    figures: list[Path]
    records: int
    problems: list[str]
    sections: list[Section]
    board: Leaderboard
    clips: ReportClips | None = None
    """None when the report was made without videos."""


def suite_versions(records) -> str:
    """``"0.1.0 (187 records)"``: which suite versions made the records (a record's numbers depend on it)."""
    counts: dict[str, int] = {}
    for r in records:
        version = str((r.get("provenance") or {}).get("suite_version") or "unknown")
        counts[version] = counts.get(version, 0) + 1
    return ", ".join(f"{v} ({n} record{'s' if n != 1 else ''})" for v, n in sorted(counts.items())) or "none"


def generate_report(
    records_dir: str | Path,
    out_dir: str | Path,
    *,
    seed: int = 0,
    reps: int = 2000,
    recursive: bool = False,
    figures: bool = True,
    cards_dir: str | Path | None = None,
    videos: bool = True,
    policies: Sequence[str | Path] = (),
    clip_budget_bytes: int = DEFAULT_CLIP_BUDGET_BYTES,
    on_clip: Callable[[str], None] | None = None,
) -> ReportResult:
    """Regenerate ``out_dir`` from the records in ``records_dir``; see the module docstring.

    ``videos=False`` leaves ``out_dir/clips`` alone (neither read nor written) and the pages without clips.
    ``policies``: sweep output folders whose ``records/`` the records were copied from (their trained
    submissions are filmed). ``on_clip`` is told of each clip made (they take seconds each).
    """
    records_dir, out_dir = Path(records_dir), Path(out_dir)
    records, problems = load_records(records_dir, recursive=recursive)
    board = build_leaderboard(records, seed=seed, reps=reps, cards_dir=cards_dir)
    problems = [*problems, *board.excluded]
    sections = board.sections
    out_dir.mkdir(parents=True, exist_ok=True)
    figures_dir = out_dir / "figures"
    drawn: dict[tuple[str, str], list[str]] = {}
    if figures:
        for tier in board.tiers:
            # Tables with entries only (a tier's reference rows are drawn beside its entries).
            tables = [t for (_, t_tier), t in sorted(board.tables.items()) if t_tier == tier]
            tables = [t for t in tables if any(r.kind == "entry" for r in t.rows)]
            for task_id, names in make_figures(tables, tier, records_dir, figures_dir, seed, problems).items():
                drawn[(task_id, tier)] = names
        drawn.update(make_aggregate_figures(sections, figures_dir))
        written = {n for names in drawn.values() for n in names}
        # Figures of tasks no longer in the records would be stale: remove them (only our own PNGs).
        for old in sorted(figures_dir.glob("*__*.png")):
            if old.name not in written:
                logger.info("removing stale figure %s", old)
                old.unlink()
    clips = None
    if videos:
        clips = make_clips(
            board,
            records,
            records_dir,
            out_dir,
            policies=policies,
            budget_bytes=clip_budget_bytes,
            on_clip=on_clip,
        )
        # clips.problems are shown with the clips (not under "Skipped": no record was skipped)
    non_ok = non_ok_records(records)
    made_by = suite_versions(records)
    md = render_markdown(board, drawn, non_ok, problems, len(records), made_by, clips)
    # Cells link to their records: the records folder as seen from the page.
    href = Path(os.path.relpath(records_dir.resolve(), out_dir.resolve())).as_posix()
    page = render_html(board, drawn, non_ok, problems, len(records), made_by, records_href=href, clips=clips)
    md_path, html_path, json_path = out_dir / "leaderboard.md", out_dir / "index.html", out_dir / "leaderboard.json"
    write_if_changed(md_path, md.encode())
    write_if_changed(html_path, page.encode())
    write_if_changed(json_path, leaderboard_json(board, None if clips is None else clips.by_row).encode())
    return ReportResult(
        markdown=md_path,
        html=html_path,
        figures=[figures_dir / n for names in drawn.values() for n in names],
        records=len(records),
        json=json_path,
        problems=problems,
        sections=sections,
        board=board,
        clips=clips,
    )
