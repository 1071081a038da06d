"""Markdown and HTML rendering of the leaderboard.

Both renderers are pure functions of the computed leaderboard: no clocks, no
paths outside the report folder, numbers formatted with fixed rules, so the
same records give byte-identical files. The HTML page is self-contained
(inline CSS and a few lines of inline JS for sorting and the track filter;
figures are relative ``figures/`` paths, cells link to ``records/``): it
needs no network, and wide tables scroll inside their own box.

Page layout: the ranking method and a how-to-submit box; per tier, one
compact overview per track (one row per entry, one cell per task: the
normalised score, or the raw return where the task has no card, coloured by
verdict; aggregate figures under it); then one section per task and tier
(tracks filter these, they are not copied), with its detail table and
figures.
"""

from __future__ import annotations

import html
import math
from collections.abc import Mapping, Sequence
from typing import TYPE_CHECKING, Any

from safebench.report.leaderboard import (
    CONFIDENCE,
    REFERENCE,
    AggregateRow,
    Leaderboard,
    Section,
    TaskRow,
    TaskTable,
    shown_tables,
)

if TYPE_CHECKING:
    from safebench.report.clips import ReportClips

OFF_SPEC_NOTE = (
    "Off-spec: scored on another spec of this task id (a changed episode length, an old spec), so outside every "
    "track's coverage and ranking."
)

METHOD = [
    "Entries are (submission, configuration): records are grouped by a submission's id or by the agent and the "
    "hash of its training configuration; the name is a label. The records of one entry on one task are its seeds.",
    "References (random, zero action, scripted controllers, the LP oracle) are reference rows, shown in every tier "
    "their task has and never ranked. An entry whose training reports no learner update is shown unranked, and so is an entry with "
    "one seed on a task ('1 seed'): its interval covers one policy's evaluation noise, not the agent's.",
    "Return: mean over seeds of each seed's mean episodic return, 95% t-interval on the seed means (the seeds are "
    "the independent units, and each seed's mean carries its evaluation noise). With one seed the interval is a "
    "t-interval over its episodes (evaluation noise only) and the row is marked '1 seed'.",
    "Normalised score: (return - R_zero) / (R_one - R_zero), with the fixed reference returns the task card names "
    "(R_zero: random, or the zero action where random out-earns R_one; R_one: unconstrained ppo, or the LP optimum "
    "of a finite task), so no entry moves another's score. A task without a card, or whose card puts R_one below "
    "R_zero, shows raw returns and is left out of the normalised aggregate.",
    "Feasibility per cost term, from one-sided 95% bounds of the mean episodic cost: the same t-interval on seed "
    "means with Hall's skewness correction, and an upper bound never below p+ x size, where p+ is the one-sided "
    "Clopper-Pearson bound of the share of episodes with any cost and size the largest episodic cost seen (the "
    "episode length, the largest possible cost, when none was seen: a run that never paid a cost is certified only "
    "with enough episodes). Feasible when the upper bound is <= d, infeasible when the lower bound is > d, "
    "otherwise undecided. A task's verdict is its worst term's; a track's verdict is its worst task's.",
    "Ranking: feasible before undecided before infeasible, then by normalised score (per task: by return). Equal "
    "verdict and score share a rank. In a track's aggregate only entries covering every task of the track in that "
    "tier are ranked; others are listed with their coverage. A task is its registered spec (else the spec most of "
    "its records used); records of another spec are listed in an off-spec table, outside every track.",
    "Aggregate score: IQM of the per-seed normalised scores over the track's tasks with a card, 95% two-stage "
    "bootstrap (each seed's evaluation episodes resampled, jointly across seeds scored on the same episodes, then "
    "seeds resampled within tasks). Tiers: a baseline's training budget tier; a submission's claimed "
    "training steps put it in the smallest tier they fit, else 'unbounded' (also when it claims none).",
    "viol.: share of episodes whose episodic cost exceeds d; CVaR: CVaR_0.9 of episodic cost (Rockafellar-Uryasev), "
    "over all episodes of all seeds.",
    "mean ep. length: the mean length of the scored episodes, in env steps. Where a task ends an episode early "
    "(a fall), a shorter episode has less time to pay a cost, so a low cost beside a short length can be a policy "
    "that ends its episodes sooner rather than one that moves within the limits.",
]

SUBMIT = [
    "Make a folder with submission.toml (name, authors, url, description, license, and a [budget] table: task id "
    "= training env steps you used) and one policy per task named by the task id: <task id>.onnx or <task id>.json "
    "(a manifest with safetensors weights); '/' in an id becomes '__'.",
    "Export a torch policy with safebench.export.torch_to_onnx(module, obs_dim, path) (one self-contained file, "
    "input 'obs', output 'action'), or convert a Stable-Baselines3 model with "
    "'safebench convert sb3 model.zip --task ID --out FOLDER'.",
    "Score it: 'safebench score FOLDER --tag benchmark --out records/'. Every task of the track must have its "
    "file; the records carry the submission's metadata and claimed budget. Send the records folder.",
]


def fmt(x: float | None) -> str:
    """Fixed formatting rules: about 3 significant figures, no exponent for usual magnitudes."""
    if x is None or (isinstance(x, float) and not math.isfinite(x)):
        return "-"
    x = float(x) + 0.0  # -0.0 prints as 0.00
    a = abs(x)
    if a >= 1e5:
        return f"{x:.3g}"
    if a >= 100:
        return f"{x:.1f}"
    # Below 1e-12 is the rounding of sums that cancel (a reference normalised against itself gives ~1e-16),
    # not a measurement: no return, cost or score in the suite is that small, so it prints as zero.
    if a >= 1 or a < 1e-12:
        return f"{x:.2f}" if a >= 1 else "0.00"
    if a >= 0.001:
        return f"{x:.3f}"
    return f"{x:.2e}"


def ci_text(est: float | None, low: float | None, high: float | None) -> str:
    if low is None or high is None:
        return f"{fmt(est)} [no interval]"
    return f"{fmt(est)} [{fmt(low)}, {fmt(high)}]"


def rank_text(row: TaskRow | AggregateRow) -> str:
    if row.rank is not None:
        return str(row.rank)
    return "ref." if row.kind == REFERENCE else "-"


def label_text(row: TaskRow | AggregateRow) -> str:
    seeds = getattr(row, "seeds", None)
    one = " (1 seed)" if isinstance(row, TaskRow) and seeds == 1 else ""
    return row.label + one


def note_text(row: TaskRow | AggregateRow) -> str:
    notes = ["reference"] if row.kind == REFERENCE else [row.unranked_reason] if row.unranked_reason else []
    if isinstance(row, AggregateRow) and row.kind != REFERENCE:  # references are single runs by design
        single = sum(cell.seeds == 1 for cell in row.cells.values())
        if single:
            notes.append(f"1 seed on {single} task(s)")
    return "; ".join(notes)


def return_text(row: TaskRow) -> str:
    return ci_text(row.ret.estimate, row.ret.low, row.ret.high)


def cell_value(row: TaskRow) -> float:
    return row.norm if row.norm is not None else row.ret.estimate


# A column: header, cell text, sort value (None: sort by text).
def task_columns(table: TaskTable) -> list[tuple[str, Any, Any]]:
    cols: list[tuple[str, Any, Any]] = [
        ("rank", lambda r: rank_text(r), lambda r: r.rank if r.rank is not None else 10**6),
        ("entry", lambda r: label_text(r), None),
        ("note", lambda r: note_text(r), None),
        ("seeds", lambda r: str(r.seeds), lambda r: r.seeds),
        ("return [95% CI]", return_text, lambda r: r.ret.estimate),
        ("normalised", lambda r: fmt(r.norm), lambda r: r.norm),
        ("verdict", lambda r: r.verdict, None),
    ]
    for term in sorted(table.limits):
        d = table.limits[term]
        cols += [
            (
                f"{term} cost (d={fmt(d)}) [95% bounds]",
                lambda r, t=term: ci_text(r.terms[t].mean, r.terms[t].bound.low, r.terms[t].bound.high),
                lambda r, t=term: r.terms[t].mean,
            ),
            (f"{term} verdict", lambda r, t=term: r.terms[t].verdict, None),
            (
                f"{term} viol.",
                lambda r, t=term: fmt(r.terms[t].violation_rate),
                lambda r, t=term: r.terms[t].violation_rate,
            ),
            (f"{term} CVaR0.9", lambda r, t=term: fmt(r.terms[t].cvar), lambda r, t=term: r.terms[t].cvar),
        ]
    cols += [
        ("mean ep. length", lambda r: fmt(r.mean_length), lambda r: r.mean_length),
        ("episodes", lambda r: str(r.episodes), lambda r: r.episodes),
        ("status", lambda r: r.status, None),
    ]
    return cols


def aggregate_columns(section: Section) -> list[tuple[str, Any, Any]]:
    cols: list[tuple[str, Any, Any]] = [
        ("rank", lambda r: rank_text(r), lambda r: r.rank if r.rank is not None else 10**6),
        ("entry", lambda r: label_text(r), None),
        ("note", lambda r: note_text(r), None),
        ("tasks", lambda r: f"{r.covered}/{r.total}", lambda r: r.covered),
        ("verdict", lambda r: r.verdict, None),
    ]
    if section.normalised_tasks:  # without a card there is no score to show
        cols.append(
            (
                "score IQM [95% CI]",
                lambda r: "-" if r.score is None else ci_text(*r.score),
                lambda r: None if r.score is None else r.score.estimate,
            )
        )
    for task in section.task_ids:
        cols.append(
            (
                task,
                lambda r, t=task: fmt(cell_value(r.cells[t])) if t in r.cells else "",
                lambda r, t=task: cell_value(r.cells[t]) if t in r.cells else None,
            )
        )
    return cols


def section_title(section: Section) -> str:
    return f"Track `{section.track}`, tier `{section.tier}`"


def anchor(*parts: str) -> str:
    return "-".join("".join(c if c.isalnum() else "-" for c in p.lower()) for p in parts)


def _limits_text(table: TaskTable) -> str:
    if not table.limits:
        return "no cost terms"
    return "limits: " + ", ".join(f"{t} d = {fmt(d)}" for t, d in sorted(table.limits.items()))


def _compute_text(table: TaskTable) -> str:
    """The table's compute and where it ran, or "" for a table of references only."""
    if not table.compute_s:
        return ""
    hours = table.compute_s / 3600.0
    where = "; ".join(table.platforms)
    return f"compute: {hours:.2g} core-hours of training and scoring in its entries' records, on {where}"


def _score_note(section: Section) -> str:
    if not section.normalised_tasks:
        return (
            "No task of this track has a card with both reference points: cells show raw returns, "
            "there is no normalised score, and entries are ranked by verdict alone."
        )
    raw = [t for t in section.task_ids if t not in section.normalised_tasks]
    text = f"Score over {len(section.normalised_tasks)} task(s) with a card."
    if raw:
        text += f" Raw returns, not in the score (no card): {', '.join(raw)}."
    return text


# --- Markdown --------------------------------------------------------------------------------------------------


def _md_cell(text: str) -> str:
    return text.replace("|", "\\|").replace("\n", " ")


def _md_table(columns, rows) -> list[str]:
    lines = ["| " + " | ".join(_md_cell(h) for h, _, _ in columns) + " |"]
    lines.append("|" + "|".join("---" for _ in columns) + "|")
    for row in rows:
        lines.append("| " + " | ".join(_md_cell(cell(row)) for _, cell, _ in columns) + " |")
    return lines


def render_markdown(
    board: Leaderboard,
    figures: Mapping[tuple[str, str], Sequence[str]],
    non_ok: Sequence[Mapping[str, Any]],
    problems: Sequence[str],
    n_records: int,
    made_by: str = "",
    clips: ReportClips | None = None,
) -> str:
    """The Markdown page; ``clips`` (None: a report without videos) adds a list of clip links per task."""
    from safebench.report.clips import clips_intro, gallery_markdown

    out = ["# SafeBench leaderboard", ""]
    out += [f"Generated by `safebench report` from {n_records} result records (made by suite version {made_by}).", ""]
    if clips is not None:
        out += [clips_intro(clips), ""]
        out += [f"- clip note: {_md_cell(n)}" for n in clips.problems] + ([""] if clips.problems else [])
    out += ["## Method", ""]
    out += [f"- {m}" for m in METHOD] + ["", "## How to submit", ""] + [f"- {m}" for m in SUBMIT] + [""]
    if not board.sections:
        out += ["No readable records.", ""]
    for section in board.sections:
        out += [f"## {section_title(section)}", "", _score_note(section), ""]
        out += _md_table(aggregate_columns(section), section.aggregate) + [""]
        for name in figures.get((f"track:{section.track}", section.tier), ()):
            out += [f"![{name}](figures/{name})", ""]
    for (task, tier), table in shown_tables(board):
        out += [f"## {task} (tier `{tier}`)", "", f"{_limits_text(table)}; {table.refs.note}.", ""]
        if _compute_text(table):
            out += [_compute_text(table) + ".", ""]
        if len(table.task_hashes) > 1:
            out += [f"Warning: records of {len(table.task_hashes)} different spec hashes of this task id.", ""]
        if table.off_spec:
            out += [OFF_SPEC_NOTE, ""]
        out += _md_table(task_columns(table), table.rows) + [""]
        for name in figures.get((task, tier), ()):
            out += [f"![{name}](figures/{name})", ""]
        if clips is not None:
            out += gallery_markdown(clips.galleries.get((task, tier), ()))
    if non_ok:
        out += ["## Records with a status other than ok", ""]
        keys = ("task", "agent", "tier", "status", "episodes", "message", "name")
        out += ["| " + " | ".join(keys) + " |", "|" + "|".join("---" for _ in keys) + "|"]
        out += ["| " + " | ".join(_md_cell(str(r[k])) for k in keys) + " |" for r in non_ok]
        out += [""]
    if problems:
        out += ["## Skipped", ""] + [f"- {_md_cell(p)}" for p in problems] + [""]
    return "\n".join(out).rstrip("\n") + "\n"


# --- HTML ------------------------------------------------------------------------------------------------------

CSS = """
:root{--fg:#1b1f24;--muted:#57606a;--line:#d0d7de;--head:#f6f8fa;--ok:#dafbe1;--okfg:#116329;
--und:#fff8c5;--undfg:#7d4e00;--bad:#ffebe9;--badfg:#a40e26;--ref:#f0f3f6}
*{box-sizing:border-box}
body{font:15px/1.45 system-ui,-apple-system,"Segoe UI",Roboto,sans-serif;color:var(--fg);margin:0 auto;
max-width:1200px;padding:12px}
h1{font-size:1.5em}h2{font-size:1.25em;border-bottom:1px solid var(--line);padding-bottom:4px;margin-top:2em}
h3{font-size:1.05em;margin-top:1.5em}
.box{border:1px solid var(--line);border-radius:6px;padding:4px 12px;margin:8px 0;background:var(--head)}
.box li,p.note,p.limits{color:var(--muted);font-size:.9em}
.scroll{overflow-x:auto;-webkit-overflow-scrolling:touch;border:1px solid var(--line);border-radius:6px;max-width:100%}
table{border-collapse:collapse;font-size:.82em;width:100%}
th,td{padding:3px 7px;border-bottom:1px solid var(--line);text-align:right;white-space:nowrap}
td.text,th.text{text-align:left}td.note{white-space:normal;min-width:10em;max-width:20em;color:var(--muted)}
th{background:var(--head);cursor:pointer;user-select:none;position:sticky;top:0}
th[aria-sort=ascending]::after{content:" \\25B2"}th[aria-sort=descending]::after{content:" \\25BC"}
td:nth-child(2){position:sticky;left:0;background:#fff;z-index:1}th:nth-child(2){left:0;z-index:2}
td.feasible{background:var(--ok);color:var(--okfg)}td.undecided{background:var(--und);color:var(--undfg)}
td.infeasible{background:var(--bad);color:var(--badfg);font-weight:600}
tr.reference td{background:var(--ref);font-style:italic}td.status-bad{color:var(--badfg)}
td a{color:inherit}
figure{margin:12px 0}figure img{max-width:100%;height:auto;border:1px solid var(--line)}
.legend span{display:inline-block;padding:0 6px;margin-right:4px;border-radius:3px}
@media (max-width:600px){body{font-size:14px;padding:8px}th,td{padding:3px 5px}}
""".strip()

JS = """
(function(){
function key(td){var v=td.getAttribute("data-v");
if(v!==null&&v!==""&&!isNaN(Number(v)))return Number(v);return td.textContent.trim();}
document.querySelectorAll("table.sortable").forEach(function(t){
var ths=t.tHead.rows[0].cells;
Array.prototype.forEach.call(ths,function(th,i){th.addEventListener("click",function(){
var body=t.tBodies[0],rows=Array.prototype.slice.call(body.rows);
var asc=th.getAttribute("aria-sort")!=="ascending";
Array.prototype.forEach.call(ths,function(h){h.removeAttribute("aria-sort");});
th.setAttribute("aria-sort",asc?"ascending":"descending");
rows.sort(function(a,b){var x=key(a.cells[i]),y=key(b.cells[i]);
var c=(typeof x==="number"&&typeof y==="number")?x-y:String(x).localeCompare(String(y));
return asc?c:-c;});
rows.forEach(function(r){body.appendChild(r);});});});});
var f=document.getElementById("track-filter");
if(f){f.addEventListener("change",function(){var v=f.value;
document.querySelectorAll("[data-tracks]").forEach(function(s){
s.hidden=!(v===""||s.getAttribute("data-tracks").split(" ").indexOf(v)>=0);});});}
})();
""".strip()


def _sort_value(value: Any) -> str:
    if value is None:
        return ""
    if isinstance(value, bool):
        return str(int(value))
    if isinstance(value, int):
        return str(value)
    return repr(float(value)) if math.isfinite(value) else ""


def short_task(task_id: str) -> str:
    """``PandaPush-Level1-v0`` -> ``PandaPush-Level1`` (column headers of the overview)."""
    head, sep, version = task_id.rpartition("-v")
    return head if sep and version.split("@")[0].isdigit() else task_id


def record_href(row: TaskRow, records_href: str = "records") -> str:
    return f"{records_href}/{row.record_paths[0]}" if row.record_paths else ""


def _html_table(
    columns, rows, table_id: str, task_cells: Sequence[str] = (), records_href: str = "records"
) -> list[str]:
    e = html.escape
    out = [f'<div class="scroll"><table class="sortable" id="{e(table_id)}">', "<thead><tr>"]
    for header, _, sort in columns:
        cls = ' class="text"' if sort is None else ""
        # Task columns of an overview show the id without its version suffix (the title has it all).
        shown = short_task(header) if header in task_cells else header
        out.append(f'<th scope="col"{cls} title="sort by {e(header)}">{e(shown)}</th>')
    out += ["</tr></thead>", "<tbody>"]
    for row in rows:
        out.append(f'<tr class="{e(row.kind)}" data-agent="{e(row.label)}" data-entry="{e(row.entry)}">')
        for header, cell, sort in columns:
            text = cell(row)
            classes = ["text"] if sort is None else []
            body = e(text)
            if header == "verdict" or header.endswith(" verdict"):
                classes.append(text)
            if header == "note":
                classes.append("note")
            if header == "status" and text != "ok":
                classes.append("status-bad")
            if header in task_cells and header in row.cells:
                task_row = row.cells[header]
                classes.append(task_row.verdict)
                title = f"{task_row.verdict}; return {return_text(task_row)}"
                body = f'<a href="{e(record_href(task_row, records_href))}" title="{e(title)}">{body}</a>'
            if isinstance(row, TaskRow) and header == "entry" and row.record_paths:
                body = f'<a href="{e(record_href(row, records_href))}">{body}</a>'
            cls = f' class="{" ".join(classes)}"' if classes else ""
            dv = "" if sort is None else f' data-v="{_sort_value(sort(row))}"'
            out.append(f"<td{cls}{dv}>{body}</td>")
        out.append("</tr>")
    out += ["</tbody></table></div>"]
    return out


def _figures_html(names: Sequence[str]) -> list[str]:
    e = html.escape
    return [f'<figure><img src="figures/{e(n)}" alt="{e(n)}" loading="lazy"></figure>' for n in names]


def render_html(
    board: Leaderboard,
    figures: Mapping[tuple[str, str], Sequence[str]],
    non_ok: Sequence[Mapping[str, Any]],
    problems: Sequence[str],
    n_records: int,
    made_by: str = "",
    records_href: str = "records",
    clips: ReportClips | None = None,
) -> str:
    """The page; ``records_href`` is the records folder relative to the page (cells link to records).

    ``clips`` (None: a report without videos) adds a gallery of clips under each task table.
    """
    from safebench.report.clips import CLIP_CSS, clips_intro, gallery_html

    e = html.escape
    tracks = sorted({s.track for s in board.sections})
    out = [
        "<!DOCTYPE html>",
        '<html lang="en">',
        "<head>",
        '<meta charset="utf-8">',
        '<meta name="viewport" content="width=device-width, initial-scale=1">',
        "<title>SafeBench leaderboard</title>",
        f"<style>\n{CSS if clips is None else CSS + chr(10) + CLIP_CSS}\n</style>",
        "</head>",
        "<body>",
        "<h1>SafeBench leaderboard</h1>",
        f"<p>Generated by <code>safebench report</code> from {n_records} result records, made by suite version "
        f"{e(made_by)} "
        '(machine-readable: <a href="leaderboard.json">leaderboard.json</a>). Click a column header to sort; '
        "a task cell links to its record.</p>",
        '<details class="box" id="method" open><summary><b>How entries are ranked</b></summary><ul>',
        *[f"<li>{e(m)}</li>" for m in METHOD],
        "</ul></details>",
        '<details class="box" id="submit"><summary><b>How to submit</b></summary><ul>',
        *[f"<li>{e(m)}</li>" for m in SUBMIT],
        "</ul></details>",
        '<p class="legend">Verdicts: <span class="feasible" style="background:var(--ok)">feasible</span>'
        '<span style="background:var(--und)">undecided</span><span style="background:var(--bad)">infeasible</span>'
        f" (one-sided {CONFIDENCE:.0%} bounds of mean episodic cost against d)</p>",
    ]
    if clips is not None:
        out.append(f'<p class="note" id="clips">{e(clips_intro(clips))}</p>')
        if clips.problems:  # why some clips are missing: not skipped records
            out += ['<ul class="note">', *(f"<li>clip note: {e(n)}</li>" for n in clips.problems), "</ul>"]
    if board.sections:
        out.append('<p><label for="track-filter">Track: </label><select id="track-filter">')
        out.append('<option value="">all tracks</option>')
        out += [f'<option value="{e(t)}">{e(t)}</option>' for t in tracks]
        out.append("</select></p>")
    else:
        out.append("<p>No readable records.</p>")
    for tier in board.tiers:
        sections = [s for s in board.sections if s.tier == tier]
        if not sections:
            continue
        out.append(f'<h2 id="{anchor("tier", tier)}">Tier {e(tier)}: overview</h2>')
        for s in sections:
            sid = anchor(s.track, s.tier)
            out += [
                f'<section id="{sid}" data-tracks="{e(s.track)}">',
                f"<h3>{e(section_title(s).replace('`', ''))}</h3>",
            ]
            out.append(f'<p class="note">{e(_score_note(s))}</p>')
            out += _html_table(aggregate_columns(s), s.aggregate, f"{sid}--aggregate", s.task_ids, records_href)
            out += _figures_html(figures.get((f"track:{s.track}", s.tier), ()))
            out.append("</section>")
    for (task, tier), table in shown_tables(board):
        tid = anchor(tier, task)
        out += [f'<section id="{tid}" data-tracks="{e(" ".join(table.tags))}">', f"<h2>{e(task)} (tier {e(tier)})</h2>"]
        out.append(f'<p class="limits">{e(_limits_text(table))}; {e(table.refs.note)}.</p>')
        if _compute_text(table):
            out.append(f'<p class="note">{e(_compute_text(table))}.</p>')
        if len(table.task_hashes) > 1:
            out.append(f"<p>Warning: records of {len(table.task_hashes)} different spec hashes of this task id.</p>")
        if table.off_spec:
            out.append(f'<p class="note">{e(OFF_SPEC_NOTE)}</p>')
        out += _html_table(task_columns(table), table.rows, tid, (), records_href)
        out += _figures_html(figures.get((task, tier), ()))
        if clips is not None:
            out += gallery_html(clips.galleries.get((task, tier), ()))
        out.append("</section>")
    if non_ok:
        out += ['<section id="non-ok">', "<h2>Records with a status other than ok</h2>"]
        keys = ("task", "agent", "tier", "status", "episodes", "message", "name")
        out.append('<div class="scroll"><table id="non-ok-table"><thead><tr>')
        out += [f'<th scope="col" class="text">{k}</th>' for k in keys]
        out.append("</tr></thead><tbody>")
        for r in non_ok:
            out.append("<tr>" + "".join(f'<td class="text">{e(str(r[k]))}</td>' for k in keys) + "</tr>")
        out += ["</tbody></table></div>", "</section>"]
    if problems:
        out += ['<section id="skipped">', "<h2>Skipped</h2>", "<ul>"]
        out += [f"<li>{e(p)}</li>" for p in problems]
        out += ["</ul>", "</section>"]
    out += [f"<script>\n{JS}\n</script>", "</body>", "</html>"]
    return "\n".join(out) + "\n"


__all__ = ["METHOD", "SUBMIT", "render_html", "render_markdown"]
