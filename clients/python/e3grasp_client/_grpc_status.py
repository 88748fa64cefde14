"""The gRPC error mapping: a status (unary call) or a stream's in-band ``Error`` → the client's error tree.

INVALID_ARGUMENT and NOT_FOUND → ``InvalidRequest`` (the ``e3grasp-field`` trailer names the field);
RESOURCE_EXHAUSTED → ``Overloaded`` (with ``retry-after``) or ``PayloadTooLarge``; DEADLINE_EXCEEDED →
``DeadlineExceeded``; UNAVAILABLE and server-side CANCELLED → ``ServerUnavailable``; anything else →
``ServerError``. The REST twin is ``_http_status.py``.
"""

from __future__ import annotations

from collections.abc import Iterator
from contextlib import contextmanager

import grpc

from e3grasp_client._errors import (
    DeadlineExceeded,
    E3GraspError,
    InvalidRequest,
    Overloaded,
    PayloadTooLarge,
    ServerError,
    ServerUnavailable,
)
from e3grasp_client.wire import pb


def _metadata(err: grpc.RpcError) -> dict[str, str]:
    try:
        return dict(err.trailing_metadata() or ())
    except Exception:  # noqa: BLE001 - some errors (e.g. channel closed) carry no metadata
        return {}


def error_from_rpc(err: grpc.RpcError) -> E3GraspError:
    """Map a gRPC error to the client's error tree."""
    code, details = err.code(), err.details() or ""
    meta = _metadata(err)
    if code in (grpc.StatusCode.INVALID_ARGUMENT, grpc.StatusCode.NOT_FOUND):
        return InvalidRequest(details, meta.get("e3grasp-field") or details.split(":")[0] or None)
    if code == grpc.StatusCode.RESOURCE_EXHAUSTED:
        if "retry-after" in meta:
            return Overloaded(details, float(meta["retry-after"]))
        return PayloadTooLarge(details)
    if code == grpc.StatusCode.DEADLINE_EXCEEDED:
        return DeadlineExceeded(details or "deadline exceeded")
    if code == grpc.StatusCode.UNAVAILABLE:
        return ServerUnavailable(details or "unavailable")
    if code == grpc.StatusCode.CANCELLED:
        # This client never cancels a unary call itself: a CANCELLED status means the server dropped the
        # call before its handler took it (grpc-core does this to calls still arriving when a draining
        # server stops). Nothing was computed, so it is as retryable as UNAVAILABLE.
        return ServerUnavailable(f"call cancelled by the server (draining or restarting?): {details}")
    return ServerError(f"{code.name}: {details}")


@contextmanager
def rpc_errors() -> Iterator[None]:
    """Raise a ``grpc.RpcError`` (sync or ``grpc.aio``) as the client's error (:func:`error_from_rpc`)."""
    try:
        yield
    except grpc.RpcError as err:
        raise error_from_rpc(err) from None


def stream_error(error: pb.Error) -> E3GraspError:
    kinds: dict[str, type[E3GraspError]] = {
        "RESOURCE_EXHAUSTED": Overloaded,
        "DEADLINE_EXCEEDED": DeadlineExceeded,
        "UNAVAILABLE": ServerUnavailable,
    }
    if error.code == "INVALID_ARGUMENT":
        return InvalidRequest(error.message, error.field or None)
    if error.code == "RESOURCE_EXHAUSTED" and error.field:
        return PayloadTooLarge(error.message)
    return kinds.get(error.code, ServerError)(error.message)
