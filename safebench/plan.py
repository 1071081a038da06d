"""What a sweep would run and what it would cost, without running or writing anything (``--dry-run``).

A sweep resumes by skipping the jobs whose records exist (:mod:`safebench.runner`), so before a long
run one wants to know which jobs are left and how many core-hours they need. :func:`plan_sweep`
answers from the output folder alone: a job is *done* where :func:`runner.run_sweep` would skip it
(its record is there and reads), and a job left to run trains its tier's full step budget unless the
tier's wall-clock cap stops it first. A seed-free agent (``lp_oracle``, ``random``, ``scripted``:
:data:`safebench.agents.SEED_FREE`) samples no env steps, so its job is scored only.

The cost of a job left to run is ``min(steps / rate, wall-clock cap)``, the rate being **measured**:
env steps per second of training over the finished trained records of the same task and agent, of
the same tier where there are some (the rate changes with the tier: episodes get longer as agents
learn), else of any tier. The records are the output folder's and those of the ``--rates`` folders
(a past run of the same tasks). Where no such record exists the cost is unknown and is said to be,
not guessed. Scoring time is left out; it is small beside training at the ``standard`` and ``full``
tiers (one to two minutes a job).

Unlike :func:`runner.finished`, nothing here writes: a missing marker is not restored and a
corrupt record is not moved aside (the real run does both; the plan says the job would run).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Iterable, Sequence
from pathlib import Path

from safebench import registry, results, runner
from safebench.agents import SEED_FREE


@dataclasses.dataclass
class PlannedJob:
    job: runner.Job
    job_id: str
    record: str | None
    """The finished job's record name; None when the job would run."""
    steps: int
    """Env steps it would train (0 when done or a policy job)."""
    seconds: float | None
    """Estimated core seconds of training at the measured rate; None when no rate is measured."""
    capped: bool = False
    """The tier's wall-clock cap, not the step budget, ends the job at the measured rate."""


def _readable(records: Path, name: str) -> bool:
    try:
        results.read_record(results.record_path(records, name))
    except (results.RecordError, OSError):
        return False
    return True


def finished_record(out_dir: Path, job_id: str, job: runner.Job) -> str | None:
    """The record name :func:`runner.finished` would find, read-only."""
    records = Path(out_dir) / runner.RECORDS
    names = [
        runner._read_name(runner.marker_path(out_dir, job_id)),
        runner._read_name(Path(out_dir) / runner.JOBS / f"{job_id}.pending.json"),
    ]
    if job.agent is not None:
        names.insert(0, runner.trained_record_name(job, job_id))
    return next((n for n in dict.fromkeys(n for n in names if n) if _readable(records, n)), None)


def _record_files(folder: Path) -> list[Path]:
    """The records of a records folder, a sweep folder (``records/``) or a folder of sweep folders."""
    if not folder.is_dir():
        return []
    if (folder / runner.RECORDS).is_dir():
        folder = folder / runner.RECORDS
    nested = sorted(p for p in folder.glob(f"*/{runner.RECORDS}") if p.is_dir())
    files = results.record_files(folder)
    for sub in nested:  # runs/calibrate/<task>/records
        files += results.record_files(sub)
    return files


def measured_rates(folders: Iterable[str | Path]) -> dict[tuple[str, str, str | None], float]:
    """Env steps per second of training over the finished trained records of the folders.

    Keyed by (task id, agent, tier) and, pooled over the tiers, by (task id, agent, None).
    """
    totals: dict[tuple[str, str, str | None], list[float]] = {}
    paths: list[Path] = []
    for folder in map(Path, folders):
        paths += _record_files(folder)
    for path in dict.fromkeys(paths):
        try:
            rec = results.read_record(path)
        except results.RecordError:
            continue
        training = rec.get("training") or {}
        steps, wall = training.get("steps_used"), training.get("wall_time_s")
        if not all(isinstance(v, int | float) and not isinstance(v, bool) and v > 0 for v in (steps, wall)):
            continue
        task, agent = rec["task"]["id"], training.get("agent") or rec["policy"].get("agent")
        for key in ((task, agent, training.get("budget_tier")), (task, agent, None)):
            acc = totals.setdefault(key, [0.0, 0.0])
            acc[0] += steps
            acc[1] += wall
    return {key: s / w for key, (s, w) in totals.items()}


def plan_sweep(
    jobs: Iterable[runner.Job], out_dir: str | Path, rate_folders: Iterable[str | Path] = ()
) -> list[PlannedJob]:
    """Each distinct job with whether it is done and, if not, its steps and estimated core seconds.

    Rates come from ``out_dir``'s records and those of ``rate_folders`` (a past run of the same tasks).
    """
    out = Path(out_dir)
    rates = measured_rates([out, *rate_folders])
    planned: list[PlannedJob] = []
    seen: set[str] = set()
    for job in jobs:
        job_id = job.id
        if job_id in seen:
            continue
        seen.add(job_id)
        name = finished_record(out, job_id, job)
        task = registry.spec(job.task_id)
        budget = task.budgets[job.budget]
        steps = budget.steps if name is None and job.agent is not None and job.agent not in SEED_FREE else 0
        rate = rates.get((task.id, job.agent, job.budget)) or rates.get((task.id, job.agent, None))
        seconds, capped = 0.0, False
        if steps:
            seconds = steps / rate if rate else None
            if seconds is not None and seconds > budget.wall_clock_s:
                seconds, capped = budget.wall_clock_s, True
        planned.append(PlannedJob(job, job_id, name, steps, seconds, capped))
    return planned


def hours(seconds: float) -> str:
    h = seconds / 3600
    return f"{h:,.0f}" if h >= 10 else f"{h:.2g}"


def summary(planned: Sequence[PlannedJob]) -> str:
    """One paragraph: jobs done and left, env steps left, and the core-hours of those with a measured rate."""
    left = [p for p in planned if p.record is None]
    trained = [p for p in left if p.steps]
    known = [p.seconds for p in trained if p.seconds is not None]
    text = (
        f"{len(planned)} jobs: {len(planned) - len(left)} done, {len(left)} to run "
        f"({len(trained)} to train, {sum(p.steps for p in trained):,} env steps)"
    )
    if known:
        text += f"; about {hours(sum(known))} core-hours of training for the {len(known)} with a measured rate"
    if len(known) < len(trained):
        text += f"; {len(trained) - len(known)} with no measured rate (no finished record of their task and agent)"
    return text + "."


def describe(p: PlannedJob) -> str:
    """One line per job, for the command line."""
    if p.record is not None:
        return f"done    {p.job.label}  record {p.record}"
    if not p.steps:
        return f"to run  {p.job.label}  (scored only)"
    cost = f"about {hours(p.seconds)} core-hours" if p.seconds is not None else "no rate measured"
    if p.capped:
        cost += " (stopped by the tier's wall-clock cap at the measured rate)"
    return f"to run  {p.job.label}  {p.steps:,} env steps, {cost}"

