"""`safebench train` and `safebench sweep`: train baselines under a task's budget, run many jobs.

``safebench train AGENT --task ID --budget smoke --seed S --out DIR`` runs one
job in this process (train, export, score) and prints its result;
``safebench sweep FILE --executor local|ray --out DIR`` runs every job of a
baseline or sweep TOML file (see :mod:`safebench.runner`), skipping those
whose record exists, with a live count of jobs done / running / failed.

Both show training as it happens (:mod:`safebench.progress`): ``train`` a
progress bar (steps of the budget, steps/s, time left, the last return, each
cost term and each λ), ``sweep`` the last iteration of every running job
(read from its ``runs/<job id>/train.csv``); when the output is not a
terminal, one line per training iteration instead. ``train --force`` runs a
finished job again (its marker, record and run folder are replaced).
``train`` prints the record, the submission (what ``score`` takes) and the
checkpoint; ``export`` takes the checkpoint, its run folder or the record
(:func:`resolve_checkpoint`).
"""

from __future__ import annotations

import csv
import json
import shutil
import threading
import tomllib
from contextlib import nullcontext
from pathlib import Path

import typer
from rich.console import Console
from rich.markup import escape
from rich.table import Table

from safebench.cli_common import fail as _fail

console = Console()


def _parse_sets(sets: list[str]) -> dict:
    """``key=value`` pairs, each value parsed as TOML (``lr=1e-3``, ``hidden=[32, 32]``, ``name="x"``)."""
    out = {}
    for item in sets:
        key, eq, value = item.partition("=")
        if not eq or not key.strip():
            _fail(f"--set {item!r}: expected key=value")
        try:
            out[key.strip()] = tomllib.loads(f"v = {value}")["v"]
        except tomllib.TOMLDecodeError:
            out[key.strip()] = value  # a bare word is a string
    return out


def resolve_checkpoint(path: str | Path) -> Path:
    """The training checkpoint ``export`` reads, from what ``train`` prints.

    ``path``: a checkpoint ``<stem>.json``; a run folder ``runs/<job id>/``
    (its ``checkpoint/policy.json``); or a result record of a trained job
    (the checkpoint of its job, in the same output folder). Anything else is
    returned unchanged, for the checkpoint reader to judge.
    """
    path = Path(path)
    if path.is_dir():
        for candidate in (path / "checkpoint" / "policy.json", path / "policy.json"):
            if candidate.is_file():
                return candidate
        _fail(f"{path} is a folder without a checkpoint (checkpoint/policy.json)")
    try:
        doc = json.loads(path.read_text())
    except (OSError, ValueError):
        return path
    if not (isinstance(doc, dict) and "schema_version" in doc and "episodes" in doc):
        return path  # not a result record
    training = doc.get("training")
    if not isinstance(training, dict) or "job_id" not in training:
        _fail(f"{path} is the record of a scored submission, not of a training run: nothing to export")
    job_id = training["job_id"]
    candidates = [path.parent.parent / "runs" / job_id / "checkpoint" / "policy.json"]
    submission = (training.get("submission") or {}).get("path")
    if submission:
        candidates.append((path.parent / submission).parent.parent / "checkpoint" / "policy.json")
    for candidate in candidates:
        if candidate.is_file():
            return candidate
    _fail(f"{path}: the checkpoint of job {job_id} is not at {candidates[0]} (was the run folder moved?)")
    raise AssertionError  # unreachable: _fail raises


def forget_job(out: Path, job_id: str) -> None:
    """Remove a job's marker, its record (and curve) and its run folder, so that it runs again."""
    from safebench.runner import JOBS, RECORDS, RUNS, marker_path

    for marker in (marker_path(out, job_id), out / JOBS / f"{job_id}.pending.json"):
        try:
            name = json.loads(marker.read_text()).get("record")
        except (OSError, ValueError, AttributeError):
            name = None
        if isinstance(name, str) and name and "/" not in name:
            (out / RECORDS / f"{name}.json").unlink(missing_ok=True)
        marker.unlink(missing_ok=True)
    (out / RECORDS / "curves" / f"{job_id}.csv").unlink(missing_ok=True)
    shutil.rmtree(out / RUNS / job_id, ignore_errors=True)


def read_rows(csv_path: Path) -> list[dict[str, str]]:
    """The complete rows of a ``train.csv`` that may still be being written (a half-written last line is left)."""
    try:
        text = csv_path.read_text()
    except OSError:
        return []
    lines = text.splitlines()
    if lines and not text.endswith("\n"):
        lines = lines[:-1]
    return list(csv.DictReader(lines)) if len(lines) >= 2 else []


class SweepFollower:
    """The running jobs of a sweep, followed through their ``runs/<job id>/train.csv``.

    On a terminal it renders (as a rich renderable, re-read at every refresh)
    the counts line and the last iteration of each running job; otherwise
    :meth:`poll` prints every new iteration as one line (from a background
    thread while the sweep runs).
    """

    def __init__(self, out: Path, console, counts_line):
        from safebench.runner import RUNS

        self.runs, self.console, self.counts_line = out / RUNS, console, counts_line
        self.running: dict[int, tuple[str, object]] = {}  # id(job) -> (job id, TrainingProgress for its lines)
        self.printed: dict[str, int] = {}
        self.lock = threading.RLock()

    def start(self, job) -> None:
        from safebench.progress import TrainingProgress
        from safebench.registry import spec

        if job.agent is None:
            return  # a scored policy has no training rows
        steps = spec(job.task_id).budgets[job.budget].steps
        with self.lock:
            self.running[id(job)] = (job.id, TrainingProgress(job.label, steps, self.console, terminal=False))

    def end(self, job) -> None:
        if not self.console.is_terminal:
            self.poll()  # the last rows of a finished job
        with self.lock:
            self.running.pop(id(job), None)

    def poll(self) -> None:
        """Print the iterations written since the last poll (one line each)."""
        lines = []
        with self.lock:
            for job_id, follow in self.running.values():
                rows = read_rows(self.runs / job_id / "train.csv")
                lines += [follow.line(row) for row in rows[self.printed.get(job_id, 0) :]]
                self.printed[job_id] = max(len(rows), self.printed.get(job_id, 0))
        # Printed outside the lock: on a terminal the live display renders this object, which takes it.
        for text in lines:
            self.console.print(text, highlight=False, soft_wrap=True, markup=False)

    def __rich__(self):
        from rich.console import Group
        from rich.text import Text

        from safebench.progress import summary

        lines = [Text(self.counts_line())]
        with self.lock:
            for job_id, follow in self.running.values():
                rows = read_rows(self.runs / job_id / "train.csv")
                if rows:
                    row = rows[-1]
                    steps = int(float(row.get("steps") or 0))
                    lines.append(Text(f"  {follow.label}: {steps}/{follow.total} steps, {summary(row)}"))
                else:
                    lines.append(Text(f"  {follow.label}: starting"))
        return Group(*lines)


def _results_table(results, title: str) -> Table:
    table = Table(title=escape(title))
    for col in ("job", "status", "return", "cost", "feasible", "record / error"):
        table.add_column(col, overflow="fold")
    for res in results:
        s = res.summary
        table.add_row(
            escape(res.job.label),
            res.status,
            f"{s['return']:.2f}" if s else "",
            f"{s['cost']:.2f}" if s else "",
            ("yes" if s["feasible"] else "NO") if s else "",
            escape(res.record or (res.error or "")),
        )
    return table


def train_cmd(
    agent: str = typer.Argument(..., help="Baseline agent: ppo, ppo_lagrangian, pid_lagrangian, cvar_ppo, ..."),
    task: str = typer.Option(..., "--task", help="Task id."),
    budget: str = typer.Option("smoke", "--budget", help="Budget tier of the task (smoke, full, ...)."),
    seed: int = typer.Option(0, "--seed", help="Training seed."),
    out: Path = typer.Option(Path("runs/train"), "--out", help="Output folder (records/, runs/, jobs/)."),
    eval_seed: int = typer.Option(0, "--eval-seed", help="Root of the evaluation seeds."),
    set_: list[str] = typer.Option([], "--set", help="Hyper-parameter override key=value (repeatable)."),
    force: bool = typer.Option(False, "--force", help="Run the job again even if its record exists."),
) -> None:
    """Train AGENT on one task within a budget tier, export it and score it into a result record."""
    from safebench.cli_tasks import check_budget, wide
    from safebench.progress import TrainingProgress, observing
    from safebench.registry import RegistryError, spec
    from safebench.runner import RUNS, InlineExecutor, Job, SweepError, finished, run_sweep

    try:
        check_budget(budget, [spec(task).id])
        job = Job(task, agent=agent, seed=seed, budget=budget, eval_root_seed=eval_seed,
                  overrides=tuple(sorted(_parse_sets(set_).items())))  # fmt: skip
        job_id = job.id  # validates agent, task, tier and hyper-parameters before any work
    except (SweepError, RegistryError, ValueError) as exc:
        _fail(str(exc))
    if force:
        forget_job(out, job_id)
    steps = spec(task).budgets[budget].steps
    if finished(out, job_id, job) is not None:  # no bar for a job that will not run: it would sit at 0 steps
        results = run_sweep([job], out, InlineExecutor())
    else:
        with TrainingProgress(job.label, steps, console) as follow, observing(follow):
            results = run_sweep([job], out, InlineExecutor())
    res = results[0]
    wide(console).print(_results_table(results, f"train: {job.label}"))
    if res.status == "failed":
        _fail(res.error or "job failed", code=1)
    if res.status == "skipped":
        console.print("finished before: not run again (--force runs it again)", highlight=False, markup=False)
    run_dir = out / RUNS / job_id
    for label, path in (
        ("record", out / "records" / f"{res.record}.json"),
        ("submission", run_dir / "submission" / "policy.json"),
        ("checkpoint", run_dir / "checkpoint" / "policy.json"),
    ):
        if path.exists():
            console.print(f"{label + ':':<12}{path}", highlight=False, soft_wrap=True, markup=False)


def sweep_cmd(
    file: Path = typer.Argument(..., help="A baselines/<agent>.toml or a sweep TOML file."),
    executor: str = typer.Option("local", "--executor", help="local (one job per core), ray, or inline."),
    out: Path = typer.Option(Path("runs/sweep"), "--out", help="Output folder (records/, runs/, jobs/)."),
    budget: str = typer.Option(None, "--budget", help="Budget tier (overrides the file)."),
    seeds: str = typer.Option(None, "--seeds", help="Comma-separated seeds (overrides the file)."),
    task: list[str] = typer.Option([], "--task", help="Only these tasks (repeatable; overrides the file)."),
    tag: list[str] = typer.Option([], "--tag", help="Only tasks with these tags (repeatable; overrides the file)."),
    workers: int = typer.Option(None, "--workers", help="Parallel jobs (default: the number of cores)."),
    dry_run: bool = typer.Option(
        False,
        "--dry-run",
        help="Run nothing: list each job as done or to run, with its env steps and the core-hours it needs at "
        "the training rate of this folder's records (and --rates folders') of the same task and agent.",
    ),
    rates: list[Path] = typer.Option(
        [],
        "--rates",
        exists=True,
        file_okay=False,
        help="With --dry-run: a records folder, sweep folder or folder of sweep folders (runs/calibrate) to "
        "measure training rates from, beside --out's (repeatable).",
    ),
) -> None:
    """Run every (task, agent or policy, seed) job of a sweep; finished jobs are skipped (resume by re-running)."""
    from rich.live import Live

    from safebench.agents.common import AgentConfigError
    from safebench.cli_tasks import check_budget, check_tags, did_you_mean, wide
    from safebench.registry import RegistryError, list_tasks, spec
    from safebench.runner import SweepError, expand_jobs, load_sweep, make_executor, run_sweep

    try:
        sweep = load_sweep(file)
        seed_list = [int(s) for s in seeds.split(",")] if seeds else sweep.get("seeds", [0])
        tasks, tags = (task, tag) if (task or tag) else (sweep.get("tasks", []), sweep.get("tags", []))
        # An unknown tag must not widen the sweep to every task (no tasks means all of them).
        check_tags(tags)
        tier = budget or sweep.get("budget", "smoke")
        tagged = [s.id for t in tags for s in list_tasks(t)]
        picked = list(tasks) + tagged if (tasks or tags) else [s.id for s in list_tasks()]
        # Tasks of a track that lack the tier are listed as not applicable (expand_jobs); none having it
        # is a mistyped tier, named with the close ones.
        if not any(tier in spec(t).budgets for t in picked):
            tiers = {b for t in picked for b in spec(t).budgets}
            _fail(f"no task of the sweep has budget tier {tier!r}.{did_you_mean(tier, tiers)}")
        check_budget(tier, tasks)  # a task named on purpose must have the tier
        jobs, unsupported = expand_jobs(
            agents=sweep.get("agents", []),
            policies=sweep.get("policies", []),
            tasks=tasks,
            tags=tags,
            seeds=seed_list,
            budget=tier,
            eval_root_seed=int(sweep.get("eval_root_seed", 0)),
            overrides=sweep.get("overrides"),
        )
        for job in jobs:
            job.id  # noqa: B018 - every job's hyper-parameters resolve before anything runs
        ex = make_executor(executor, workers)
    except (SweepError, RegistryError, AgentConfigError, ValueError) as exc:
        _fail(str(exc))
    for pair in unsupported:
        console.print(f"[dim]{escape(f'not applicable: {pair}')}[/dim]")
    if rates and not dry_run:
        _fail("--rates goes with --dry-run (it only estimates what a sweep would cost)")
    if out.exists() and not out.is_dir():
        _fail(f"--out {out} is a file; a sweep writes into a folder (records/, runs/, jobs/)")
    if dry_run:
        from safebench.cli_common import print_plan

        print_plan(jobs, out, rates)
        return
    counts = {"done": 0, "skipped": 0, "running": 0, "failed": 0}
    started: set[int] = set()
    total = len(jobs)

    def line() -> str:
        return (
            f"jobs: {counts['done']} done, {counts['skipped']} skipped, {counts['running']} running, "
            f"{counts['failed']} failed, {total - sum(counts.values())} waiting (of {total})"
        )

    follower = SweepFollower(out, console, line)
    stop = threading.Event()

    def poll_lines() -> None:  # not a terminal: one line per training iteration, as the CSVs grow
        while not stop.wait(2.0):
            follower.poll()

    poller = None if console.is_terminal else threading.Thread(target=poll_lines, daemon=True)
    # Not a terminal: no live display (its last frame would run into the table), the poller's lines instead.
    live_view = Live(follower, console=console, refresh_per_second=4) if console.is_terminal else nullcontext()
    with live_view as live:

        def on_event(kind, job, res) -> None:
            if kind == "start":
                counts["running"] += 1
                started.add(id(job))
                follower.start(job)
            else:
                if id(job) in started:  # skipped jobs (and ones that fail to resolve) never start
                    started.discard(id(job))
                    counts["running"] -= 1
                    follower.end(job)
                counts[{"ok": "done", "skipped": "skipped", "failed": "failed"}[res.status]] += 1
                if res.status == "failed":
                    console.print(f"[red]failed[/red] {escape(f'{job.label}: {res.error}')}")
            if live is not None:
                live.refresh()

        if poller is not None:
            poller.start()
        try:
            results = run_sweep(jobs, out, ex, on_event)
        except (SweepError, ValueError) as exc:
            _fail(str(exc))
        finally:
            stop.set()
            if poller is not None:
                poller.join()
    wide(console).print(_results_table([r for r in results if r.status != "skipped"], f"sweep {file.name} -> {out}"))
    console.print(line())
    if any(r.status == "failed" for r in results):
        raise typer.Exit(1)


def register(app: typer.Typer) -> None:
    app.command("train")(train_cmd)
    app.command("sweep")(sweep_cmd)
