"""Dynamic batcher: a bounded queue in front of one inference worker thread.

Requests from both transports go through one :class:`DynamicBatcher`. A batch closes when it holds
``max_batch_size`` items or when ``max_delay_ms`` has passed since its *first* item was queued
(the timer starts at the first request, as Ray Serve's fix in ray-project/ray#36510 does; Triton's
``max_queue_delay_microseconds`` behaves alike). One refinement: a first item that arrived more than
``max_delay_ms`` after the item before it does not wait for company. After such a quiet spell
a companion inside the window is unlikely, and waiting would make a lone client (one robot, one
frame at a time) pay the whole delay on every frame: that is how batching could lower throughput.
Items already queued still join it, and under load first items arrive close together and wait as
before. A full queue raises :class:`Overloaded` at once;
an item whose deadline passed, or whose caller went away, is dropped before compute. The batch
function runs in a single worker thread so the event loop keeps answering health and metrics.

The batcher knows nothing about grasps: it batches any ``Callable[[list[T]], list[R]]``.
"""

from __future__ import annotations

import asyncio
import math
import time
from collections.abc import Callable, Sequence
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from typing import Generic, Protocol, TypeVar

from service.errors import DeadlineExceeded, NotReady, Overloaded

T = TypeVar("T")
R = TypeVar("R")
V = TypeVar("V")

_QUEUED, _RUNNING, _FINISHED = "queued", "running", "finished"
# A cancellation this close to an item's deadline is the deadline (the client's copy of it) firing.
DEADLINE_SLACK_S = 0.05


class BatchObserver(Protocol):
    """Hooks for metrics; every method is called on the event loop thread."""

    def on_queue_depth(self, depth: int) -> None: ...
    def on_batch(self, size: int, compute_s: float) -> None: ...
    def on_expired(self) -> None: ...
    def on_rejected(self) -> None: ...


class _NullObserver:
    def on_queue_depth(self, depth: int) -> None:
        pass

    def on_batch(self, size: int, compute_s: float) -> None:
        pass

    def on_expired(self) -> None:
        pass

    def on_rejected(self) -> None:
        pass


@dataclass
class Completed(Generic[R]):
    """A finished item: its result and how long it spent where.

    Attributes:
        value: what the batch function returned for this item.
        queue_ms: time from submit to the start of its batch.
        compute_ms: wall time of the batch call that produced it.
        batch_size: how many items that call held.
    """

    value: R
    queue_ms: float
    compute_ms: float
    batch_size: int


@dataclass
class _Pending(Generic[T]):
    item: T
    future: asyncio.Future
    enqueued_at: float
    deadline: float | None
    gap_s: float = math.inf  # time since the item queued before this one
    state: str = field(default=_QUEUED)


class DynamicBatcher(Generic[T, R]):
    """Collects concurrent requests into batches for one worker thread.

    Args:
        fn: batch function; gets a list of items and returns one result per item, in order. If it
            raises on a batch of several items, each item is retried alone so one bad item cannot
            fail its neighbours.
        max_batch_size: most items per call (counted in items, i.e. frames).
        max_delay_ms: longest wait for more items, timed from the first item of the batch. 0 = take
            only what is already queued. A first item that came more than this after the previous
            item takes only what is queued.
        max_queue_size: most items waiting (not yet in a batch); one more raises ``Overloaded``.
        debug_delay_ms: extra sleep in the worker before each batch, for drills and tests that need a
            long-running batch; keep 0 in production.
        observer: metrics hooks.

    Example:
        >>> async def demo():
        ...     b = DynamicBatcher(lambda xs: [x * 2 for x in xs], max_batch_size=4, max_delay_ms=5)
        ...     await b.start()
        ...     done = await b.submit(21)
        ...     await b.close()
        ...     return done.value
        >>> asyncio.run(demo())
        42
    """

    def __init__(
        self,
        fn: Callable[[list[T]], Sequence[R]],
        *,
        max_batch_size: int = 4,
        max_delay_ms: float = 5.0,
        max_queue_size: int = 64,
        debug_delay_ms: float = 0.0,
        observer: BatchObserver | None = None,
    ) -> None:
        if max_batch_size < 1:
            raise ValueError(f"max_batch_size must be >= 1, got {max_batch_size}")
        if max_delay_ms < 0 or max_queue_size < 1 or debug_delay_ms < 0:
            raise ValueError("max_delay_ms and debug_delay_ms must be >= 0, max_queue_size >= 1")
        self._fn = fn
        self.max_batch_size = max_batch_size
        self.max_delay_s = max_delay_ms / 1000.0
        self.max_queue_size = max_queue_size
        self._debug_delay_s = debug_delay_ms / 1000.0
        self._observer: BatchObserver = observer or _NullObserver()
        self._queue: asyncio.Queue[_Pending[T] | None] = asyncio.Queue()
        self._executor = ThreadPoolExecutor(max_workers=1, thread_name_prefix="e3grasp-infer")
        self._task: asyncio.Task | None = None
        self._closing = False
        self._waiting = 0  # items queued and not cancelled/expired: the depth the cap applies to
        self._batch_time_s = 0.05  # running estimate of one batch's wall time, for Retry-After
        self._last_arrival = -math.inf

    # ----------------------------------------------------------------- lifecycle
    async def start(self) -> None:
        """Start the batching loop on the running event loop."""
        if self._task is None:
            self._task = asyncio.get_running_loop().create_task(self._loop(), name="e3grasp-batcher")

    async def close(self) -> None:
        """Stop taking items, finish everything already queued, then stop the worker thread."""
        self._closing = True
        if self._task is not None:
            await self._queue.put(None)
            await self._task
            self._task = None
        self._executor.shutdown(wait=True)

    @property
    def queue_depth(self) -> int:
        """Items waiting for a batch."""
        return self._waiting

    @property
    def running(self) -> bool:
        """Whether the loop runs and takes items."""
        return self._task is not None and not self._closing

    def retry_after_s(self) -> int:
        """Seconds a rejected client should wait: the time to work off the current queue, at least 1."""
        batches = self._waiting / self.max_batch_size + 1
        return max(1, math.ceil(batches * self._batch_time_s))

    async def run_in_worker(self, fn: Callable[..., V], *args: object) -> V:
        """Run ``fn(*args)`` in the inference thread, serialised with batches (e.g. warm-up)."""
        return await asyncio.get_running_loop().run_in_executor(self._executor, fn, *args)

    # ----------------------------------------------------------------- submit
    async def submit(self, item: T, timeout_s: float | None = None) -> Completed[R]:
        """Queue one item and wait for its result.

        Args:
            item: passed to the batch function.
            timeout_s: the request's deadline, relative to now; ``None`` = no deadline.

        Raises:
            Overloaded: the queue holds ``max_queue_size`` items.
            DeadlineExceeded: the deadline passed first (if it passed while queued, it was never computed).
            NotReady: the batcher is closing.
            Exception: whatever the batch function raised for this item.
        """
        if self._task is None or self._closing:
            raise NotReady("server is not accepting work (starting or draining)")
        if self._waiting >= self.max_queue_size:
            self._observer.on_rejected()
            raise Overloaded(self.retry_after_s())
        now = time.monotonic()
        if timeout_s is not None and timeout_s <= 0:
            self._observer.on_expired()
            raise DeadlineExceeded("deadline already passed when the request arrived")
        loop = asyncio.get_running_loop()
        deadline = None if timeout_s is None else now + timeout_s
        pending: _Pending[T] = _Pending(item, loop.create_future(), now, deadline, gap_s=now - self._last_arrival)
        self._last_arrival = now
        self._waiting += 1
        self._observer.on_queue_depth(self._waiting)
        self._queue.put_nowait(pending)
        # The deadline is a timer on the loop that fails the item's future, not asyncio.wait_for around a
        # shield: that pair adds a task, a waiter and several callbacks (loop turns) to every request.
        timer = None if timeout_s is None else loop.call_later(timeout_s, self._expire, pending, timeout_s)
        try:
            return await pending.future
        except asyncio.CancelledError:
            # The caller went away (client disconnect, RPC cancelled). A gRPC client's own deadline
            # cancels the call at about the moment ours fires: count that as an expiry too.
            at_deadline = pending.deadline is not None and time.monotonic() >= pending.deadline - DEADLINE_SLACK_S
            self._abandon(pending, expired=at_deadline)
            raise
        finally:
            if timer is not None:
                timer.cancel()

    def _expire(self, pending: _Pending[T], timeout_s: float) -> None:
        """The item's deadline fired while it was queued or computing: fail its caller now."""
        if pending.future.done():
            return
        self._unqueue(pending, expired=True)  # still queued: it will never be computed
        pending.future.set_exception(DeadlineExceeded(f"deadline of {timeout_s * 1000:.0f} ms exceeded"))

    def _abandon(self, pending: _Pending[T], *, expired: bool) -> None:
        self._unqueue(pending, expired=expired)
        if not pending.future.done():
            pending.future.cancel()

    def _unqueue(self, pending: _Pending[T], *, expired: bool) -> None:
        if pending.state == _QUEUED:
            # Still waiting: it will be skipped, never computed.
            pending.state = _FINISHED
            self._waiting -= 1
            self._observer.on_queue_depth(self._waiting)
            if expired:
                self._observer.on_expired()

    # ----------------------------------------------------------------- loop
    async def _loop(self) -> None:
        stop = False
        while not stop:
            first = await self._queue.get()
            if first is None:
                break
            batch = [first]
            # After a quiet spell, take only what is queued (see the module docstring).
            lone = first.gap_s > self.max_delay_s
            close_at = first.enqueued_at + (0.0 if lone else self.max_delay_s)
            while len(batch) < self.max_batch_size:
                remaining = close_at - time.monotonic()
                try:
                    if remaining <= 0:
                        nxt = self._queue.get_nowait()
                    else:
                        nxt = await asyncio.wait_for(self._queue.get(), remaining)
                except (asyncio.QueueEmpty, TimeoutError):
                    break
                if nxt is None:
                    stop = True
                    break
                batch.append(nxt)
            await self._run(batch)
        # Drain: anything queued after the stop marker (cannot happen via submit once closing) fails.
        while not self._queue.empty():
            leftover = self._queue.get_nowait()
            if leftover is not None and not leftover.future.done():
                leftover.future.set_exception(NotReady("server stopped"))

    def _take_live(self, batch: list[_Pending[T]]) -> list[_Pending[T]]:
        """Mark queued items running; drop those already abandoned or past their deadline."""
        now = time.monotonic()
        live = []
        for p in batch:
            if p.state != _QUEUED:
                continue
            self._waiting -= 1
            if p.deadline is not None and now >= p.deadline:
                p.state = _FINISHED
                self._observer.on_expired()
                if not p.future.done():
                    p.future.set_exception(DeadlineExceeded("deadline exceeded while queued; not computed"))
                continue
            p.state = _RUNNING
            live.append(p)
        self._observer.on_queue_depth(self._waiting)
        return live

    async def _run(self, batch: list[_Pending[T]]) -> None:
        live = self._take_live(batch)
        if not live:
            return
        loop = asyncio.get_running_loop()
        started = time.monotonic()
        items = [p.item for p in live]
        outcomes: list[tuple[bool, object]]
        try:
            results = await loop.run_in_executor(self._executor, self._call, items)
            outcomes = [(True, r) for r in results]
        except Exception as batch_error:  # noqa: BLE001 - isolate the item at fault below
            if len(items) == 1:
                outcomes = [(False, batch_error)]
            else:
                outcomes = []
                for item in items:
                    try:
                        alone = await loop.run_in_executor(self._executor, self._call, [item])
                        outcomes.append((True, alone[0]))
                    except Exception as item_error:  # noqa: BLE001
                        outcomes.append((False, item_error))
        compute_s = time.monotonic() - started
        self._batch_time_s = 0.7 * self._batch_time_s + 0.3 * compute_s
        self._observer.on_batch(len(live), compute_s)
        for p, (ok, value) in zip(live, outcomes, strict=True):
            p.state = _FINISHED
            if p.future.done():
                continue
            if ok:
                p.future.set_result(Completed(value, (started - p.enqueued_at) * 1000.0, compute_s * 1000.0, len(live)))
            else:
                p.future.set_exception(value)  # type: ignore[arg-type]

    def _call(self, items: list[T]) -> list[R]:
        if self._debug_delay_s:
            time.sleep(self._debug_delay_s)
        results = list(self._fn(items))
        if len(results) != len(items):
            raise RuntimeError(f"batch function returned {len(results)} results for {len(items)} items")
        return results
