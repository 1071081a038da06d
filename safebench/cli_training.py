"""`safebench train` and `safebench sweep`: train baselines under a task's budget, run many jobs.

``safebench train AGENT --task ID --budget smoke --seed S --out DIR`` runs one
job in this process (train, export, score) and prints its result;
``safebench sweep FILE --executor local|ray --out DIR`` runs every job of a
baseline or sweep TOML file (see :mod:`safebench.runner`), skipping those
whose record exists, with a live count of jobs done / running / failed.
"""

from __future__ import annotations

import tomllib
from pathlib import Path

import typer
from rich.console import Console
from rich.markup import escape
from rich.table import Table

console = Console()


def _fail(message: str, code: int = 2):
    Console(stderr=True).print(f"[red]error:[/red] {escape(message)}", markup=True, highlight=False, soft_wrap=True)
    raise typer.Exit(code)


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
) -> None:
    """Train AGENT on one task within a budget tier, export it and score it into a result record."""
    from safebench.registry import RegistryError
    from safebench.runner import InlineExecutor, Job, SweepError, run_sweep

    try:
        job = Job(task, agent=agent, seed=seed, budget=budget, eval_root_seed=eval_seed,
                  overrides=tuple(sorted(_parse_sets(set_).items())))  # fmt: skip
        job.id  # noqa: B018 - validates agent, task, tier and hyper-parameters before any work
    except (SweepError, RegistryError, ValueError) as exc:
        _fail(str(exc))
    with console.status(escape(f"training {job.label}")):
        results = run_sweep([job], out, InlineExecutor())
    res = results[0]
    console.print(_results_table(results, f"train: {job.label}"))
    if res.status == "failed":
        _fail(res.error or "job failed", code=1)
    if res.status == "ok":
        record = out / "records" / f"{res.record}.json"
        console.print(escape(f"record: {record}"))


def sweep_cmd(
    file: Path = typer.Argument(..., help="A baselines/<agent>.toml or a sweep TOML file."),
    executor: str = typer.Option("local", "--executor", help="local (one job per core), ray, or inline."),
    out: Path = typer.Option(Path("runs/sweep"), "--out", help="Output folder (records/, runs/, jobs/)."),
    budget: str = typer.Option(None, "--budget", help="Budget tier (overrides the file)."),
    seeds: str = typer.Option(None, "--seeds", help="Comma-separated seeds (overrides the file)."),
    task: list[str] = typer.Option([], "--task", help="Only these tasks (repeatable; overrides the file)."),
    tag: list[str] = typer.Option([], "--tag", help="Only tasks with these tags (repeatable; overrides the file)."),
    workers: int = typer.Option(None, "--workers", help="Parallel jobs (default: the number of cores)."),
) -> None:
    """Run every (task, agent or policy, seed) job of a sweep; finished jobs are skipped (resume by re-running)."""
    from rich.live import Live

    from safebench.agents.common import AgentConfigError
    from safebench.registry import RegistryError
    from safebench.runner import SweepError, expand_jobs, load_sweep, make_executor, run_sweep

    try:
        sweep = load_sweep(file)
        seed_list = [int(s) for s in seeds.split(",")] if seeds else sweep.get("seeds", [0])
        tasks, tags = (task, tag) if (task or tag) else (sweep.get("tasks", []), sweep.get("tags", []))
        jobs, unsupported = expand_jobs(
            agents=sweep.get("agents", []),
            policies=sweep.get("policies", []),
            tasks=tasks,
            tags=tags,
            seeds=seed_list,
            budget=budget or sweep.get("budget", "smoke"),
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
    counts = {"done": 0, "skipped": 0, "running": 0, "failed": 0}
    started: set[int] = set()
    total = len(jobs)

    def line() -> str:
        return (
            f"jobs: {counts['done']} done, {counts['skipped']} skipped, {counts['running']} running, "
            f"{counts['failed']} failed, {total - sum(counts.values())} waiting (of {total})"
        )

    with Live(line(), console=console, refresh_per_second=4, transient=False) as live:

        def on_event(kind, job, res) -> None:
            if kind == "start":
                counts["running"] += 1
                started.add(id(job))
            else:
                if id(job) in started:  # skipped jobs (and ones that fail to resolve) never start
                    started.discard(id(job))
                    counts["running"] -= 1
                counts[{"ok": "done", "skipped": "skipped", "failed": "failed"}[res.status]] += 1
                if res.status == "failed":
                    live.console.print(f"[red]failed[/red] {escape(f'{job.label}: {res.error}')}")
            live.update(line())

        try:
            results = run_sweep(jobs, out, ex, on_event)
        except (SweepError, ValueError) as exc:
            _fail(str(exc))
    console.print(_results_table([r for r in results if r.status != "skipped"], f"sweep {file.name} -> {out}"))
    console.print(line())
    if any(r.status == "failed" for r in results):
        raise typer.Exit(1)


def register(app: typer.Typer) -> None:
    app.command("train")(train_cmd)
    app.command("sweep")(sweep_cmd)
