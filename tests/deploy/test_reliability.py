"""Reliability on loopback against real ``e3grasp serve`` processes: load across every path (REST, gRPC
unary, gRPC stream, shared memory over both), clients that go away mid-request, and SIGTERM under load.
CI-sized; ``scripts/soak.py`` is the long run.

"Work left behind" is read from the server's own metrics: ``e3grasp_batch_size_sum`` counts frames
that went through the network, so a request whose client left while it was queued must not add to it.
"""

from __future__ import annotations

import json
import signal
import threading
import time

import grpc
import httpx
import pytest
from e3grasp_client._grpc import build_request
from e3grasp_client._proto import grasp_pb2_grpc as pb_grpc

from tests.deploy.conftest import HOLD_MS, soak

LOAD_REQUESTS = 300
CONCURRENCY = 32
RSS_GROWTH_LIMIT_MB = 50.0
REQUEST_TIMEOUT_S = 30.0


def wait_for(predicate, timeout_s: float = 10.0, step_s: float = 0.1) -> bool:  # noqa: ANN001
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if predicate():
            return True
        time.sleep(step_s)
    return predicate()


def computed(server) -> float:  # noqa: ANN001
    return server.metric("e3grasp_batch_size_sum")


def idle(server) -> bool:  # noqa: ANN001
    return server.metric("e3grasp_inflight_requests") == 0 and server.metric("e3grasp_queue_depth") == 0


@pytest.mark.slow
def test_load_across_all_transports(load_server) -> None:  # noqa: ANN001
    # The load server runs with --shared-memory, so all four paths: REST, gRPC unary, stream, shm (both clients).
    transports = soak.TRANSPORTS
    soak.run_load(load_server.url, load_server.target, 64, CONCURRENCY, transports=transports)  # warm every path
    rss_before = load_server.rss_mb()
    frames_before = computed(load_server)
    report = soak.run_load(load_server.url, load_server.target, LOAD_REQUESTS, CONCURRENCY, transports=transports,
                           timeout_s=REQUEST_TIMEOUT_S)  # fmt: skip
    rss_after = load_server.rss_mb()
    summary = {**report.as_dict(), "rss_mb_before": round(rss_before, 1), "rss_mb_after": round(rss_after, 1)}
    print("load run:", json.dumps(summary))  # noqa: T201 - the numbers the issue asks for, in the test log
    assert report.sent == LOAD_REQUESTS
    assert report.failed == 0, report.failures
    assert report.succeeded + report.rejected == LOAD_REQUESTS
    assert all(report.by_transport[t]["ok"] > 0 for t in ("rest", "grpc", "stream", "shm-rest", "shm-grpc"))
    # the shm requests really went through shared memory, and the closed clients left nothing behind
    shm_ok = report.by_transport["shm-rest"]["ok"] + report.by_transport["shm-grpc"]["ok"]
    assert report.shm_requests_read_by_server >= shm_ok
    assert report.shm_segments_left == 0 and report.shm_regions_left_on_server == 0
    # bounded: no successful request waited anywhere near its deadline
    assert report.percentile(99) < REQUEST_TIMEOUT_S * 1000 / 2
    assert rss_after - rss_before < RSS_GROWTH_LIMIT_MB
    # every success was computed once (batched), and nothing is left queued or in flight
    assert computed(load_server) - frames_before >= report.succeeded
    assert wait_for(lambda: idle(load_server))


def test_queue_full_is_a_clean_rejection(hold_server) -> None:  # noqa: ANN001
    # 1-frame batches of >= 0.7 s and a 4-frame queue: 16 concurrent callers must overflow it.
    report = soak.run_load(hold_server.url, hold_server.target, 16, 16, timeout_s=REQUEST_TIMEOUT_S)
    assert report.failed == 0, report.failures
    assert report.rejected > 0 and report.succeeded > 0
    assert wait_for(lambda: idle(hold_server), timeout_s=20)


def _hold_worker(server) -> threading.Thread:  # noqa: ANN001
    """Occupy the hold server's single worker with one normal request (returns its thread)."""
    rgb, depth, k = soak.load_frame()
    thread = threading.Thread(
        target=lambda: soak.GraspClient(server.url, retry=soak.NO_RETRY, timeout_s=20).detect(rgb, depth, k),
        daemon=True,
    )
    thread.start()
    assert wait_for(lambda: server.metric("e3grasp_inflight_requests") >= 1, timeout_s=5, step_s=0.02)
    return thread


def test_rest_client_disconnect_leaves_no_work(hold_server) -> None:  # noqa: ANN001
    assert wait_for(lambda: idle(hold_server), timeout_s=20)
    before = computed(hold_server)
    holder = _hold_worker(hold_server)
    body, headers = soak.raw_rest_request()
    with pytest.raises(httpx.ReadTimeout):  # the client gives up and closes the connection mid-request
        httpx.post(f"{hold_server.url}/v1/grasps", content=body, headers=headers, timeout=HOLD_MS / 1000 / 3)
    holder.join(timeout=20)
    assert wait_for(lambda: idle(hold_server), timeout_s=10)
    time.sleep(HOLD_MS / 1000 * 1.5)  # had the abandoned frame stayed queued, it would have run by now
    assert computed(hold_server) - before == 1, "the disconnected client's frame was computed anyway"


def test_grpc_cancelled_unary_call_leaves_no_work(hold_server) -> None:  # noqa: ANN001
    assert wait_for(lambda: idle(hold_server), timeout_s=20)
    before = computed(hold_server)
    holder = _hold_worker(hold_server)
    rgb, depth, k = soak.load_frame()
    with grpc.insecure_channel(hold_server.target) as channel:
        future = pb_grpc.GraspDetectionStub(channel).Detect.future(build_request(rgb, depth, k), timeout=20)
        time.sleep(HOLD_MS / 1000 / 3)
        assert future.cancel()
    holder.join(timeout=20)
    assert wait_for(lambda: idle(hold_server), timeout_s=10)
    time.sleep(HOLD_MS / 1000 * 1.5)
    assert computed(hold_server) - before == 1


def test_grpc_stream_cancelled_mid_frame_leaves_no_work(hold_server) -> None:  # noqa: ANN001
    assert wait_for(lambda: idle(hold_server), timeout_s=20)
    before = computed(hold_server)
    holder = _hold_worker(hold_server)
    rgb, depth, k = soak.load_frame()
    sent = threading.Event()

    def frames():  # noqa: ANN202 - a request iterator that stays open like a camera stream
        yield build_request(rgb, depth, k, request_id="cancel-me")
        sent.set()
        time.sleep(5)

    with grpc.insecure_channel(hold_server.target) as channel:
        call = pb_grpc.GraspDetectionStub(channel).DetectStream(frames(), timeout=20)
        assert sent.wait(5)
        time.sleep(HOLD_MS / 1000 / 3)
        call.cancel()
        with pytest.raises(grpc.RpcError) as info:
            next(call)
        assert info.value.code() == grpc.StatusCode.CANCELLED
    holder.join(timeout=20)
    assert wait_for(lambda: idle(hold_server), timeout_s=10)
    time.sleep(HOLD_MS / 1000 * 1.5)
    assert computed(hold_server) - before == 1
    assert soak.GraspClient(hold_server.url).is_ready()  # and the server is fine afterwards


@pytest.mark.slow
def test_sigterm_under_load_loses_nothing(tmp_path) -> None:  # noqa: ANN001
    server = soak.launch_server(tmp_path / "sigterm.log", "--max-batch-size", "4", "--max-delay-ms", "5",
                                "--max-queue-size", "64", "--drain-timeout-s", "20").wait_ready()  # fmt: skip
    result: dict[str, object] = {}
    loader = threading.Thread(
        target=lambda: result.update(report=soak.run_load(server.url, server.target, 400, 16, timeout_s=20)),
        daemon=True,
    )
    loader.start()
    assert wait_for(lambda: server.metric("e3grasp_batch_size_count") >= 5, timeout_s=60, step_s=0.05)
    signalled_at = time.monotonic()
    server.proc.send_signal(signal.SIGTERM)
    code = server.proc.wait(timeout=60)
    loader.join(timeout=60)
    server.log.close()
    report = result["report"]
    assert code == 0, server.log_tail()
    # Every request sent while the server was accepting (before SIGTERM) was answered; requests sent
    # after it may be refused at the door (connection refused / UNAVAILABLE), never lost mid-flight. A
    # call's time is when its worker took it up: on a loaded 2-core machine the client may still be
    # encoding the frame when the listener closes, so a refused connection (nothing sent) is no loss.
    before = [(t, transport, outcome) for t, transport, outcome in report.events if t < signalled_at - 0.05]
    assert len(before) > 0
    lost = [e for e in before if e[2] not in ("ok", "rejected", "refused")]
    assert not lost, lost[:5]
    after_kinds = {outcome for t, _, outcome in report.events if t >= signalled_at}
    assert after_kinds <= {"ok", "rejected", "refused", "failed:ServerUnavailable"}, after_kinds
