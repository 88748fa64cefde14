"""Retry with exponential backoff and full jitter, honouring the server's Retry-After.

The policy decisions (is there time left, is this error worth another try, how long to wait) live in
:class:`Attempts`; :func:`call_with_retry` (sync clients) and :func:`acall_with_retry` (async clients)
are the two loops around it and differ only in how they call and sleep.
"""

from __future__ import annotations

import asyncio
import random
import time
from collections.abc import Awaitable, Callable
from dataclasses import dataclass
from typing import TypeVar

from e3grasp_client._errors import DeadlineExceeded, Overloaded, ServerUnavailable

T = TypeVar("T")
RETRYABLE = (Overloaded, ServerUnavailable)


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


class Attempts:
    """One call's retry state: the deadline and the attempts made so far under a :class:`RetryPolicy`."""

    def __init__(self, policy: RetryPolicy, timeout_s: float | None) -> None:
        self.policy = policy
        self.timeout_s = timeout_s
        self.deadline = None if timeout_s is None else time.monotonic() + timeout_s
        self.failed = 0

    def remaining(self) -> float | None:
        """Seconds left for the next attempt (``None``: no deadline).

        Raises:
            DeadlineExceeded: no time is left.
        """
        if self.deadline is None:
            return None
        remaining = self.deadline - time.monotonic()
        if remaining <= 0:
            raise DeadlineExceeded(f"no result within {self.timeout_s} s")
        return remaining

    def wait_after(self, err: Overloaded | ServerUnavailable) -> float:
        """Seconds to wait before retrying after ``err``.

        Raises:
            Overloaded, ServerUnavailable: ``err`` itself, when the attempts are used up or the wait would
                overrun the deadline.
        """
        self.failed += 1
        if self.failed >= self.policy.max_attempts:
            raise err
        wait = self.policy.delay(self.failed - 1, getattr(err, "retry_after_s", None))
        if self.deadline is not None and time.monotonic() + wait >= self.deadline:
            raise err
        return wait


def call_with_retry(fn: Callable[[float | None], T], policy: RetryPolicy, timeout_s: float | None) -> T:
    """Call ``fn(remaining_timeout_s)`` until it succeeds, fails for good, or the timeout leaves no room.

    Raises:
        The last error; ``DeadlineExceeded`` when no time is left for an attempt.
    """
    attempts = Attempts(policy, timeout_s)
    while True:
        remaining = attempts.remaining()
        try:
            return fn(remaining)
        except RETRYABLE as err:
            time.sleep(attempts.wait_after(err))


async def acall_with_retry(
    fn: Callable[[float | None], Awaitable[T]], policy: RetryPolicy, timeout_s: float | None
) -> T:
    """The asyncio twin of :func:`call_with_retry`: awaits ``fn(remaining_timeout_s)`` and ``asyncio.sleep``."""
    attempts = Attempts(policy, timeout_s)
    while True:
        remaining = attempts.remaining()
        try:
            return await fn(remaining)
        except RETRYABLE as err:
            await asyncio.sleep(attempts.wait_after(err))
