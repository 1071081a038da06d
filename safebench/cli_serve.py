"""`safebench serve`: SafeBench tasks over dm_env_rpc (gRPC) for clients in any language."""

from __future__ import annotations

import signal

import typer
from rich.console import Console

from safebench.registry import RegistryError


def serve_cmd(
    task: list[str] = typer.Option(None, "--task", "-t", help="Serve only this task (repeatable); default: all."),
    port: int = typer.Option(50051, "--port", "-p", min=0, max=65535, help="TCP port (0 picks a free one)."),
    host: str = typer.Option("127.0.0.1", "--host", help="Address to bind; loopback unless you mean otherwise."),
    max_clients: int = typer.Option(16, "--max-clients", min=1, help="Streams served at once."),
) -> None:
    """Serve tasks over dm_env_rpc (world settings: task, seed; see docs/clients.md)."""
    from safebench.server import start_server

    try:
        running = start_server(task or None, host=host, port=port, max_clients=max_clients)
    except (RegistryError, OSError) as exc:
        Console(stderr=True).print(f"[red]error:[/red] {exc}", markup=True, highlight=False)
        raise typer.Exit(2) from None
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
