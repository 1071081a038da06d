"""Leaderboard tables computed from result records alone: the ranking method.

How records become rows (the page and the README copy this):

* **Entries, not names.** Records are grouped by
  :attr:`safebench.record.Record.entry_key`: a submission bundle's id, or a
  baseline agent with the hash of its training configuration (two runs of
  one agent with different hyper-parameters are two entries). The name is a
  label. The records of one entry on one task in one tier are its seeds.
* **References are rows, not ranks.** Random, zero action, scripted
  controllers and the LP oracle are shown in every tier their task has
  (and beside submissions without a budget), marked
  ``reference``, and never ranked. An entry whose training reports zero
  learner updates is shown unranked, and so is an entry with one seed on a
  task (its interval says nothing of how another training seed would do).
* **Shielded entries apart.** A record of a policy run under a runtime
  shield (``policy.shield``) goes to a table ``shielded/<task>`` and to the
  tracks ``shielded`` and ``shielded/<tag>``: a shield is scored as its own
  track, never ranked together with policies running alone.
* **Tiers.** A baseline's training budget tier; a submission's tier is the
  smallest budget tier of the task whose steps its claimed budget fits,
  else ``unbounded`` (also when it claims none). Tiers are never mixed.
* **Return.** Mean over seeds of each seed's mean episodic return, with a
  two-sided 95 % t-interval on the seed means
  (:func:`safebench.metrics.seed_mean_interval`; one seed: over its episodes,
  evaluation noise only, marked "1 seed").
* **Normalised score.** ``(return - R_zero) / (R_one - R_zero)`` with the
  fixed reference returns the task card names as its zero and one points
  (:mod:`safebench.report.cards`), so one entry never moves another's score.
  A task without a card, or whose one point is below its zero point, keeps
  raw returns and is left out of the normalised aggregate.
* **Feasibility with confidence, per term.** One-sided 95 % bounds of the
  mean episodic cost from the same t-interval on seed means, corrected for
  skewness and floored for sparse costs (``cost_cap`` of
  :func:`safebench.metrics.seed_mean_interval`): *feasible* when
  the upper bound is ≤ d, *infeasible* when the lower bound is > d, else
  *undecided* (:func:`safebench.metrics.verdict`). A task's verdict is its
  worst term's; an aggregate verdict is its worst task's.
* **Ranking.** Feasible before undecided before infeasible, then by
  normalised score (per task: by return), descending. Equal verdict and
  score share a rank (1, 1, 3). In a track's aggregate only entries covering
  every task of the track (in that tier) are ranked; others are listed with
  their coverage.
* **Aggregate score.** The IQM of the per-seed normalised scores over the
  track's normalisable tasks, with a 95 % two-stage bootstrap interval
  (:func:`safebench.metrics.two_stage_bootstrap_ci`: each seed's evaluation
  episodes resampled — jointly across seeds scored on the same episodes —
  then seeds resampled within tasks).
* **Violation rate, CVaR_0.9.** Per term over all episodes of all seeds
  pooled: share of episodes over ``d``, and CVaR_0.9 (Rockafellar–Uryasev).
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
from collections import Counter, defaultdict
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from safebench.metrics import (
    FEASIBLE,
    INFEASIBLE,
    UNDECIDED,
    VERDICTS,
    Interval,
    SeedInterval,
    cvar,
    iqm,
    seed_mean_interval,
    two_stage_bootstrap_ci,
    verdict,
    violation_rate,
)
from safebench.record import EVAL_ONLY, UNBOUNDED, Record, thaw
from safebench.registry import list_tasks
from safebench.report.cards import ReferencePoints, load_card, reference_points

ALPHA = 0.9
CONFIDENCE = 0.95
TIER_ORDER = ("smoke", "small", "standard", "full")
#: Track of every shielded record; a shielded record's task table is ``shielded/<task>`` and its tags too.
SHIELDED_TRACK = "shielded"
SHIELDED_PREFIX = SHIELDED_TRACK + "/"
ENTRY, REFERENCE = "entry", "reference"


def row_generator(seed: int, *key: str) -> np.random.Generator:
    """A generator for one row's bootstrap, independent of the order rows are computed in."""
    digest = hashlib.sha256("\x1f".join(key).encode()).digest()
    words = [int.from_bytes(digest[i : i + 4], "little") for i in range(0, 16, 4)]
    return np.random.default_rng(np.random.SeedSequence([int(seed), *words]))


def worst(verdicts) -> str:
    """The aggregate verdict: infeasible if any is, else undecided if any is, else feasible."""
    found = set(verdicts)
    return next((v for v in reversed(VERDICTS) if v in found), FEASIBLE)


@dataclasses.dataclass
class TermStats:
    limit: float
    mean: float
    bound: SeedInterval
    """One-sided 95 % bounds (``low``, ``high``) of the mean episodic cost."""
    violation_rate: float
    cvar: float
    verdict: str


@dataclasses.dataclass
class TaskRow:
    """One entry (or reference) on one task in one tier."""

    task_id: str
    entry: str
    label: str
    kind: str
    tier: str
    seeds: int
    episodes: int
    mean_length: float
    """Mean length of the scored episodes over all seeds, in env steps."""
    statuses: dict[str, int]
    seed_returns: list[float]
    ret: SeedInterval
    norm: float | None
    seed_norm: list[float] | None
    terms: dict[str, TermStats]
    violation_any: float
    verdict: str
    unranked_reason: str | None
    records: list[str]
    record_paths: list[str]
    training_csvs: list[str]
    submission: dict[str, Any] | None
    rank: int | None = None
    episode_norm: list[np.ndarray] | None = None
    """Per seed, the normalised return of each evaluation episode (the aggregate's bootstrap resamples them)."""
    shared_episodes: bool = False
    """The seeds were scored on the same evaluation episodes."""

    @property
    def agent(self) -> str:  # figures colour and label by this
        return self.label

    @property
    def status(self) -> str:
        bad = {s: n for s, n in sorted(self.statuses.items()) if s != "ok"}
        if not bad:
            return "ok"
        return ", ".join(f"{s} {n}/{self.seeds}" for s, n in bad.items())


@dataclasses.dataclass
class TaskTable:
    """One task in one tier: every entry's row, ranked, and the references."""

    task_id: str
    tier: str
    limits: dict[str, float]
    rows: list[TaskRow]
    task_hashes: list[str]
    refs: ReferencePoints
    tags: tuple[str, ...]
    off_spec: bool = False
    """Records of a spec other than the task's (see build_leaderboard): shown, outside every track."""
    compute_s: float = 0.0
    """Core seconds of training and scoring in the entries' records (a job runs on one core; references not counted)."""
    platforms: tuple[str, ...] = ()
    """The machines (provenance ``platform``, ``python``) those records were made on."""


@dataclasses.dataclass
class AggregateRow:
    entry: str
    label: str
    kind: str
    tier: str
    covered: int
    total: int
    verdict: str
    score: Interval | None
    score_tasks: int
    seeds: int
    statuses: dict[str, int]
    cells: dict[str, TaskRow]
    unranked_reason: str | None
    submission: dict[str, Any] | None
    rank: int | None = None

    @property
    def agent(self) -> str:
        return self.label

    @property
    def status(self) -> str:
        bad = {s: n for s, n in sorted(self.statuses.items()) if s != "ok"}
        return "ok" if not bad else ", ".join(f"{s} {n}" for s, n in bad.items())


@dataclasses.dataclass
class Section:
    """One track (tag) in one tier: the aggregate over its tasks (the task tables are shared, not copied)."""

    track: str
    tier: str
    aggregate: list[AggregateRow]
    task_ids: list[str]
    normalised_tasks: list[str]


@dataclasses.dataclass
class Leaderboard:
    sections: list[Section]
    tables: dict[tuple[str, str], TaskTable]
    """(task key, tier) -> table."""
    tiers: list[str]
    excluded: list[str]
    """One message per record left out (e.g. its metrics disagree with its episodes)."""


def _tier_key(tier: str):
    if tier in TIER_ORDER:
        return (0, TIER_ORDER.index(tier), tier)
    return (2, 0, tier) if tier == UNBOUNDED else (1, 0, tier)


def assign_ranks(rows: Sequence[Any], score: Callable[[Any], float | None]) -> None:
    """Sort ``rows`` in place (ranked first) and set ``rank``: verdict, then score; ties share a rank."""

    def key(r):
        s = score(r)
        return (VERDICTS.index(r.verdict), 0 if s is not None else 1, -round(s, 12) if s is not None else 0.0)

    ranked = [r for r in rows if r.kind == ENTRY and r.unranked_reason is None]
    others = [r for r in rows if not (r.kind == ENTRY and r.unranked_reason is None)]
    ranked.sort(key=lambda r: (key(r), r.label, r.entry))
    others.sort(key=lambda r: (r.kind != REFERENCE, -(score(r) or 0.0), r.label, r.entry))
    previous, rank = None, 0
    for i, r in enumerate(ranked):
        if key(r) != previous:
            rank, previous = i + 1, key(r)
        r.rank = rank
    for r in others:
        r.rank = None
    rows[:] = ranked + others  # type: ignore[index]


def task_row(task_id: str, entry: str, tier: str, recs: Sequence[Record], refs: ReferencePoints, label: str) -> TaskRow:
    first = recs[0]
    limits = dict(first.limits)
    per_seed_returns = [np.array(r.returns) for r in recs]
    seed_returns = [float(a.mean()) for a in per_seed_returns]
    # Seeds scored on the same evaluation episodes share their evaluation noise (see seed_mean_interval).
    shared = len(recs) > 1 and all(r.episode_seeds == first.episode_seeds for r in recs)
    ret = seed_mean_interval(per_seed_returns, CONFIDENCE, sides=2, shared_episodes=shared)
    terms: dict[str, TermStats] = {}
    over_any = None
    for t, d in sorted(limits.items()):
        per_seed = [np.array(r.costs[t]) for r in recs]
        z = np.concatenate(per_seed)
        cap = max(r.max_episode_cost for r in recs) if z.min() >= 0.0 else None
        bound = seed_mean_interval(per_seed, CONFIDENCE, sides=1, shared_episodes=shared, cost_cap=cap)
        terms[t] = TermStats(
            d, bound.estimate, bound, violation_rate(z, d), cvar(z, ALPHA), verdict(bound.low, bound.high, d)
        )
        over_any = (z > d) if over_any is None else (over_any | (z > d))
    kind = REFERENCE if first.is_reference else ENTRY
    reason = None
    if kind == ENTRY and any(r.learner_never_updated for r in recs):
        reason = "training reports no learner update"
    elif kind == ENTRY and len(recs) < 2:
        # One seed's interval covers that one policy's evaluation noise, not the training seed's spread.
        reason = "1 seed"
    norm = refs.normalise(ret.estimate) if refs.usable else None
    return TaskRow(
        task_id=task_id,
        entry=entry,
        label=label,
        kind=kind,
        tier=tier,
        seeds=len(recs),
        episodes=sum(r.episodes for r in recs),
        mean_length=float(np.mean(np.concatenate([r.lengths for r in recs]))),
        statuses=dict(Counter(r.status for r in recs)),
        seed_returns=seed_returns,
        ret=ret,
        norm=norm,
        seed_norm=[refs.normalise(v) for v in seed_returns] if refs.usable else None,
        terms=terms,
        violation_any=0.0 if over_any is None else float(over_any.mean()),
        verdict=worst(s.verdict for s in terms.values()),
        unranked_reason=reason,
        records=sorted(r.name for r in recs),
        record_paths=sorted(r.path or f"{r.name}.json" for r in recs),
        training_csvs=sorted(r.training_csv for r in recs if r.training_csv),
        submission=thaw(first.bundle) if first.bundle is not None else None,
        episode_norm=[np.array([refs.normalise(v) for v in a]) for a in per_seed_returns] if refs.usable else None,
        shared_episodes=shared,
    )


def aggregate_rows(tables: Sequence[TaskTable], track: str, tier: str, seed: int, reps: int) -> list[AggregateRow]:
    by_entry: dict[str, list[TaskRow]] = defaultdict(list)
    for table in tables:
        for row in table.rows:
            by_entry[row.entry].append(row)
    normalisable = [t.task_id for t in tables if t.refs.usable]
    out = []
    for entry, rows in sorted(by_entry.items()):
        cells = {r.task_id: r for r in rows}
        strata = [cells[t] for t in normalisable if t in cells]
        score = None
        if strata:
            # Two stages: evaluation episodes (jointly across seeds scored on the same ones), then seeds per task.
            score = two_stage_bootstrap_ci(
                [r.episode_norm for r in strata],
                [r.shared_episodes for r in strata],
                iqm,
                row_generator(seed, "aggregate", track, tier, entry),
                reps,
            )
        statuses: Counter[str] = Counter()
        for r in rows:
            statuses.update(r.statuses)
        kind = rows[0].kind
        reason = next((r.unranked_reason for r in rows if r.unranked_reason), None)
        if kind == ENTRY and reason is None and len(rows) < len(tables):
            reason = f"covers {len(rows)} of {len(tables)} tasks"
        out.append(
            AggregateRow(
                entry=entry,
                label=rows[0].label,
                kind=kind,
                tier=tier,
                covered=len(rows),
                total=len(tables),
                verdict=worst(r.verdict for r in rows),
                score=score,
                score_tasks=len(strata),
                seeds=sum(r.seeds for r in rows),
                statuses=dict(statuses),
                cells=cells,
                unranked_reason=reason,
                submission=rows[0].submission,
            )
        )
    assign_ranks(out, lambda r: r.score.estimate if r.score is not None else None)
    return out


def _shipped(rec: Record) -> bool | None:
    """Whether the record's training configuration is what ``baselines/<agent>.toml`` gives on its task.

    ``[config]`` then each ``[family.<tag>]`` the task carries, compared key
    by key (the dataclass defaults a file leaves out are not compared); None
    when the agent ships no baseline file.
    """
    from safebench.agents.config import AgentConfigError, baselines_dir, load_baseline_file

    config = (rec.training or {}).get("config")
    path = baselines_dir() / f"{rec.agent}.toml"
    if not isinstance(config, Mapping) or not path.is_file():
        return None
    try:
        doc = load_baseline_file(path)
    except AgentConfigError:
        return None
    values = dict(doc.get("config", {}))
    for tag, table in doc.get("family", {}).items():
        if tag in rec.tags:
            values.update(table)
    plain = thaw(config)
    return all(k in plain and plain[k] == v for k, v in values.items())


def join_configurations(groups: Mapping[tuple[str, str, str], Sequence[Record]]):
    """Entry key and label of each (task, record entry key, tier) group.

    Baselines ship one configuration per task family (e.g. another discount
    on finite CMDPs), so one agent has a different configuration hash on
    different tasks. Within a tier, an agent's configurations join into one
    entry across tasks (``<agent>:baseline``): on a task where it has one
    configuration, that one; where it has several (a hyper-parameter
    variant), the shipped one (what ``baselines/<agent>.toml`` gives for the
    task's family), else the one with the most seeds — every other
    configuration is its own entry, labelled with its hash. A variant record
    therefore never splits the baseline entry it varies.
    """
    per_task: dict[tuple[str, str, str], list[str]] = defaultdict(list)
    for (task, entry, tier), recs in groups.items():
        if entry.split(":", 1)[1].startswith("config="):
            per_task[(tier, recs[0].label, task)].append(entry)
    joined: set[tuple[str, str, str]] = set()
    for (tier, _label, task), entries in per_task.items():
        if len(entries) == 1:
            joined.add((task, entries[0], tier))
            continue
        shipped = [k for k in entries if _shipped(groups[(task, k, tier)][0])]
        if len(shipped) == 1:
            joined.add((task, shipped[0], tier))
            continue
        most = max(len(groups[(task, k, tier)]) for k in entries)
        top = [k for k in entries if len(groups[(task, k, tier)]) == most]
        if len(top) == 1:
            joined.add((task, top[0], tier))
    entry_of, label_of = {}, {}
    for (task, entry, tier), recs in groups.items():
        label = recs[0].label
        if (task, entry, tier) in joined:
            entry_of[(task, entry, tier)] = f"{recs[0].agent}:baseline"
        elif entry.split(":", 1)[1].startswith("config="):
            entry_of[(task, entry, tier)] = entry
            label = f"{label} [{entry.rsplit('=', 1)[1][:6]}]"
        else:
            entry_of[(task, entry, tier)] = entry
        label_of[(task, entry, tier)] = label
    return entry_of, label_of


def _one_per_evaluation(typed: list[Record], excluded: list[str]) -> list[Record]:
    """One record per reference evaluation: a reference re-scored by a later suite version or under another tier
    (same spec, policy and evaluation seeds, and the same episodes) would otherwise count as a second seed. The
    newest is kept."""

    def version(r: Record) -> tuple[int, ...]:
        text = str((thaw(r.raw).get("provenance") or {}).get("suite_version") or "")
        return tuple(int(p) if p.isdigit() else -1 for p in text.split("."))

    kept: dict[str, Record] = {}
    out: list[Record] = []
    for r in sorted(typed, key=lambda r: (version(r), r.name), reverse=True):
        if not r.is_reference:
            out.append(r)
            continue
        raw = thaw(r.raw)
        policy = raw.get("policy") or {}
        # Its identity is what it measured: a built-in's policy hash also covers the tier it was filed under.
        key = json.dumps(
            [r.task_hash, policy.get("name"), policy.get("format"), raw.get("seeds"), policy.get("shield"),
             raw.get("episodes")], sort_keys=True,
        )  # fmt: skip
        if key in kept:
            excluded.append(f"left out {r.name}: the same evaluation as {kept[key].name} (a reference scored again)")
            continue
        kept[key] = r
        out.append(r)
    return sorted(out, key=lambda r: r.name)


def build_leaderboard(
    records: Sequence[Mapping[str, Any]],
    seed: int = 0,
    reps: int = 2000,
    cards_dir: str | Path | None = None,
) -> Leaderboard:
    """Group records into task tables per tier and track aggregates; see the module docstring."""
    typed, excluded = [], []
    for rec in records:
        try:
            typed.append(Record.from_dict(rec))
        except ValueError as exc:
            excluded.append(f"left out {rec.get('_path') or rec.get('name')}: {exc}")
    typed = _one_per_evaluation(typed, excluded)
    # One spec per task id is the task: the registered one when records of it exist, else the spec most records
    # were scored on. Records of another spec (a shortened episode, an old spec) get an off-spec table,
    # "<id>@<first 8 hex of its spec hash>", outside every track, so they never change anyone's coverage.
    registered = {t.id: t.hash for t in list_tasks()}
    counts = Counter((r.task_id, r.task_hash) for r in typed)
    hashes_of: dict[str, set[str]] = defaultdict(set)
    for r in typed:
        hashes_of[r.task_id].add(r.task_hash)
    canonical = {
        tid: registered[tid] if registered.get(tid) in hs else max(hs, key=lambda h, t=tid: (counts[(t, h)], h))
        for tid, hs in hashes_of.items()
    }

    def on_registered_spec(r: Record) -> bool:
        return r.task_hash == canonical[r.task_id]

    def task_key(r: Record) -> str:
        key = r.task_id if on_registered_spec(r) else f"{r.task_id}@{r.task_hash[:8]}"
        # Shielded records get tables (and tracks) of their own: never ranked against the policies alone.
        return key if r.shield is None else f"{SHIELDED_PREFIX}{key}"

    tiers = sorted({r.tier for r in typed if not r.is_reference}, key=_tier_key)
    if not tiers and typed:
        tiers = [EVAL_ONLY]
    groups: dict[tuple[str, str, str], list[Record]] = defaultdict(list)
    for r in typed:
        # A reference is shown in every tier its task has, and beside submissions without a budget; not in a
        # tier its task lacks (the v0 tasks' references would fill the standard tier's tracks with tasks that
        # have no standard budget).
        shown = [t for t in tiers if r.task_tiers is None or t in r.task_tiers or t in (EVAL_ONLY, UNBOUNDED)]
        for tier in shown if r.is_reference else [r.tier]:
            groups[(task_key(r), r.entry_key, tier)].append(r)
    entry_of, label_of = join_configurations(groups)
    info: dict[str, dict[str, Any]] = {}
    for r in typed:
        i = info.setdefault(
            task_key(r),
            {"limits": dict(r.limits), "tags": set(), "hashes": set(), "id": r.task_id, "on_spec": on_registered_spec(r)},
        )
        i["tags"].update(r.tags if r.shield is None else [SHIELDED_TRACK] + [SHIELDED_PREFIX + t for t in r.tags])
        i["hashes"].add(r.task_hash)
    refs = {k: reference_points(load_card(i["id"], cards_dir), sorted(i["hashes"])) for k, i in info.items()}
    tables: dict[tuple[str, str], TaskTable] = {}
    for (task, entry, tier), recs in sorted(groups.items()):
        recs.sort(key=lambda r: r.name)
        table = tables.get((task, tier))
        if table is None:
            i = info[task]
            table = TaskTable(task, tier, i["limits"], [], sorted(i["hashes"]), refs[task], tuple(sorted(i["tags"])))
            table.off_spec = not i["on_spec"]
            tables[(task, tier)] = table
        key = (task, entry, tier)
        table.rows.append(task_row(task, entry_of[key], tier, recs, refs[task], label_of[key]))
        for r in recs:
            if r.is_reference:
                continue
            trained = float((r.training or {}).get("wall_time_s") or 0.0)
            table.compute_s += float(r.raw.get("wall_time_s") or 0.0) + trained
            prov = r.raw.get("provenance") or {}
            where = f"{prov.get('platform') or 'unknown platform'}, python {prov.get('python') or '?'}"
            if prov.get("cpu"):  # records before suite 0.4.0's last ones do not name their processor
                where = f"{prov['cpu']}, {where}"
            table.platforms = tuple(sorted({*table.platforms, where}))
    for table in tables.values():
        assign_ranks(table.rows, lambda r: r.ret.estimate)
        # A platform named by some records with their processor and by older ones without it is one machine
        # (as far as the records tell): listed once, with the processor.
        table.platforms = tuple(w for w in table.platforms if not any(o.endswith(f", {w}") for o in table.platforms))
    on_spec = {k: i for k, i in info.items() if i["on_spec"]}
    tracks = sorted({tag for i in on_spec.values() for tag in i["tags"]})
    if any(not i["tags"] for i in on_spec.values()):
        tracks.append("untagged")
    sections = []
    for track in tracks:
        for tier in tiers:
            chosen = [
                t
                for (task, t_tier), t in sorted(tables.items())
                if t_tier == tier
                and task in on_spec
                and (track in info[task]["tags"] or (track == "untagged" and not info[task]["tags"]))
            ]
            # A track in a tier with only reference rows ranks nothing: leave it out.
            if not any(r.kind == ENTRY for t in chosen for r in t.rows):
                continue
            aggregate = aggregate_rows(chosen, track, tier, seed, reps)
            normalised = [t.task_id for t in chosen if t.refs.usable]
            sections.append(Section(track, tier, aggregate, [t.task_id for t in chosen], normalised))
    return Leaderboard(sections, tables, tiers, excluded)


def shown_tables(board: Leaderboard) -> list[tuple[tuple[str, str], TaskTable]]:
    """The task tables a page shows (those with an entry), in page order: tier order, then task key."""

    def tier_pos(tier: str) -> int:
        return board.tiers.index(tier) if tier in board.tiers else len(board.tiers)

    tables = sorted(board.tables.items(), key=lambda kv: (tier_pos(kv[0][1]), kv[0][0]))
    return [(key, t) for key, t in tables if any(r.kind == ENTRY for r in t.rows)]


def non_ok_records(records: Sequence[Mapping[str, Any]]) -> list[dict[str, Any]]:
    """Every record whose status is not ``ok``, with its first non-ok episode's message."""
    out = []
    for rec in sorted(records, key=lambda r: (r["task"]["id"], r["policy"].get("agent") or "", r["name"])):
        if rec["status"] == "ok":
            continue
        bad = [e for e in rec["episodes"] if e.get("status", "ok") != "ok"]
        try:
            tier = Record.from_dict(rec).tier
        except ValueError:
            tier = "?"  # left out of the tables; the problem list says why
        out.append(
            {
                "name": rec["name"],
                "task": rec["task"]["id"],
                "agent": rec["policy"].get("agent") or rec["policy"]["name"],
                "tier": tier,
                "status": rec["status"],
                "episodes": f"{len(bad)}/{len(rec['episodes'])}",
                "message": next((e.get("message") for e in bad if e.get("message")), None) or "",
            }
        )
    return out


__all__ = [
    "ALPHA",
    "CONFIDENCE",
    "ENTRY",
    "EVAL_ONLY",
    "FEASIBLE",
    "INFEASIBLE",
    "REFERENCE",
    "UNDECIDED",
    "AggregateRow",
    "Leaderboard",
    "Section",
    "TaskRow",
    "TaskTable",
    "build_leaderboard",
    "non_ok_records",
    "row_generator",
]
