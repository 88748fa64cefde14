"""Under load, against the slow server (one-frame batches of >= 2 s, a 2-frame queue).

Health and metrics answer while a batch runs; a full queue answers 503 + Retry-After /
RESOURCE_EXHAUSTED and the retrying client gets through later; a request past its deadline is never
computed (504 / DEADLINE_EXCEEDED); SIGTERM with requests in flight loses none of them.
The SIGTERM test stops the server, so it stays last in this file.
"""

from __future__ import annotations

import signal
import threading
import time
from collections.abc import Callable

import grpc
import httpx
import pytest
from conftest import Served
from e3grasp_client import Frame, GraspClient, GraspGrpcClient, RetryPolicy
from e3grasp_client._grpc import build_request
from e3grasp_client._proto import grasp_pb2_grpc as pb_grpc


class Background:
    """Run ``fn`` in a thread; keep its result or error."""

    def __init__(self, fn: Callable[[], object]) -> None:
        self.result: object = None
        self.error: BaseException | None = None
        self.thread = threading.Thread(target=self._run, args=(fn,), daemon=True)
        self.thread.start()

    def _run(self, fn: Callable[[], object]) -> None:
        try:
            self.result = fn()
        except BaseException as err:  # noqa: BLE001 - reported by the test
            self.error = err

    def done(self) -> bool:
        return not self.thread.is_alive()

    def join(self, timeout: float = 60) -> object:
        self.thread.join(timeout)
        assert not self.thread.is_alive(), "request did not finish"
        if self.error is not None:
            raise self.error
        return self.result


def _detect_in_background(server: Served, scene, **kwargs) -> Background:
    rgb, depth, k = scene

    def call():
        with GraspClient(server.url, timeout_s=60, retry=RetryPolicy(max_attempts=1)) as client:
            return client.detect(rgb, depth, k, top_k=3, **kwargs)

    return Background(call)


def _wait_inflight(server: Served, n: int, timeout_s: float = 20) -> None:
    deadline = time.monotonic() + timeout_s
    while server.metric("e3grasp_inflight_requests") < n:
        assert time.monotonic() < deadline, f"fewer than {n} requests in flight"
        time.sleep(0.05)


def test_health_and_metrics_answer_while_a_batch_runs(slow_server: Served, scene):
    first = _detect_in_background(slow_server, scene)
    _wait_inflight(slow_server, 1)
    job = _detect_in_background(slow_server, scene)  # queued behind the first: >= 2 batches from now
    _wait_inflight(slow_server, 2)
    assert httpx.get(f"{slow_server.url}/livez", timeout=1).status_code == 200
    assert httpx.get(f"{slow_server.url}/readyz", timeout=1).status_code == 200
    assert httpx.get(f"{slow_server.url}/metrics", timeout=1).status_code == 200
    with GraspGrpcClient(slow_server.target) as client:
        assert client.health("", timeout_s=1) == "SERVING"
        assert client.health("e3grasp.v1.GraspDetection", timeout_s=1) == "SERVING"
    assert not job.done()  # every probe above came back while batches were still running
    assert len(first.join().grasps) <= 3 and len(job.join().grasps) <= 3


def test_full_queue_gives_503_retry_after_and_resource_exhausted(slow_server: Served, scene):
    rgb, depth, k = scene
    rejected_before = slow_server.metric("e3grasp_requests_rejected_total")
    running = _detect_in_background(slow_server, scene)
    _wait_inflight(slow_server, 1)
    queued = [_detect_in_background(slow_server, scene) for _ in range(2)]
    _wait_inflight(slow_server, 3)
    request = build_request(rgb, depth, k)  # raw HTTP below: the test sees the answer itself, no retry
    header = b'{"intrinsics": {"fx": %f, "fy": %f, "cx": %f, "cy": %f}, "height": %d, "width": %d}' % (
        k["fx"],
        k["fy"],
        k["cx"],
        k["cy"],
        rgb.shape[0],
        rgb.shape[1],
    )
    response = httpx.post(
        f"{slow_server.url}/v1/grasps",
        content=header + request.rgb + request.depth,
        headers={"Content-Type": "application/octet-stream", "X-Header-Length": str(len(header))},
        timeout=10,
    )
    assert response.status_code == 503, response.text
    assert int(response.headers["Retry-After"]) >= 1
    assert response.json()["error"]["code"] == "overloaded"
    with grpc.insecure_channel(slow_server.target) as channel:
        with pytest.raises(grpc.RpcError) as info:
            pb_grpc.GraspDetectionStub(channel).Detect(request, timeout=10)
    assert info.value.code() == grpc.StatusCode.RESOURCE_EXHAUSTED
    assert int(dict(info.value.trailing_metadata())["retry-after"]) >= 1
    # The retrying client waits out Retry-After and gets through once the queue drains.
    with GraspClient(slow_server.url, timeout_s=30, retry=RetryPolicy(max_attempts=10)) as client:
        late = client.detect(rgb, depth, k, top_k=3)
    assert late.model_id
    for job in (running, *queued):
        assert job.join().model_id
    assert slow_server.metric("e3grasp_requests_rejected_total") - rejected_before >= 3


def test_expired_request_is_not_computed(slow_server: Served, scene):
    rgb, depth, k = scene
    batches_before = slow_server.metric("e3grasp_batch_size_count")
    expired_before = slow_server.metric("e3grasp_requests_expired_total")
    running = _detect_in_background(slow_server, scene)
    _wait_inflight(slow_server, 1)
    request = build_request(rgb, depth, k)
    header = b'{"intrinsics": {"fx": 288, "fy": 288, "cx": 159.5, "cy": 119.5}, "height": 240, "width": 320}'
    response = httpx.post(
        f"{slow_server.url}/v1/grasps",
        content=header + request.rgb + request.depth,
        headers={
            "Content-Type": "application/octet-stream",
            "X-Header-Length": str(len(header)),
            "X-Request-Timeout-Ms": "300",
        },
        timeout=10,
    )
    assert response.status_code == 504, response.text
    assert response.json()["error"]["code"] == "deadline_exceeded"
    with grpc.insecure_channel(slow_server.target) as channel:
        with pytest.raises(grpc.RpcError) as info:
            pb_grpc.GraspDetectionStub(channel).Detect(request, timeout=0.3)
    assert info.value.code() == grpc.StatusCode.DEADLINE_EXCEEDED
    running.join()
    time.sleep(0.2)  # let the server finish its bookkeeping of the aborted RPC
    assert slow_server.metric("e3grasp_batch_size_count") - batches_before == 1  # only the running one
    assert slow_server.metric("e3grasp_requests_expired_total") - expired_before == 2


def test_stream_skips_to_the_latest_frame(slow_server: Served, scene):
    rgb, depth, k = scene
    frames = [Frame(rgb, depth, k, request_id=str(i), options={"top_k": 2}) for i in range(4)]
    with GraspGrpcClient(slow_server.target) as client:
        results = list(client.stream(frames, timeout_s=30))  # all 4 are sent within the first 2 s batch
    answered = [r.request_id for r in results]
    dropped = [d for r in results for d in r.dropped_request_ids]
    assert answered[0] == "0" and answered[-1] == "3"  # the newest frame is always answered
    assert dropped and sorted(answered + dropped) == ["0", "1", "2", "3"]  # each frame answered or reported
    assert all(r.ok for r in results)


def test_sigterm_with_requests_in_flight_loses_none(slow_server: Served, scene):
    jobs = [_detect_in_background(slow_server, scene, request_id=f"r{i}") for i in range(3)]
    _wait_inflight(slow_server, 3)
    slow_server.proc.send_signal(signal.SIGTERM)
    # During --shutdown-delay-s the server still answers but reports not-ready on both transports.
    deadline = time.monotonic() + 0.9
    saw_not_ready = False
    while time.monotonic() < deadline and not saw_not_ready:
        try:
            saw_not_ready = httpx.get(f"{slow_server.url}/readyz", timeout=0.5).status_code == 503
        except httpx.TransportError:
            break
    assert saw_not_ready
    with GraspGrpcClient(slow_server.target) as client:
        assert client.health("e3grasp.v1.GraspDetection", timeout_s=1) == "NOT_SERVING"
    results = [job.join(60) for job in jobs]
    assert [r.request_id for r in results] == ["r0", "r1", "r2"]
    assert slow_server.proc.wait(timeout=30) == 0
    assert "draining" in slow_server.log_text()
