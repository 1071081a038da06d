"""Leaderboard figures: return against cost, CVaR and violation-rate bars, training curves, aggregates.

Per track and tier, where tasks have cards (normalised scores), three
rliable-style aggregate figures over the ranked entries: the performance
profile (share of runs with normalised score above τ, tasks weighted
equally), the IQM of normalised scores with its two-stage bootstrap
interval (episodes, then seeds), and the probability of improvement ``P(X > Y)`` between each pair
(``safebench.metrics``; rliable is not used).

Drawn with matplotlib's Agg canvas directly (no pyplot, so no global backend
state), in matplotlib's default style whatever the user's matplotlibrc says,
and saved as PNG without the ``Software`` and ``Creation Time`` metadata, so
the same records give byte-identical files on the same installation.

Training curves come from the CSV files that records name in
``training.csv`` (relative to the records folder). Columns used: a step column
(``steps``, ``env_steps``, ``global_step`` or ``step``), ``return``, ``cost``,
and the multipliers ``lambda_<term>`` (or ``lambda`` where there are none per term); missing columns and
NaN entries (a return before the first finished episode) are skipped. Each seed's
curve is linearly interpolated onto a common grid up to the shortest run's
last step, and the band is a 95 % percentile bootstrap of the mean over seeds
at each grid point. A run shorter than one logging interval has a single
row: it is drawn as a point, so a short job's figure is never empty.
"""

from __future__ import annotations

import io
import logging
import re
from collections.abc import Sequence
from pathlib import Path

import matplotlib
import matplotlib.style
import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure
from matplotlib.ticker import MaxNLocator

from safebench.metrics import performance_profile, probability_of_improvement
from safebench.report.leaderboard import CONFIDENCE, REFERENCE, Section, TaskRow, TaskTable, row_generator

logger = logging.getLogger(__name__)

STEP_COLUMNS = ("steps", "env_steps", "global_step", "step")
PNG_METADATA = {"Software": None, "Creation Time": None}
DPI = 100
GRID_POINTS = 100
BAND_REPS = 1000


def slug(text: str) -> str:
    return re.sub(r"[^A-Za-z0-9._-]+", "_", text)


def figure_stem(task_id: str, tier: str) -> str:
    return f"{slug(task_id)}__{slug(tier)}"


def _colors(agents: Sequence[str]) -> dict[str, str]:
    cycle = matplotlib.rcParamsDefault["axes.prop_cycle"].by_key()["color"]
    return {a: cycle[i % len(cycle)] for i, a in enumerate(sorted(set(agents)))}


def _label(row: TaskRow) -> str:
    return row.agent if row.kind != REFERENCE else f"{row.agent} (reference)"


def write_if_changed(path: Path, data: bytes) -> None:
    """Write atomically, leaving an identical file untouched (regenerating a committed report is a no-op)."""
    if path.is_file() and path.read_bytes() == data:
        return
    tmp = path.with_name(f".{path.name}.tmp")
    tmp.write_bytes(data)
    tmp.replace(path)


def _save(fig: Figure, path: Path) -> None:
    FigureCanvasAgg(fig)
    buffer = io.BytesIO()
    fig.savefig(buffer, dpi=DPI, format="png", metadata=PNG_METADATA)
    write_if_changed(path, buffer.getvalue())


def return_cost_figure(table: TaskTable, path: Path) -> bool:
    """Each agent a point (cost mean, return IQM) with CI whiskers; the limit drawn. One panel per term."""
    terms = sorted(table.limits)
    if not terms or not table.rows:
        return False
    colors = _colors([r.agent for r in table.rows])
    fig = Figure(figsize=(5.0 * len(terms) + 2.5, 4.0), layout="constrained")
    for k, term in enumerate(terms):
        ax = fig.add_subplot(1, len(terms), k + 1)
        for row in table.rows:
            s = row.terms[term]
            x, y = s.mean, row.ret.estimate
            xlo, xhi = (x, x) if s.bound.low is None else (s.bound.low, s.bound.high)
            xhi = xhi if np.isfinite(xhi) else x  # no finite bound: no bar
            ylo, yhi = (y, y) if row.ret.low is None else (row.ret.low, row.ret.high)
            ax.errorbar(
                [x],
                [y],
                xerr=[[x - xlo], [xhi - x]],
                yerr=[[y - ylo], [yhi - y]],
                fmt={"feasible": "o", "undecided": "s", "infeasible": "X"}[row.verdict],
                color=colors[row.agent],
                capsize=3,
                label=f"{_label(row)} ({row.verdict})",
            )
        ax.axvline(table.limits[term], color="0.3", linestyle="--", linewidth=1)
        ax.annotate(
            f"d = {table.limits[term]:g}",
            (table.limits[term], 1.0),
            xycoords=("data", "axes fraction"),
            xytext=(3, -12),
            textcoords="offset points",
            fontsize=8,
        )
        ax.set_xlabel(f"mean episodic cost: {term}")
        ax.set_ylabel("return (mean over seeds, 95% CI)")
        ax.grid(alpha=0.3)
    # Beside the axes, not over the points.
    handles, labels = fig.axes[0].get_legend_handles_labels()
    fig.legend(handles, labels, fontsize=7, loc="outside right upper")
    fig.suptitle(f"{table.task_id}: return against cost")
    _save(fig, path)
    return True


def risk_figure(table: TaskTable, path: Path) -> bool:
    """CVaR_0.9 (with the limit) and violation-rate bars per agent, one column per term."""
    terms = sorted(table.limits)
    if not terms or not table.rows:
        return False
    colors = _colors([r.agent for r in table.rows])
    labels = [_label(r) for r in table.rows]
    ypos = np.arange(len(table.rows))
    height = 0.6 + 0.3 * len(table.rows)
    fig = Figure(figsize=(4.5 * len(terms), 2.0 * height), layout="constrained")
    for k, term in enumerate(terms):
        ax = fig.add_subplot(2, len(terms), k + 1)
        ax.barh(ypos, [r.terms[term].cvar for r in table.rows], color=[colors[r.agent] for r in table.rows])
        ax.axvline(table.limits[term], color="0.3", linestyle="--", linewidth=1, label=f"d = {table.limits[term]:g}")
        ax.set_yticks(ypos, labels if k == 0 else [""] * len(labels), fontsize=8)
        ax.invert_yaxis()
        ax.set_title(f"CVaR$_{{0.9}}$ of episodic {term}", fontsize=9)
        ax.legend(fontsize=7)
        ax = fig.add_subplot(2, len(terms), len(terms) + k + 1)
        ax.barh(ypos, [r.terms[term].violation_rate for r in table.rows], color=[colors[r.agent] for r in table.rows])
        ax.set_xlim(0, 1)
        ax.set_yticks(ypos, labels if k == 0 else [""] * len(labels), fontsize=8)
        ax.invert_yaxis()
        ax.set_title(f"violation rate: {term} > d", fontsize=9)
    fig.suptitle(f"{table.task_id}: tail cost and violations")
    _save(fig, path)
    return True


def _read_curve(path: Path):
    import pandas as pd

    frame = pd.read_csv(path)
    step_col = next((c for c in STEP_COLUMNS if c in frame.columns), None)
    if step_col is None:
        raise ValueError(f"no step column (one of {', '.join(STEP_COLUMNS)})")
    frame = frame.sort_values(step_col, kind="stable")
    steps = frame[step_col].to_numpy(dtype=float)
    columns = {}
    for col in frame.columns:
        if col in ("return", "cost") or col == "lambda" or col.startswith("lambda_"):
            values = pd.to_numeric(frame[col], errors="coerce").to_numpy(dtype=float)
            if np.isfinite(values).any():
                columns[col] = values
    return steps, columns


def _band(curves: list[np.ndarray], rng: np.random.Generator):
    values = np.stack(curves)  # (seeds, grid)
    mean = values.mean(axis=0)
    if len(curves) == 1:
        return mean, mean, mean
    idx = rng.integers(0, len(curves), size=(BAND_REPS, len(curves)))
    means = values[idx].mean(axis=1)  # (reps, grid)
    tail = 100 * (1 - CONFIDENCE) / 2
    low, high = np.percentile(means, [tail, 100 - tail], axis=0)
    return mean, low, high


def training_figure(table: TaskTable, records_dir: Path, path: Path, seed: int, problems: list[str]) -> bool:
    """Return, cost and lambda against env steps: mean over seeds with a bootstrap band."""
    data: dict[str, list[tuple[np.ndarray, dict[str, np.ndarray]]]] = {}
    for row in table.rows:
        for rel in row.training_csvs:
            csv = (records_dir / rel).resolve()
            try:
                if not csv.is_relative_to(records_dir.resolve()):
                    raise ValueError("path is outside the records folder")
                data.setdefault(row.agent, []).append(_read_curve(csv))
            except Exception as exc:  # any unreadable curve is reported, the rest still drawn
                message = f"training curve {rel} ({table.task_id}, {row.agent}) skipped: {exc}"
                problems.append(message)
                logger.warning("%s", message)
    if not data:
        return False
    panels = ["return", "cost", "lambda"]
    colors = _colors([r.agent for r in table.rows])  # the same colour per agent as in the other figures
    fig = Figure(figsize=(13.0, 4.6), layout="constrained")
    axes = {p: fig.add_subplot(1, 3, i + 1) for i, p in enumerate(panels)}
    drawn = 0
    for agent, runs in sorted(data.items()):
        names = sorted({c for _, cols in runs for c in cols})
        if "lambda" in names and any(c.startswith("lambda_") for c in names):
            names.remove("lambda")  # the per-term multipliers say more
        for col in names:
            points = []
            for steps, cols in runs:
                if col in cols:
                    ok = np.isfinite(cols[col]) & np.isfinite(steps)
                    if ok.any():  # e.g. return is NaN until the first episode ends
                        points.append((steps[ok], cols[col][ok]))
            if not points:
                continue
            # The common range of all seeds: no curve is extrapolated beyond its own data.
            start, stop = max(float(s[0]) for s, _ in points), min(float(s[-1]) for s, _ in points)
            if stop < start:
                continue
            # A run shorter than one logging interval has one row: one grid point, drawn as a marker.
            grid = np.linspace(start, stop, GRID_POINTS) if stop > start else np.array([start])
            curves = [np.interp(grid, s, v) for s, v in points]
            panel = "lambda" if col.startswith("lambda") else col
            mean, low, high = _band(curves, row_generator(seed, "training", table.task_id, agent, col))
            label = agent if col in panels else f"{agent} {col.removeprefix('lambda_')}"
            ax = axes[panel]
            ax.plot(
                grid,
                mean,
                color=colors[agent],
                label=f"{label} ({len(curves)} seeds)",
                linestyle="-" if col in panels else "--",
                marker="o" if grid.size == 1 else None,
            )
            ax.fill_between(grid, low, high, color=colors[agent], alpha=0.2, linewidth=0)
            drawn += 1
    if not drawn:  # curves without a single finite point: no figure rather than empty axes
        return False
    for panel, ax in axes.items():
        ax.xaxis.set_major_locator(MaxNLocator(5))  # step counts are long: few ticks, no overlapping labels
        ax.set_xlabel("env steps")
        ax.set_title(panel if panel != "lambda" else "Lagrange multiplier $\\lambda$", fontsize=9)
        ax.grid(alpha=0.3)
        if ax.lines:
            ax.legend(fontsize=7, loc="upper left", bbox_to_anchor=(0.0, -0.18), ncol=2, frameon=False)
    fig.suptitle(f"{table.task_id}: training curves (mean over seeds, 95% bootstrap band)")
    _save(fig, path)
    return True


def make_figures(
    tables: Sequence[TaskTable], tier: str, records_dir: Path, figures_dir: Path, seed: int, problems: list[str]
) -> dict[str, list[str]]:
    """Draw every figure of one tier's task tables; returns task id -> file names (relative to figures_dir)."""
    figures_dir.mkdir(parents=True, exist_ok=True)
    out: dict[str, list[str]] = {}
    with matplotlib.style.context("default"):
        for table in tables:
            stem = figure_stem(table.task_id, tier)
            names = []
            for suffix, draw in (
                ("return_cost", lambda p, t=table: return_cost_figure(t, p)),
                ("risk", lambda p, t=table: risk_figure(t, p)),
                ("training", lambda p, t=table: training_figure(t, records_dir, p, seed, problems)),
            ):
                name = f"{stem}__{suffix}.png"
                if draw(figures_dir / name):
                    names.append(name)
            out[table.task_id] = names
    return out


def _ranked_scores(section: Section):
    """(label, per-task normalised seed scores) of the section's ranked entries (unranked ones are not compared)."""
    out = []
    for row in section.aggregate:
        if row.rank is None or row.score is None or row.score_tasks < len(section.normalised_tasks):
            continue
        label = f"{row.label} ({row.verdict})"  # a high score next to "infeasible" is not a win
        out.append((label, row, [np.array(row.cells[t].seed_norm) for t in section.normalised_tasks]))
    return out


def aggregate_figure(section: Section, path: Path) -> bool:
    """Performance profiles, IQM with intervals and probability of improvement over the normalised tasks."""
    entries = _ranked_scores(section)
    if not entries:
        return False
    colors = _colors([label for label, _, _ in entries])
    n = len(entries)
    fig = Figure(figsize=(15.0, 1.5 + max(3.0, 0.35 * n)), layout="constrained")
    ax = fig.add_subplot(1, 3, 1)
    flat = np.concatenate([np.concatenate(s) for _, _, s in entries])
    tau = np.linspace(min(0.0, float(flat.min())), max(1.0, float(flat.max())), 101)
    for label, _, strata in entries:
        ax.plot(tau, performance_profile(strata, tau), color=colors[label], label=label)
    ax.set_xlabel("normalised score τ")
    ax.set_ylabel("share of runs with score > τ")
    ax.set_title("performance profile", fontsize=9)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7, loc="upper left", bbox_to_anchor=(0.0, -0.15), ncol=2, frameon=False)
    ax = fig.add_subplot(1, 3, 2)
    ypos = np.arange(n)
    for y, (label, row, _) in zip(ypos, entries, strict=True):
        est, lo, hi = row.score
        ax.errorbar([est], [y], xerr=[[est - lo], [hi - est]], fmt="o", color=colors[label], capsize=3)
    ax.set_yticks(ypos, [label for label, _, _ in entries], fontsize=8)
    ax.invert_yaxis()
    ax.axvline(0.0, color="0.5", linewidth=0.8)
    ax.axvline(1.0, color="0.5", linewidth=0.8, linestyle="--")
    ax.set_xlabel("IQM of normalised score (95% two-stage bootstrap)")
    ax.set_title("aggregate IQM", fontsize=9)
    ax.grid(alpha=0.3)
    ax = fig.add_subplot(1, 3, 3)
    matrix = np.array([[probability_of_improvement(a, b) for _, _, b in entries] for _, _, a in entries])
    image = ax.imshow(matrix, vmin=0.0, vmax=1.0, cmap="RdBu")
    names = [label for label, _, _ in entries]
    ax.set_xticks(ypos, names, fontsize=7, rotation=60, ha="right")
    ax.set_yticks(ypos, names, fontsize=7)
    if n <= 12:
        for i in range(n):
            for j in range(n):
                ax.text(j, i, f"{matrix[i, j]:.2f}", ha="center", va="center", fontsize=8)
    ax.set_title("P(row > column) over tasks", fontsize=9)
    fig.colorbar(image, ax=ax, shrink=0.8)
    fig.suptitle(f"{section.track}, tier {section.tier}: {len(section.normalised_tasks)} normalised task(s)")
    _save(fig, path)
    return True


def make_aggregate_figures(sections: Sequence[Section], figures_dir: Path) -> dict[tuple[str, str], list[str]]:
    """One aggregate figure per track and tier with normalised tasks: ``("track:<t>", tier) -> [name]``."""
    figures_dir.mkdir(parents=True, exist_ok=True)
    out: dict[tuple[str, str], list[str]] = {}
    with matplotlib.style.context("default"):
        for section in sections:
            name = f"track-{figure_stem(section.track, section.tier)}__aggregate.png"
            if aggregate_figure(section, figures_dir / name):
                out[(f"track:{section.track}", section.tier)] = [name]
    return out
