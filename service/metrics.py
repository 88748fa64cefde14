"""All Prometheus metrics of the service, in one registry per process (names follow Triton/Ray habits).

Mean batch size = ``e3grasp_batch_size_sum / e3grasp_batch_size_count``; frames dropped before compute
are ``e3grasp_requests_expired_total``; queue-full rejections ``e3grasp_requests_rejected_total``.
"""

from __future__ import annotations

from prometheus_client import CollectorRegistry, Counter, Gauge, Histogram, generate_latest
from prometheus_client.exposition import CONTENT_TYPE_LATEST

LATENCY_BUCKETS_S = (0.001, 0.0025, 0.005, 0.01, 0.025, 0.05, 0.1, 0.25, 0.5, 1.0, 2.5, 5.0, 10.0, 30.0)
BATCH_BUCKETS = (1, 2, 3, 4, 6, 8, 12, 16, 24, 32, 48, 64)

__all__ = ["CONTENT_TYPE_LATEST", "ServiceMetrics"]


class ServiceMetrics:
    """Request, queue, batch and inference metrics; also the batcher's ``BatchObserver``."""

    def __init__(self, registry: CollectorRegistry | None = None) -> None:
        self.registry = registry or CollectorRegistry()
        r = self.registry
        self.requests = Counter(
            "e3grasp_requests",
            "Requests by transport, route/RPC and status code",
            ["transport", "route", "code"],
            registry=r,
        )
        self.request_latency = Histogram(
            "e3grasp_request_duration_seconds",
            "Server-side request latency, receipt to response",
            ["transport", "route"],
            buckets=LATENCY_BUCKETS_S,
            registry=r,
        )
        self.queue_latency = Histogram(
            "e3grasp_queue_duration_seconds",
            "Time a frame waited for its batch",
            buckets=LATENCY_BUCKETS_S,
            registry=r,
        )
        self.inference_latency = Histogram(
            "e3grasp_inference_duration_seconds",
            "Wall time of one batch call (network + pre/post)",
            buckets=LATENCY_BUCKETS_S,
            registry=r,
        )
        self.batch_size = Histogram("e3grasp_batch_size", "Frames per network call", buckets=BATCH_BUCKETS, registry=r)
        self.queue_depth = Gauge("e3grasp_queue_depth", "Frames waiting for a batch", registry=r)
        self.inflight = Gauge("e3grasp_inflight_requests", "Detect requests being handled", registry=r)
        self.expired = Counter(
            "e3grasp_requests_expired", "Frames whose deadline passed before compute (never computed)", registry=r
        )
        self.rejected = Counter("e3grasp_requests_rejected", "Frames refused because the queue was full", registry=r)
        self.stream_dropped = Counter(
            "e3grasp_stream_frames_dropped", "Stream frames replaced by a newer frame before processing", registry=r
        )
        self.ready = Gauge("e3grasp_ready", "1 when weights are loaded, warm-up is done and not draining", registry=r)
        self.model = Gauge("e3grasp_model_info", "Served model (value 1)", ["model_id"], registry=r)

    # BatchObserver
    def on_queue_depth(self, depth: int) -> None:
        self.queue_depth.set(depth)

    def on_batch(self, size: int, compute_s: float) -> None:
        self.batch_size.observe(size)
        self.inference_latency.observe(compute_s)

    def on_expired(self) -> None:
        self.expired.inc()

    def on_rejected(self) -> None:
        self.rejected.inc()

    def observe_request(self, transport: str, route: str, code: str, seconds: float) -> None:
        """Count one finished request and its latency."""
        self.requests.labels(transport, route, code).inc()
        self.request_latency.labels(transport, route).observe(seconds)

    def render(self) -> bytes:
        """The text exposition format."""
        return generate_latest(self.registry)
