"""gRPC channel set-up for secured servers: TLS credentials and an API key sent as call metadata.

The server (``service/security.py``) reads the key from ``x-api-key`` metadata; this interceptor adds it
to every call of a channel, unary and streaming alike, so the client's methods need no changes.
"""

from __future__ import annotations

from collections import namedtuple
from collections.abc import Callable, Iterator, Sequence
from typing import Any

import grpc

API_KEY_METADATA = "x-api-key"


class _CallDetails(
    namedtuple("_CallDetails", ("method", "timeout", "metadata", "credentials", "wait_for_ready", "compression")),
    grpc.ClientCallDetails,
):
    """Call details with our metadata added (grpc needs a ClientCallDetails with these six fields)."""


class ApiKeyInterceptor(grpc.UnaryUnaryClientInterceptor, grpc.StreamStreamClientInterceptor):
    """Adds ``x-api-key: <key>`` to the metadata of every call."""

    def __init__(self, api_key: str) -> None:
        if not api_key:
            raise ValueError("api_key must be non-empty")
        self._entry = (API_KEY_METADATA, api_key)

    def _details(self, details: grpc.ClientCallDetails) -> _CallDetails:
        metadata = [*(details.metadata or ()), self._entry]
        return _CallDetails(
            details.method,
            details.timeout,
            metadata,
            details.credentials,
            getattr(details, "wait_for_ready", None),
            getattr(details, "compression", None),
        )

    def intercept_unary_unary(self, continuation: Callable[..., Any], details: grpc.ClientCallDetails,
                              request: Any) -> Any:  # fmt: skip
        return continuation(self._details(details), request)

    def intercept_stream_stream(self, continuation: Callable[..., Any], details: grpc.ClientCallDetails,
                                request_iterator: Iterator[Any]) -> Any:  # fmt: skip
        return continuation(self._details(details), request_iterator)


def open_channel(
    target: str,
    options: Sequence[tuple[str, Any]],
    *,
    tls: bool = False,
    root_certificates: bytes | None = None,
) -> grpc.Channel:
    """A plaintext channel, or a TLS one when ``tls`` or ``root_certificates`` (PEM CA bundle) is given."""
    if tls or root_certificates is not None:
        return grpc.secure_channel(target, grpc.ssl_channel_credentials(root_certificates), options=list(options))
    return grpc.insecure_channel(target, options=list(options))
