"""SafeBench tasks over dm_env_rpc (gRPC), so a client in any language gRPC supports can train and be scored.

* :mod:`safebench.server.errors` — the request error that becomes a ``google.rpc.Status`` in a response.
* :mod:`safebench.server.specs` — a task's spaces as dm_env_rpc ``TensorSpec`` messages; packing
  observations and checking actions.
* :mod:`safebench.server.world` — one world: a task's env, its seed and the episode state machine.
* :mod:`safebench.server.servicer` — the ``Environment.Process`` stream: create/join/step/reset/leave/destroy.
* :mod:`safebench.server.runner` — start a gRPC server on a port (localhost by default).
* :mod:`safebench.server.defaults` — host, port and limits, importable without gRPC.

The message layout (world settings, tensor names, shapes, dtypes) is documented in ``docs/clients.md``.
"""

from safebench.server.defaults import DEFAULT_HOST

__all__ = ["DEFAULT_HOST", "start_server"]


def __getattr__(name: str):
    # gRPC is imported on first use, not by `import safebench.server.defaults` (every CLI start).
    if name == "start_server":
        from safebench.server.runner import start_server

        return start_server
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
