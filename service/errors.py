"""Domain errors of the service; each transport maps them to its own status codes in one place.

ServiceError
├── InvalidInput(field, reason)  → REST 422 · gRPC INVALID_ARGUMENT
├── PayloadTooLarge(limit)       → REST 413 · gRPC RESOURCE_EXHAUSTED
├── Overloaded(retry_after_s)    → REST 503 + Retry-After · gRPC RESOURCE_EXHAUSTED + retry-after
├── DeadlineExceeded             → REST 504 · gRPC DEADLINE_EXCEEDED
├── NotFound(field, reason)      → REST 404 · gRPC NOT_FOUND (a named resource: a shared-memory region)
└── NotReady                     → REST 503 · gRPC UNAVAILABLE (warming up or draining)
"""

from __future__ import annotations


class ServiceError(Exception):
    """Root of the errors a request can end with (anything else is a bug → 500 / INTERNAL)."""

    def __init__(self, message: str) -> None:
        super().__init__(message)
        self.message = message


class InvalidInput(ServiceError):
    """The request is malformed; ``field`` names the part at fault (e.g. ``"depth"``, ``"intrinsics.fx"``)."""

    def __init__(self, field: str, reason: str) -> None:
        super().__init__(f"{field}: {reason}")
        self.field = field
        self.reason = reason


class PayloadTooLarge(ServiceError):
    """The request (or one image in it) exceeds a configured size cap."""

    def __init__(self, message: str, field: str = "body") -> None:
        super().__init__(message)
        self.field = field


class Overloaded(ServiceError):
    """The batcher's queue is full; the client should retry after ``retry_after_s`` seconds."""

    def __init__(self, retry_after_s: int) -> None:
        super().__init__(f"server overloaded: request queue is full, retry after {retry_after_s} s")
        self.retry_after_s = retry_after_s


class DeadlineExceeded(ServiceError):
    """The request's deadline passed before its result was ready (expired requests are never computed)."""


class NotReady(ServiceError):
    """The server is warming up or draining and takes no new work."""


class NotFound(ServiceError):
    """A lifecycle call names something that does not exist (``field`` names the part: e.g. ``"name"``)."""

    def __init__(self, field: str, reason: str) -> None:
        super().__init__(f"{field}: {reason}")
        self.field = field
        self.reason = reason
