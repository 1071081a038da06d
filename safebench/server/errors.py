"""The error a request handler raises; the servicer turns it into the response's ``error`` status.

dm_env_rpc reports a failed request inside the stream (``EnvironmentResponse.error``, a
``google.rpc.Status``) rather than by ending the RPC, so one bad step does not cost the client its
connection or its worlds. The code is a ``grpc.StatusCode``; the message is the env's own where the
env raised it.
"""

from __future__ import annotations

import grpc


class RequestError(Exception):
    """A request the server refuses, with the gRPC status code to report."""

    def __init__(self, code: grpc.StatusCode, message: str):
        super().__init__(message)
        self.code = code
        self.message = message

    @property
    def status_code(self) -> int:
        """The numeric google.rpc.Code (``grpc.StatusCode.value`` is ``(int, name)``)."""
        return int(self.code.value[0])


def invalid(message: str) -> RequestError:
    return RequestError(grpc.StatusCode.INVALID_ARGUMENT, message)


def not_found(message: str) -> RequestError:
    return RequestError(grpc.StatusCode.NOT_FOUND, message)


def precondition(message: str) -> RequestError:
    return RequestError(grpc.StatusCode.FAILED_PRECONDITION, message)
