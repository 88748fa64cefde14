"""The service core both transports share: one detector, one batcher, readiness, metrics.

``GraspService.detect`` is the whole request path: decode (off the event loop when PNG/JPEG) →
``detector.validate`` (cheap, no torch; the frame's one validation, returning the ``CheckedFrame`` the
batcher carries) → the batcher (deadline, queue cap) → a transport-neutral :class:`DetectOutcome` that
REST and gRPC each serialise. The model's ``InputError`` becomes ``InvalidInput`` here and nowhere else.
"""

from __future__ import annotations

import asyncio
import logging
import time
from dataclasses import dataclass, field
from typing import Any, Protocol

import numpy as np

from e3grasp import __version__
from model.types import CameraIntrinsics, CheckedFrame, DetectionResult, FrameRequest, InputError
from service.batcher import DynamicBatcher
from service.config import ServiceSettings
from service.errors import InvalidInput, NotReady
from service.frames import DecodedFrame, RawFrame, decode_frame
from service.metrics import ServiceMetrics
from service.shared_memory import SharedMemoryRegistry, resolve_frame

log = logging.getLogger("e3grasp.service")


class Detector(Protocol):
    """What the service needs from ``model.detector.GraspDetector``."""

    model_id: str

    def info(self) -> dict[str, Any]: ...
    def validate(self, frame: FrameRequest) -> CheckedFrame: ...
    def detect_batch(self, frames: list[CheckedFrame]) -> list[DetectionResult]: ...
    def warmup(self, batch_sizes: Any = (1,)) -> None: ...


@dataclass
class DetectOutcome:
    """A served detection: the detector's result plus what the response echoes and the service's timings.

    Attributes:
        result: the detector's result.
        request_id, frame_id, stamp: echoed in the response.
        depth_scale: the depth scale applied (metres per unit).
        timings_ms: per-stage wall times, the service's (decode, queue, inference, total) included.
        rgb: the decoded (H, W, 3) uint8 RGB of the request (the overlay draws on it).
        intrinsics: the parsed intrinsics of the request.
    """

    result: DetectionResult
    request_id: str
    frame_id: str
    stamp: float
    depth_scale: float
    timings_ms: dict[str, float] = field(default_factory=dict)
    rgb: np.ndarray | None = field(default=None, repr=False)
    intrinsics: CameraIntrinsics | None = None

    def applied_options(self) -> dict[str, Any]:
        """Options actually applied, JSON-friendly, with the depth scale."""
        summary = self.result.options.summary()
        summary["depth_scale"] = self.depth_scale
        return summary


class GraspService:
    """Owns the detector, the batcher, readiness and metrics; the transports only parse and serialise.

    Args:
        detector: the loaded detector.
        settings: service settings.
        metrics: the process's metrics.
    """

    def __init__(self, detector: Detector, settings: ServiceSettings, metrics: ServiceMetrics | None = None) -> None:
        self.detector = detector
        self.settings = settings
        self.metrics = metrics or ServiceMetrics()
        self.batcher: DynamicBatcher[CheckedFrame, DetectionResult] = DynamicBatcher(
            detector.detect_batch,
            max_batch_size=settings.max_batch_size,
            max_delay_ms=settings.max_delay_ms,
            max_queue_size=settings.max_queue_size,
            debug_delay_ms=settings.debug_batch_delay_ms,
            observer=self.metrics,
        )
        self.shared_memory = SharedMemoryRegistry(settings.shared_memory)
        self.warm = False
        self.draining = False
        self.metrics.model.labels(detector.model_id).set(1)
        self._info: dict[str, Any] | None = None

    @property
    def ready(self) -> bool:
        """Weights loaded, warm-up done, batcher running, not draining."""
        return self.warm and not self.draining and self.batcher.running

    @property
    def model_id(self) -> str:
        return self.detector.model_id

    def info(self) -> dict[str, Any]:
        """The detector's info() plus the limits a client needs."""
        if self._info is None:
            info = dict(self.detector.info())
            info.setdefault("model_id", self.detector.model_id)
            info["version"] = __version__  # the e3grasp release serving it (CHANGELOG.md)
            info["server"] = {
                "max_batch_size": self.settings.max_batch_size,
                "max_delay_ms": self.settings.max_delay_ms,
                "max_queue_size": self.settings.max_queue_size,
                "max_request_bytes": self.settings.max_request_bytes,
                "max_image_pixels": self.settings.max_image_pixels,
                "request_timeout_ms": self.settings.request_timeout_ms,
                "shared_memory": self.settings.shared_memory,
                "conventions": "camera frame OpenCV (x right, y down, z forward), metres; gripper x = approach, "
                "y = closing; quaternions (x, y, z, w)",
            }
            self._info = info
        return self._info

    # ----------------------------------------------------------------- lifecycle
    async def start(self) -> None:
        """Start the batcher and warm up every batch size in the worker thread; then report ready."""
        await self.batcher.start()
        if self.settings.warmup:
            sizes = list(range(1, self.settings.max_batch_size + 1))
            started = time.perf_counter()
            await self.batcher.run_in_worker(self.detector.warmup, sizes)
            log.info("warm-up at batch sizes %s took %.2f s", sizes, time.perf_counter() - started)
        self.warm = True
        self.metrics.ready.set(1)

    def begin_drain(self) -> None:
        """Report not-ready; queued and in-flight work still finishes."""
        self.draining = True
        self.metrics.ready.set(0)

    async def stop(self) -> None:
        """Finish queued work and stop the worker."""
        self.begin_drain()
        await self.batcher.close()
        self.shared_memory.close()

    # ----------------------------------------------------------------- the request path
    async def detect(self, raw: RawFrame, timeout_s: float | None = None) -> DetectOutcome:
        """Decode, validate, batch and run one frame.

        Args:
            raw: the parsed request.
            timeout_s: the transport's deadline (gRPC deadline / REST header); ``raw.timeout_s`` and the
                configured default apply when ``None``.

        Raises:
            ServiceError: InvalidInput, PayloadTooLarge, Overloaded, DeadlineExceeded, NotReady.
        """
        received = time.monotonic()
        # While draining (not ready) requests are still served until the servers stop accepting;
        # the batcher refuses once it is closed.
        if not self.warm:
            raise NotReady("server is warming up")
        if timeout_s is None:
            timeout_s = raw.timeout_s if raw.timeout_s is not None else self.settings.request_timeout_ms / 1000.0
        deadline_s = timeout_s
        decoded, checked = await self._decode_and_validate(raw)
        remaining = deadline_s - (time.monotonic() - received)
        self.metrics.inflight.inc()
        try:
            done = await self.batcher.submit(checked, timeout_s=remaining)
        finally:
            self.metrics.inflight.dec()
        self.metrics.queue_latency.observe(done.queue_ms / 1000.0)
        result = done.value
        timings = {k: float(v) for k, v in result.timings_ms.items() if k != "total"}
        timings.update(
            decode=decoded.decode_ms,
            queue=done.queue_ms,
            inference=done.compute_ms,
            total=(time.monotonic() - received) * 1000.0,
        )
        return DetectOutcome(
            result,
            decoded.request_id,
            decoded.frame_id,
            decoded.stamp,
            checked.depth_scale,
            timings,
            rgb=checked.rgb,
            intrinsics=checked.intrinsics,
        )

    async def _decode_and_validate(self, raw: RawFrame) -> tuple[DecodedFrame, CheckedFrame]:
        """Decode (off the event loop when PNG/JPEG) and validate once; model errors become ``InvalidInput``."""
        try:
            if raw.rgb_shm is not None or raw.depth_shm is not None:
                resolve_frame(raw, self.shared_memory)
            if raw.needs_codec:
                decoded = await asyncio.to_thread(decode_frame, raw, max_pixels=self.settings.max_image_pixels)
            else:
                decoded = decode_frame(raw, max_pixels=self.settings.max_image_pixels)
            return decoded, self.detector.validate(decoded.request)
        except InputError as err:
            raise InvalidInput(err.field, err.message) from None
