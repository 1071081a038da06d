"""`safebench calibrate TASK`: measure a task's reference points into its card (resumable)."""

from __future__ import annotations

import json
from pathlib import Path

import typer
from rich.console import Console

from safebench.cli_common import fail as _fail

console = Console()


def calibrate_cmd(
    task_id: str = typer.Argument(..., help="Task id, e.g. PandaReach-Level1-v1."),
    budget: str = typer.Option("standard", "--budget", help="Budget tier of the trained references."),
    seeds: int = typer.Option(3, "--seeds", min=1, help="Training seeds of the trained references (0..n-1)."),
    out: Path = typer.Option(None, "--out", help="Run folder (records/, runs/, jobs/); default runs/calibrate/<task>."),
    references: str = typer.Option(
        None,
        "--references",
        help="Comma-separated subset of random,zero,scripted,trot (the Ant's gait),bound (the HalfCheetah's),lp,ppo "
        "and the constrained baselines ppo_lagrangian,pid_lagrangian,cvar_ppo,safe_mixture (default: all the task has but the constrained "
        "baselines, which run only when named; safe_mixture needs the task's scripted controller; with --out a "
        "sweep's folder, the sweep's records of the same jobs (same tier and seeds, evaluation root seed 0, no "
        "overrides) are reused, not trained again).",
    ),
    executor: str = typer.Option("inline", "--executor", help="inline, local (one job per core) or ray."),
    workers: int = typer.Option(None, "--workers", help="Parallel jobs for local / ray."),
    cards_dir: Path = typer.Option(None, "--cards", help="Card folder (default: the built-in tasks/cards)."),
    dry_run: bool = typer.Option(
        False,
        "--dry-run",
        help="Run nothing and write no card: list each reference job as done (its record is in --out, reused) "
        "or to run, with the core-hours it needs at the training rate of --out's records.",
    ),
) -> None:
    """Run random, zero, scripted, the body's gait (trot, bound), lp and unconstrained ppo on a task and write their
    references into its card.

    Jobs whose records exist in --out are skipped: rerun the same command to resume.
    """
    from safebench.calibrate import CalibrationError, calibrate
    from safebench.registry import RegistryError, spec
    from safebench.runner import SweepError, make_executor

    try:
        spec(task_id)
        names = [n.strip() for n in references.split(",") if n.strip()] if references else None
        ex = make_executor(executor, workers)
        out = out or Path("runs/calibrate") / task_id.replace("/", "__")
        if out.exists() and not out.is_dir():
            _fail(f"--out {out} is a file; a calibration writes into a folder (records/, runs/, jobs/)")
        if dry_run:
            _dry_run(task_id, names, budget, list(range(seeds)), out)
            return
        result = calibrate(
            task_id,
            references=names,
            budget=budget,
            seeds=list(range(seeds)),
            out_dir=out,
            executor=ex,
            card_dir=cards_dir,
        )
    except (CalibrationError, RegistryError, SweepError, ValueError) as exc:
        _fail(str(exc))
    for line in result.failed:
        console.print(f"[red]failed[/red] {line}")
    card = result.card
    console.print(
        json.dumps(
            {"references": card["references"], "checks": card["checks"], "compute": card["compute"]},
            indent=2,
            sort_keys=True,
        )
    )
    console.print(f"card: {result.card_path}")
    if result.failed:
        raise typer.Exit(1)


def _dry_run(task_id: str, names: list[str] | None, budget: str, seeds: list[int], out: Path) -> None:
    from safebench.calibrate import OPT_IN, available_references, calibration_jobs
    from safebench.cli_common import print_plan
    from safebench.registry import spec

    names = names if names is not None else [n for n in available_references(spec(task_id)) if n not in OPT_IN]
    jobs = calibration_jobs(task_id, names, budget, seeds)
    print_plan([job for group in jobs.values() for job in group], out)


def register(app: typer.Typer) -> None:
    app.command("calibrate")(calibrate_cmd)
