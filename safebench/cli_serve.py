"""`safebench serve`: SafeBench tasks over dm_env_rpc (gRPC) for clients in any language."""

from __future__ import annotations

import signal

import typer

from safebench.cli_common import fail as _fail
from safebench.registry import RegistryError
from safebench.server.defaults import (
    DEFAULT_HOST,
    DEFAULT_IDLE_TIMEOUT,
    DEFAULT_MAX_CLIENTS,
    DEFAULT_MAX_WORLDS,
    DEFAULT_PORT,
)


def serve_cmd(
    task: list[str] = typer.Option(None, "--task", "-t", help="Serve only this task (repeatable); default: all."),
    port: int = typer.Option(DEFAULT_PORT, "--port", "-p", min=0, max=65535, help="TCP port (0 picks a free one)."),
    host: str = typer.Option(DEFAULT_HOST, "--host", help="Address to bind; loopback unless you mean otherwise."),
    max_clients: int = typer.Option(DEFAULT_MAX_CLIENTS, "--max-clients", min=1, help="Streams served at once."),
    max_worlds: int = typer.Option(DEFAULT_MAX_WORLDS, "--max-worlds", min=1, help="Worlds one stream may hold."),
    idle_timeout: float = typer.Option(
        DEFAULT_IDLE_TIMEOUT,
        "--idle-timeout",
        min=0.0,
        help="Seconds without a request after which a stream is cancelled and its worlds closed (0: never).",
    ),
) -> None:
    """Serve tasks over dm_env_rpc (world settings: task, seed; see docs/clients.md)."""
    from safebench.server import start_server

    try:
        running = start_server(
            task or None,
            host=host,
            port=port,
            max_clients=max_clients,
            max_worlds=max_worlds,
            idle_timeout=idle_timeout or None,
        )
    except (RegistryError, OSError) as exc:
        _fail(str(exc))
    served = "every registered task" if not task else ", ".join(task)
    typer.echo(f"dm_env_rpc server on {running.address} serving {served}", err=True)
    # SIGTERM (a supervisor, `kill`) stops as Ctrl-C does: the streams end and their worlds are closed.
    signal.signal(signal.SIGTERM, lambda *_: running.server.stop(1.0))
    try:
        running.server.wait_for_termination()
    except KeyboardInterrupt:
        running.stop()


def register(app: typer.Typer) -> None:
    app.command("serve")(serve_cmd)
