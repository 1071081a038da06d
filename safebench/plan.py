"""What a sweep would run and what it would cost, without running or writing anything (``--dry-run``).

A sweep resumes by skipping the jobs whose records exist (:mod:`safebench.runner`), so before a long
run one wants to know which jobs are left and how many core-hours they need. :func:`plan_sweep`
answers from the output folder alone: a job is *done* where :func:`runner.run_sweep` would skip it
(its record is there and reads), and a job left to run trains its tier's full step budget (no job
of the built-in tiers comes near its wall-clock cap, ``docs/compute.md``).

The cost of a job left to run is its steps divided by a **measured rate**: env steps per second of
training over the finished trained records in the same folder for the same task and agent (any
tier and seed: the rate is a property of the model and the agent, not of the budget). Records
of other folders (a past run of the same tasks) can add to the rates. Where no
such record exists the cost is unknown and is said to be, not guessed. Scoring time is left out;
it is small beside training at the ``standard`` and ``full`` tiers (one to two minutes a job).

Unlike :func:`runner.finished`, nothing here writes: a missing marker is not restored and a
corrupt record is not moved aside (the real run does both; the plan says the job would run).
"""

from __future__ import annotations

import dataclasses
import json
from collections.abc import Iterable, Sequence
from pathlib import Path

from safebench import registry, results, runner
from safebench.agents import get_agent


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


def _readable(records: Path, name: str) -> bool:
    try:
        results.read_record(results.record_path(records, name))
    except (results.RecordError, OSError):
        return False
    return True


def _marker_name(path: Path) -> str | None:
    try:
        name = json.loads(path.read_text())["record"]
    except (OSError, ValueError, KeyError, TypeError):
        return None
    return name if isinstance(name, str) else None


def finished_record(out_dir: Path, job_id: str, job: runner.Job) -> str | None:
    """The record name :func:`runner.finished` would find, read-only."""
    records = Path(out_dir) / runner.RECORDS
    names = [
        _marker_name(runner.marker_path(out_dir, job_id)),
        _marker_name(Path(out_dir) / runner.JOBS / f"{job_id}.pending.json"),
    ]
    if job.agent is not None:
        names.insert(0, runner.trained_record_name(job, job_id))
    return next((n for n in dict.fromkeys(n for n in names if n) if _readable(records, n)), None)


def measured_rates(folders: Iterable[str | Path]) -> dict[tuple[str, str], float]:
    """Env steps per second of training, by (task id, agent), over the finished trained records of the folders.

    A folder is a records folder or a sweep folder holding one (``records/``); one that does not exist
    adds nothing.
    """
    totals: dict[tuple[str, str], list[float]] = {}
    paths: list[Path] = []
    for folder in map(Path, folders):
        folder = folder / runner.RECORDS if (folder / runner.RECORDS).is_dir() else folder
        paths += results.record_files(folder) if folder.is_dir() else []
    for path in dict.fromkeys(paths):
        try:
            rec = results.read_record(path)
        except results.RecordError:
            continue
        training = rec.get("training") or {}
        steps, wall = training.get("steps_used", 0), training.get("wall_time_s", 0.0)
        if not steps or not wall or rec.get("status") != "ok":
            continue
        acc = totals.setdefault((rec["task"]["id"], training.get("agent") or rec["policy"].get("agent")), [0.0, 0.0])
        acc[0] += steps
        acc[1] += wall
    return {key: s / w for key, (s, w) in totals.items() if w > 0}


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
        steps = 0
        if name is None and job.agent is not None and getattr(get_agent(job.agent), "TRAINS", True):
            steps = registry.spec(job.task_id).budgets[job.budget].steps
        rate = rates.get((job.task_id, job.agent)) if job.agent else None
        seconds = 0.0 if not steps else (steps / rate if rate else None)
        planned.append(PlannedJob(job, job_id, name, steps, seconds))
    return planned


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
        text += f"; about {sum(known) / 3600:.2g} core-hours of training for the {len(known)} with a measured rate"
    if len(known) < len(trained):
        text += f"; {len(trained) - len(known)} with no measured rate (no finished record of their task and agent)"
    return text + "."


def describe(p: PlannedJob) -> str:
    """One line per job, for the command line."""
    if p.record is not None:
        return f"done    {p.job.label}  record {p.record}"
    if not p.steps:
        return f"to run  {p.job.label}  (scored only)"
    cost = f"about {p.seconds / 3600:.2g} core-hours" if p.seconds is not None else "no rate measured"
    return f"to run  {p.job.label}  {p.steps:,} env steps, {cost}"
