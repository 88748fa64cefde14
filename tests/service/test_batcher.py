"""DynamicBatcher with plain Python batch functions (our component, real functions, no mocks)."""

from __future__ import annotations

import asyncio
import threading
import time

import pytest

from service.batcher import DynamicBatcher
from service.errors import DeadlineExceeded, NotReady, Overloaded


class Recorder:
    """A batch function that doubles its inputs and remembers every batch it saw."""

    def __init__(self, block_s: float = 0.0, fail_on: object = None) -> None:
        self.batches: list[list[int]] = []
        self.block_s = block_s
        self.fail_on = fail_on
        self.started = threading.Event()

    def __call__(self, items: list[int]) -> list[int]:
        self.started.set()
        self.batches.append(list(items))
        if self.block_s:
            time.sleep(self.block_s)
        if self.fail_on in items:
            raise ValueError(f"bad item {self.fail_on}")
        return [2 * x for x in items]


def run(coro):
    return asyncio.run(coro)


def test_concurrent_items_share_one_batch_in_order():
    async def main():
        fn = Recorder()
        b = DynamicBatcher(fn, max_batch_size=8, max_delay_ms=200)
        await b.start()
        done = await asyncio.gather(*(b.submit(i) for i in range(5)))
        await b.close()
        return fn, done

    fn, done = run(main())
    assert [d.value for d in done] == [0, 2, 4, 6, 8]
    assert fn.batches == [[0, 1, 2, 3, 4]]
    assert all(d.batch_size == 5 for d in done)


def test_batches_never_exceed_max_batch_size():
    async def main():
        fn = Recorder()
        b = DynamicBatcher(fn, max_batch_size=3, max_delay_ms=100)
        await b.start()
        done = await asyncio.gather(*(b.submit(i) for i in range(7)))
        await b.close()
        return fn, done

    fn, done = run(main())
    assert [d.value for d in done] == [2 * i for i in range(7)]
    assert [len(x) for x in fn.batches] == [3, 3, 1]


def test_a_lone_client_does_not_pay_the_delay():
    async def main():
        fn = Recorder()
        b = DynamicBatcher(fn, max_batch_size=4, max_delay_ms=300)
        await b.start()
        waits = []
        for i in range(3):  # one client, one frame at a time, quiet spells longer than the delay
            started = time.monotonic()
            await b.submit(i)
            waits.append(time.monotonic() - started)
            await asyncio.sleep(0.35)
        await b.close()
        return fn, waits

    fn, waits = run(main())
    assert fn.batches == [[0], [1], [2]]
    assert max(waits) < 0.2  # none of them sat out the 300 ms window


def test_items_arriving_close_together_still_wait_for_company():
    async def main():
        fn = Recorder()
        b = DynamicBatcher(fn, max_batch_size=4, max_delay_ms=300)
        await b.start()
        await b.submit(0)  # after a quiet spell: goes alone at once
        second = asyncio.ensure_future(b.submit(1))  # right behind it: waits for company
        await asyncio.sleep(0.05)
        third = asyncio.ensure_future(b.submit(2))
        done = await asyncio.gather(second, third)
        await b.close()
        return fn, done

    fn, done = run(main())
    assert fn.batches == [[0], [1, 2]]
    assert all(d.batch_size == 2 for d in done)


def test_zero_delay_takes_only_what_is_queued():
    async def main():
        fn = Recorder()
        b = DynamicBatcher(fn, max_batch_size=8, max_delay_ms=0)
        await b.start()
        first = await b.submit(1)
        second = await b.submit(2)
        await b.close()
        return fn, first, second

    fn, first, second = run(main())
    assert fn.batches == [[1], [2]]
    assert first.batch_size == second.batch_size == 1


def test_full_queue_rejects_with_retry_after():
    async def main():
        fn = Recorder(block_s=0.3)
        b = DynamicBatcher(fn, max_batch_size=1, max_delay_ms=0, max_queue_size=2)
        await b.start()
        running = asyncio.ensure_future(b.submit(0))
        await asyncio.to_thread(fn.started.wait, 5)  # item 0 is in the worker, the queue is empty
        queued = [asyncio.ensure_future(b.submit(i)) for i in (1, 2)]
        await asyncio.sleep(0)
        with pytest.raises(Overloaded) as info:
            await b.submit(3)
        results = await asyncio.gather(running, *queued)
        await b.close()
        return fn, info.value, results

    fn, error, results = run(main())
    assert error.retry_after_s >= 1
    assert [r.value for r in results] == [0, 2, 4]
    assert [3] not in fn.batches


def test_expired_item_is_never_computed():
    async def main():
        fn = Recorder(block_s=0.3)
        b = DynamicBatcher(fn, max_batch_size=1, max_delay_ms=0)
        await b.start()
        running = asyncio.ensure_future(b.submit(0))
        await asyncio.to_thread(fn.started.wait, 5)
        with pytest.raises(DeadlineExceeded):
            await b.submit(1, timeout_s=0.05)
        await running
        depth_after = b.queue_depth
        await b.close()
        return fn, depth_after

    fn, depth_after = run(main())
    assert fn.batches == [[0]]
    assert depth_after == 0


def test_cancelled_caller_is_skipped():
    async def main():
        fn = Recorder(block_s=0.2)
        b = DynamicBatcher(fn, max_batch_size=1, max_delay_ms=0)
        await b.start()
        running = asyncio.ensure_future(b.submit(0))
        await asyncio.to_thread(fn.started.wait, 5)
        gone = asyncio.ensure_future(b.submit(1))
        await asyncio.sleep(0.01)
        gone.cancel()
        await running
        await b.submit(2)
        await b.close()
        return fn

    assert run(main()).batches == [[0], [2]]


def test_one_bad_item_fails_alone():
    async def main():
        fn = Recorder(fail_on=13)
        b = DynamicBatcher(fn, max_batch_size=4, max_delay_ms=100)
        await b.start()
        outcomes = await asyncio.gather(*(b.submit(i) for i in (1, 13, 3)), return_exceptions=True)
        await b.close()
        return outcomes

    ok1, bad, ok3 = run(main())
    assert ok1.value == 2 and ok3.value == 6
    assert isinstance(bad, ValueError) and "13" in str(bad)


def test_event_loop_answers_while_a_batch_runs():
    async def main():
        fn = Recorder(block_s=0.4)
        b = DynamicBatcher(fn, max_batch_size=1, max_delay_ms=0)
        await b.start()
        job = asyncio.ensure_future(b.submit(5))
        await asyncio.to_thread(fn.started.wait, 5)
        await asyncio.sleep(0.01)  # the loop is free: this returns while the worker still sleeps
        ticked_before_done = not job.done()
        await job
        await b.close()
        return ticked_before_done

    assert run(main())


def test_close_finishes_queued_work_then_refuses():
    async def main():
        fn = Recorder(block_s=0.1)
        b = DynamicBatcher(fn, max_batch_size=2, max_delay_ms=0)
        await b.start()
        jobs = [asyncio.ensure_future(b.submit(i)) for i in range(5)]
        await asyncio.sleep(0)
        await b.close()
        with pytest.raises(NotReady):
            await b.submit(9)
        return [d.value for d in await asyncio.gather(*jobs)]

    assert run(main()) == [0, 2, 4, 6, 8]


def test_invalid_settings_are_refused():
    with pytest.raises(ValueError, match="max_batch_size"):
        DynamicBatcher(lambda xs: xs, max_batch_size=0)
