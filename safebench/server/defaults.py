"""The server's defaults, importable without gRPC (the CLI reads them on every start)."""

#: Loopback only unless asked: the server runs arbitrary episodes for whoever connects.
DEFAULT_HOST = "127.0.0.1"
DEFAULT_PORT = 50051
DEFAULT_MAX_CLIENTS = 16
DEFAULT_MAX_WORLDS = 16
DEFAULT_IDLE_TIMEOUT = 600.0
