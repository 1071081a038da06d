"""What the ``safebench`` sub-command modules share: one way to stop with a readable error, the dry-run listing."""

from __future__ import annotations

from typing import NoReturn

import typer
from rich.console import Console
from rich.markup import escape


def fail(message: str, code: int = 2) -> NoReturn:
    """Print ``error: message`` on stderr and exit with ``code``.

    The message is escaped: it often quotes a path, a task id or an exception,
    and a ``[...]`` in them must print as written, not be read as rich markup.
    """
    Console(stderr=True).print(f"[red]error:[/red] {escape(message)}", markup=True, highlight=False, soft_wrap=True)
    raise typer.Exit(code)


def print_plan(jobs, out_dir, rate_folders=()) -> None:
    """A sweep's or calibration's dry run: one line per job, then the summary; an unreadable folder is one message."""
    from safebench.plan import describe, plan_sweep, summary

    try:
        planned = plan_sweep(jobs, out_dir, rate_folders)
    except OSError as exc:
        fail(f"cannot read {exc.filename or out_dir}: {exc.strerror or exc}")
    for p in planned:
        typer.echo(describe(p))
    typer.echo(summary(planned))
