"""The asyncio twins (``AsyncGraspClient``, ``AsyncGraspGrpcClient``) against a real ``e3grasp serve`` on
loopback: the grasps, errors and health answers of the sync clients, a hundred requests in flight at once,
streams with one result per frame, and the async retry loop.

The server is the service tests' (``tests/service/conftest.launch``: random-init network at 160x96) with a
queue that holds a hundred frames, so the concurrent burst is batched, never refused.
"""

from __future__ import annotations

import asyncio
from collections.abc import AsyncIterator, Iterator
from typing import Any

import numpy as np
import pytest
from e3grasp_client import (
    AsyncGraspClient,
    AsyncGraspGrpcClient,
    DeadlineExceeded,
    DetectResult,
    Frame,
    GraspClient,
    GraspGrpcClient,
    InvalidRequest,
    Overloaded,
    RetryPolicy,
)
from e3grasp_client._retry import acall_with_retry

from tests.service.conftest import Served, launch, make_scene

CONCURRENT = 100
HEIGHT, WIDTH = 96, 128
TRANSPORTS = ["rest", "grpc"]


@pytest.fixture(scope="module")
def served(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Served]:
    """Batches of up to 8 frames and a 128-frame queue: a burst of 100 requests fits without 503s."""
    log = tmp_path_factory.mktemp("serve") / "serve.log"
    flags = ["--max-batch-size", "8", "--max-delay-ms", "20", "--max-queue", "128", "--log-level", "warning"]
    server = launch(log, *flags)
    try:
        yield server.wait_ready()
    finally:
        server.stop()


@pytest.fixture(scope="module")
def frame() -> tuple[np.ndarray, np.ndarray, dict[str, float]]:
    return make_scene(HEIGHT, WIDTH)


def _sync_client(served: Served, transport: str) -> GraspClient | GraspGrpcClient:
    if transport == "rest":
        return GraspClient(served.url, timeout_s=60)
    return GraspGrpcClient(served.target, timeout_s=60)


def _async_client(served: Served, transport: str) -> AsyncGraspClient | AsyncGraspGrpcClient:
    if transport == "rest":
        return AsyncGraspClient(served.url, timeout_s=60)
    return AsyncGraspGrpcClient(served.target, timeout_s=60)


def _rows(result: DetectResult) -> np.ndarray:
    return result.grasps.as_graspnet_array()


@pytest.mark.parametrize("transport", TRANSPORTS)
def test_async_client_returns_the_sync_grasps(served: Served, frame, transport: str) -> None:
    rgb, depth, k = frame
    with _sync_client(served, transport) as client:
        expected = client.detect(rgb, depth, k, top_k=10, request_id="sync")
        sync_info = client.model_info()

    async def run() -> tuple[DetectResult, dict[str, Any], bool, bool]:
        async with _async_client(served, transport) as client:
            result = await client.detect(rgb, depth, k, top_k=10, request_id="async")
            return result, await client.model_info(), await client.is_live(), await client.is_ready()

    result, info, live, ready = asyncio.run(run())
    assert live and ready
    assert info == sync_info
    assert len(expected.grasps) > 0
    np.testing.assert_allclose(_rows(result), _rows(expected), atol=2e-6)
    assert (result.model_id, result.grasps.frame_id, result.options) == (
        expected.model_id,
        expected.grasps.frame_id,
        expected.options,
    )
    assert (expected.request_id, result.request_id) == ("sync", "async")
    assert {"queue", "inference", "total"} <= set(result.timings)


@pytest.mark.parametrize("transport", TRANSPORTS)
def test_a_hundred_concurrent_async_requests_all_succeed(served: Served, frame, transport: str) -> None:
    rgb, depth, k = frame

    async def run() -> list[DetectResult]:
        async with _async_client(served, transport) as client:
            calls = [client.detect(rgb, depth, k, top_k=3, request_id=f"r{i}") for i in range(CONCURRENT)]
            return await asyncio.gather(*calls)

    results = asyncio.run(run())
    assert [r.request_id for r in results] == [f"r{i}" for i in range(CONCURRENT)]
    assert all(r.ok and 0 < len(r.grasps) <= 3 for r in results)
    np.testing.assert_allclose(_rows(results[-1]), _rows(results[0]), atol=2e-6)
    assert max(r.timings.get("batch_size", 1) for r in results) > 1  # they were in flight together


BAD_INPUTS = {
    "rgb": {"rgb": np.zeros((HEIGHT, WIDTH), np.uint8)},  # refused before sending
    "depth": {"depth": np.zeros((HEIGHT, WIDTH), np.int32)},
    "intrinsics.cy": {"intrinsics": {"fx": 100.0, "fy": 100.0, "cx": 64.0}},
    "options.top_kk": {"top_kk": 3},  # REST: the server refuses it; gRPC: the client
    "options.max_grasps": {"max_grasps": -1},  # REST: the server refuses it; gRPC: the client (uint32)
}


@pytest.mark.parametrize("transport", TRANSPORTS)
@pytest.mark.parametrize("field", list(BAD_INPUTS))
def test_bad_input_raises_the_sync_clients_invalid_request(served: Served, frame, transport: str, field: str) -> None:
    rgb, depth, k = frame
    args: dict[str, Any] = {"rgb": rgb, "depth": depth, "intrinsics": k, **BAD_INPUTS[field]}
    with _sync_client(served, transport) as client, pytest.raises(InvalidRequest) as sync_error:
        client.detect(**args)

    async def run() -> BaseException | DetectResult:
        async with _async_client(served, transport) as client:
            # Raised from the await (nothing runs before it), so gather hands it back with the other outcomes.
            (outcome,) = await asyncio.gather(client.detect(**args), return_exceptions=True)
            return outcome

    async_error = asyncio.run(run())
    assert isinstance(async_error, InvalidRequest)
    assert sync_error.value.field == async_error.field == field
    assert str(async_error) == str(sync_error.value)


def test_async_stream_gives_one_result_per_frame(served: Served, frame) -> None:
    rgb, depth, k = frame
    ids = ["f0", "f1", "f2"]
    with GraspGrpcClient(served.target) as client:
        expected = client.detect(rgb, depth, k, top_k=5)

    async def run() -> list[DetectResult]:
        turn: asyncio.Queue[None] = asyncio.Queue()

        async def camera() -> AsyncIterator[Frame]:
            # Lockstep: the next frame leaves when the previous result is back, so latest-frame-wins drops none.
            for request_id in ids:
                yield Frame(rgb, depth, k, request_id=request_id, options={"top_k": 5})
                await asyncio.wait_for(turn.get(), 60)

        results = []
        async with AsyncGraspGrpcClient(served.target) as client:
            async for result in client.stream(camera(), timeout_s=60):
                results.append(result)
                turn.put_nowait(None)
        return results

    results = asyncio.run(run())
    assert [r.request_id for r in results] == ids
    for result in results:
        assert result.ok and not result.dropped_request_ids, result.error
        np.testing.assert_allclose(_rows(result), _rows(expected), atol=2e-6)


def test_async_stream_of_a_list_numbers_the_frames_as_the_sync_one(served: Served, frame) -> None:
    rgb, depth, k = frame
    frames = [Frame(rgb, depth, k, options={"top_k": 2}) for _ in range(3)]
    with GraspGrpcClient(served.target) as client:
        sync_results = list(client.stream(frames, timeout_s=60))

    async def run() -> list[DetectResult]:
        async with AsyncGraspGrpcClient(served.target) as client:
            return [result async for result in client.stream(frames, timeout_s=60)]

    for results in (sync_results, asyncio.run(run())):
        # Every frame is answered or reported dropped (latest frame wins), under the ids "0", "1", "2".
        answered = [r.request_id for r in results]
        dropped = [d for r in results for d in r.dropped_request_ids]
        assert sorted(answered + dropped) == ["0", "1", "2"] and answered[-1] == "2"
        assert all(r.ok for r in results)


def test_a_frame_the_client_refuses_ends_both_streams_with_its_error(served: Served, frame) -> None:
    rgb, depth, k = frame
    frames = [Frame(rgb, depth, k, request_id="good"), Frame(rgb[:, :, 0], depth, k, request_id="bad")]
    with GraspGrpcClient(served.target) as client, pytest.raises(InvalidRequest) as sync_error:
        list(client.stream(frames, timeout_s=60))

    async def run() -> None:
        async with AsyncGraspGrpcClient(served.target) as client:
            async for _ in client.stream(frames, timeout_s=60):
                pass

    with pytest.raises(InvalidRequest) as async_error:
        asyncio.run(run())
    assert sync_error.value.field == async_error.value.field == "rgb"


def test_async_retry_follows_the_sync_policy() -> None:
    policy = RetryPolicy(max_attempts=3, backoff_s=0.01, max_backoff_s=0.02)
    calls: list[float | None] = []

    async def flaky(remaining: float | None) -> str:
        calls.append(remaining)
        if len(calls) < 3:
            raise Overloaded("busy", retry_after_s=0.01)
        return "ok"

    async def always(error: Exception) -> str:
        raise error

    async def run() -> None:
        assert await acall_with_retry(flaky, policy, timeout_s=5) == "ok" and len(calls) == 3
        assert all(r is not None and 0 < r <= 5 for r in calls)  # each attempt gets what is left
        with pytest.raises(Overloaded):  # attempts used up
            await acall_with_retry(lambda _r: always(Overloaded("busy", 0.01)), policy, timeout_s=5)
        with pytest.raises(Overloaded):  # a 10 s Retry-After cannot fit a 0.5 s timeout: fail now, do not sleep
            await asyncio.wait_for(acall_with_retry(lambda _r: always(Overloaded("busy", 10)), policy, 0.5), 2)
        with pytest.raises(InvalidRequest):  # never retried
            await acall_with_retry(lambda _r: always(InvalidRequest("no", "depth")), policy, timeout_s=5)
        with pytest.raises(DeadlineExceeded):
            await acall_with_retry(lambda _r: always(AssertionError("not called")), policy, timeout_s=0)

    asyncio.run(run())
