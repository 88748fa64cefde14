"""Retry with exponential backoff and full jitter, honouring the server's Retry-After."""

from __future__ import annotations

import random
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import TypeVar

from e3grasp_client._errors import DeadlineExceeded, Overloaded, ServerUnavailable

T = TypeVar("T")


@dataclass(frozen=True)
class RetryPolicy:
    """When and how long to wait before trying again.

    Only ``Overloaded`` (503 / RESOURCE_EXHAUSTED with retry-after) and ``ServerUnavailable``
    (connection failures, 503 not ready, UNAVAILABLE) are retried: they mean "not now", never "never".

    Attributes:
        max_attempts: total tries including the first (1 = no retry).
        backoff_s: base of the exponential backoff (attempt k waits up to backoff_s * 2**k).
        max_backoff_s: cap of one wait.
    """

    max_attempts: int = 4
    backoff_s: float = 0.05
    max_backoff_s: float = 2.0

    def delay(self, attempt: int, retry_after_s: float | None) -> float:
        """Seconds to wait after failed attempt number ``attempt`` (0-based)."""
        if retry_after_s is not None and retry_after_s > 0:
            return float(retry_after_s)
        return random.uniform(0, min(self.max_backoff_s, self.backoff_s * 2**attempt))


def call_with_retry(fn: Callable[[float | None], T], policy: RetryPolicy, timeout_s: float | None) -> T:
    """Call ``fn(remaining_timeout_s)`` until it succeeds, fails for good, or the timeout leaves no room.

    Raises:
        The last error; ``DeadlineExceeded`` when a wait would overrun ``timeout_s``.
    """
    deadline = None if timeout_s is None else time.monotonic() + timeout_s
    attempt = 0
    while True:
        remaining = None if deadline is None else deadline - time.monotonic()
        if remaining is not None and remaining <= 0:
            raise DeadlineExceeded(f"no result within {timeout_s} s")
        try:
            return fn(remaining)
        except (Overloaded, ServerUnavailable) as err:
            attempt += 1
            if attempt >= policy.max_attempts:
                raise
            wait = policy.delay(attempt - 1, getattr(err, "retry_after_s", None))
            if deadline is not None and time.monotonic() + wait >= deadline:
                raise
            time.sleep(wait)
