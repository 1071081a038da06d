"""What the ``safebench`` sub-command modules share: one way to stop with a readable error."""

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
