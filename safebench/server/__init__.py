"""SafeBench tasks over dm_env_rpc (gRPC), so a client in any language gRPC supports can train and be scored.

* :mod:`safebench.server.errors` — the request error that becomes a ``google.rpc.Status`` in a response.
* :mod:`safebench.server.specs` — a task's spaces as dm_env_rpc ``TensorSpec`` messages; packing
  observations and checking actions.
* :mod:`safebench.server.world` — one world: a task's env, its seed and the episode state machine.
* :mod:`safebench.server.servicer` — the ``Environment.Process`` stream: create/join/step/reset/leave/destroy.
* :mod:`safebench.server.runner` — start a gRPC server on a port (localhost by default).

The message layout (world settings, tensor names, shapes, dtypes) is documented in ``docs/clients.md``.
"""

from safebench.server.runner import DEFAULT_HOST, start_server

__all__ = ["DEFAULT_HOST", "start_server"]
