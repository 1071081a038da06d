"""The ``safebench`` command.

Commands live in small modules by area, each with ``register(app)``:
``cli_tasks`` (list, info, rollout, bench), ``cli_scoring`` (score, export),
``cli_training`` (train, sweep), ``cli_report`` (report), ``cli_calibrate`` (calibrate), ``cli_video`` (video),
``cli_serve`` (serve).
"""

from __future__ import annotations

import importlib
import logging

import typer

app = typer.Typer(
    name="safebench",
    help="SafeBench: safety benchmark and evaluation suite for safe RL in robotics.",
    no_args_is_help=True,
    add_completion=False,
    pretty_exceptions_enable=False,
    # Click's plain help: flags read as flags (``--trust-code``), where typer's rich panels print ``<bool>``.
    rich_markup_mode=None,
)

COMMAND_MODULES = (
    "safebench.cli_tasks",
    "safebench.cli_scoring",
    "safebench.cli_training",
    "safebench.cli_report",
    "safebench.cli_video",
    "safebench.cli_calibrate",
    "safebench.cli_serve",
)


def _version(value: bool) -> None:
    if value:
        from safebench import __version__

        typer.echo(f"safebench {__version__}")
        raise typer.Exit()


@app.callback()
def _main(
    verbose: bool = typer.Option(False, "--verbose", "-v", help="Log at INFO level."),
    version: bool = typer.Option(
        False, "--version", callback=_version, is_eager=True, help="Print the version and exit."
    ),
) -> None:
    logging.basicConfig(
        level=logging.INFO if verbose else logging.WARNING, format="%(levelname)s %(name)s: %(message)s"
    )


for _module in COMMAND_MODULES:
    importlib.import_module(_module).register(app)


def main() -> None:
    app()


if __name__ == "__main__":
    main()
