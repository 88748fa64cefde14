"""``e3grasp.v1.GraspDetection``: Detect, DetectStream (latest frame wins) and GetModelInfo."""

from __future__ import annotations

import asyncio
import time
from collections.abc import AsyncIterator, Callable

import grpc
from e3grasp_client.wire import DetectPayload, pb, pb_grpc

from service.core import GraspService
from service.errors import ServiceError
from service.grpc.convert import (
    error_to_proto,
    frame_from_proto,
    model_info_to_proto,
    outcome_to_proto,
    shared_memory_status_to_proto,
    status_for,
)
from service.shared_memory import RegionStatus
from service.tracking import StreamTracking, TrackerRegistry

UNARY_TRACK_WARNING = "options.track ignored: tracking is a DetectStream feature (a unary call is one frame)"


class GraspDetectionServicer(pb_grpc.GraspDetectionServicer):
    """Thin layer over :class:`GraspService`; every failure goes through ``convert.status_for``.

    Args:
        service: the shared service core.
        trackers: per-stream grasp trackers for ``options.track`` (default: a registry with the default
            bounds, reporting its gauges in the service's metrics registry).
    """

    def __init__(self, service: GraspService, trackers: TrackerRegistry | None = None) -> None:
        self.service = service
        self.trackers = trackers if trackers is not None else TrackerRegistry(registry=service.metrics.registry)

    def _observe(self, rpc: str, code: grpc.StatusCode, started: float) -> None:
        self.service.metrics.observe_request("grpc", rpc, code.name, time.perf_counter() - started)

    async def Detect(self, request: DetectPayload, context: grpc.aio.ServicerContext) -> pb.DetectResponse:
        started = time.perf_counter()
        try:
            outcome = await self.service.detect(frame_from_proto(request), timeout_s=context.time_remaining())
        except ServiceError as exc:
            code, details, trailers = status_for(exc)
            self._observe("Detect", code, started)
            await context.abort(code, details, trailers)
        self._observe("Detect", grpc.StatusCode.OK, started)
        response = outcome_to_proto(outcome, self.service.model_id)
        if request.header.options.track:
            response.warnings.append(UNARY_TRACK_WARNING)
        return response

    async def DetectStream(
        self, request_iterator: AsyncIterator[DetectPayload], context: grpc.aio.ServicerContext
    ) -> AsyncIterator[pb.DetectResponse]:
        # Latest frame wins: the reader keeps at most one waiting frame; a newer one replaces it and the
        # replaced id is reported in the next response. A slow consumer therefore never builds a queue.
        waiting: list[DetectPayload] = []
        dropped: list[str] = []
        wake = asyncio.Event()
        finished = False

        async def read() -> None:
            nonlocal finished
            try:
                async for request in request_iterator:
                    if waiting:
                        dropped.append(waiting.pop().request_id)
                        self.service.metrics.stream_dropped.inc()
                    waiting.append(request)
                    wake.set()
            finally:
                finished = True
                wake.set()

        reader = asyncio.ensure_future(read())
        # Frames with options.track share this stream's tracker; it is released when the stream ends, fails
        # or is cancelled (the finally below runs on CancelledError too).
        tracking = StreamTracking(self.trackers)
        try:
            while True:
                if not waiting:
                    if finished:
                        break
                    await wake.wait()
                    wake.clear()
                    continue
                request = waiting.pop()
                replaced, dropped[:] = list(dropped), []
                response = await self._stream_one(request, tracking)
                response.dropped_request_ids.extend(replaced)
                yield response
        finally:
            reader.cancel()
            tracking.close()

    async def _stream_one(self, request: DetectPayload, tracking: StreamTracking) -> pb.DetectResponse:
        started = time.perf_counter()
        track = request.header.options.track
        if track:
            tracking.acquire()
        try:
            outcome = await self.service.detect(frame_from_proto(request))
        except ServiceError as exc:
            error = error_to_proto(exc)
            self._observe("DetectStream", status_for(exc)[0], started)
            return pb.DetectResponse(request_id=request.request_id, model_id=self.service.model_id, error=error)
        if track:
            tracking.apply(outcome)
        self._observe("DetectStream", grpc.StatusCode.OK, started)
        response = outcome_to_proto(outcome, self.service.model_id)
        if track:
            response.applied_options.update({"track": True})
        return response

    async def GetModelInfo(self, request: pb.GetModelInfoRequest, context: grpc.aio.ServicerContext) -> pb.ModelInfo:
        started = time.perf_counter()
        reply = model_info_to_proto(self.service.info(), self.service.model_id, self.service.settings)
        self._observe("GetModelInfo", grpc.StatusCode.OK, started)
        return reply

    # ----------------------------------------------------------------- same-host shared memory
    async def RegisterSharedMemory(
        self, request: pb.RegisterSharedMemoryRequest, context: grpc.aio.ServicerContext
    ) -> pb.SharedMemoryStatus:
        registry = self.service.shared_memory
        return await self._shared_memory(
            "RegisterSharedMemory", context, lambda: [registry.register(request.name, request.byte_size)]
        )

    async def UnregisterSharedMemory(
        self, request: pb.UnregisterSharedMemoryRequest, context: grpc.aio.ServicerContext
    ) -> pb.SharedMemoryStatus:
        registry = self.service.shared_memory
        return await self._shared_memory("UnregisterSharedMemory", context, lambda: [registry.unregister(request.name)])

    async def GetSharedMemoryStatus(
        self, request: pb.SharedMemoryStatusRequest, context: grpc.aio.ServicerContext
    ) -> pb.SharedMemoryStatus:
        registry = self.service.shared_memory
        return await self._shared_memory("GetSharedMemoryStatus", context, lambda: registry.status(request.name))

    async def _shared_memory(
        self, rpc: str, context: grpc.aio.ServicerContext, call: Callable[[], list[RegionStatus]]
    ) -> pb.SharedMemoryStatus:
        started = time.perf_counter()
        try:
            regions = call()
        except ServiceError as exc:
            code, details, trailers = status_for(exc)
            self._observe(rpc, code, started)
            await context.abort(code, details, trailers)
        self._observe(rpc, grpc.StatusCode.OK, started)
        return shared_memory_status_to_proto(self.service.shared_memory.enabled, regions)
