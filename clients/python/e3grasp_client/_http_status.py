"""The REST error mapping: an HTTP error response → the client's error tree (``_errors.py``).

413 → ``PayloadTooLarge``; 503 → ``Overloaded`` (``error.code == "overloaded"``, with Retry-After) or
``ServerUnavailable``; 504 → ``DeadlineExceeded``; other 4xx → ``InvalidRequest`` (``error.field``);
other 5xx → ``ServerError``.
"""

from __future__ import annotations

import httpx

from e3grasp_client._errors import (
    DeadlineExceeded,
    InvalidRequest,
    Overloaded,
    PayloadTooLarge,
    ServerError,
    ServerUnavailable,
)


def _retry_after(response: httpx.Response) -> float | None:
    value = response.headers.get("retry-after")
    try:
        return float(value) if value is not None else None
    except ValueError:
        return None


def raise_for_response(response: httpx.Response) -> None:
    """Map an error response to the client's error tree."""
    if response.status_code < 400:
        return
    try:
        error = response.json().get("error", {})
    except (ValueError, AttributeError):
        error = {}
    message = str(error.get("message") or response.text[:200] or response.reason_phrase)
    code, status = error.get("code", ""), response.status_code
    if status == 413:
        raise PayloadTooLarge(message)
    if status == 503:
        if code == "overloaded":
            raise Overloaded(message, _retry_after(response))
        raise ServerUnavailable(message)
    if status == 504:
        raise DeadlineExceeded(message)
    if 400 <= status < 500:
        raise InvalidRequest(message, error.get("field"))
    raise ServerError(f"HTTP {status}: {message}")
