"""Errors of the e3grasp client; both transports map into this one tree, so robot code needs one ``except``.

E3GraspError
├── InvalidRequest(field)       REST 4xx (422/415/400) · gRPC INVALID_ARGUMENT · or refused before sending
├── PayloadTooLarge             REST 413 · gRPC RESOURCE_EXHAUSTED (message size)
├── Overloaded(retry_after_s)   REST 503 + Retry-After · gRPC RESOURCE_EXHAUSTED + retry-after (after retries)
├── DeadlineExceeded            REST 504 · gRPC DEADLINE_EXCEEDED · client-side timeout
├── ServerUnavailable           connection refused/reset · REST 503 not ready · gRPC UNAVAILABLE / CANCELLED
└── ServerError                 any other 5xx / INTERNAL (a server bug: report it)
"""

from __future__ import annotations


class E3GraspError(Exception):
    """Root of every error the client raises."""

    def __init__(self, message: str) -> None:
        super().__init__(message)
        self.message = message


class InvalidRequest(E3GraspError):
    """The request was refused as malformed; ``field`` names the part at fault (e.g. ``"depth"``)."""

    def __init__(self, message: str, field: str | None = None) -> None:
        super().__init__(message)
        self.field = field


class PayloadTooLarge(E3GraspError):
    """The request exceeds the server's size limit (see ``model_info()["server"]["max_request_bytes"]``)."""


class Overloaded(E3GraspError):
    """The server's queue stayed full through every retry; ``retry_after_s`` is its last advice."""

    def __init__(self, message: str, retry_after_s: float | None = None) -> None:
        super().__init__(message)
        self.retry_after_s = retry_after_s


class DeadlineExceeded(E3GraspError):
    """No result within the request's timeout (an expired request is not computed by the server)."""


class ServerUnavailable(E3GraspError):
    """The server cannot be reached, is warming up or is draining."""


class ServerError(E3GraspError):
    """The server failed unexpectedly."""
