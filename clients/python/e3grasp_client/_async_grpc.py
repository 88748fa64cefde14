"""Asyncio gRPC client: ``await AsyncGraspGrpcClient(target).detect(...)`` and ``async for r in .stream(frames)``.

The twin of :class:`~e3grasp_client.GraspGrpcClient` on ``grpc.aio``, as tritonclient pairs
``grpc.InferenceServerClient`` with ``grpc.aio.InferenceServerClient``: the same constructor, methods,
options, results and errors. Everything but the I/O comes from ``_grpc.py`` and ``_base.py`` (the
``detect`` signature and checks, the request, the status and result mapping, the stream's feed, the retry
policy), so the two cannot drift. The API key goes as per-call metadata rather than through an
interceptor, which is the same ``x-api-key`` entry on the wire.
"""

from __future__ import annotations

import asyncio
from collections.abc import AsyncIterable, AsyncIterator, Iterable
from typing import Any

import grpc
import grpc.aio

from e3grasp_client._auth import API_KEY_METADATA
from e3grasp_client._base import AsyncBaseGraspClient
from e3grasp_client._grpc import (
    READINESS_SERVICE,
    UNREACHABLE,
    GrpcClientCommon,
    Request,
    StreamFeed,
    StreamFrame,
    health_name,
    model_info_dict,
    result_from_proto,
    rpc_errors,
)
from e3grasp_client._result import DetectResult
from e3grasp_client.wire import pb


class AsyncGraspGrpcClient(GrpcClientCommon, AsyncBaseGraspClient):
    """Asyncio gRPC client of the e3grasp service, the twin of ``GraspGrpcClient``: the same arguments
    (``target``, ``timeout_s``, ``retry``, ``max_message_bytes``, ``api_key``, ``tls``,
    ``root_certificates``), methods, results and errors. Create it inside a running event loop
    (``grpc.aio`` binds the channel to it).

    Example:
        >>> async with AsyncGraspGrpcClient("localhost:50051") as client:  # doctest: +SKIP
        ...     async for result in client.stream(frames):
        ...         print(result.request_id, len(result.grasps))
    """

    def _open_channel(
        self, options: list[tuple[str, Any]], tls: bool, root_certificates: bytes | None, api_key: str | None
    ) -> grpc.aio.Channel:
        self._metadata = ((API_KEY_METADATA, api_key),) if api_key else None
        if not tls:
            return grpc.aio.insecure_channel(self.target, options=options)
        return grpc.aio.secure_channel(self.target, grpc.ssl_channel_credentials(root_certificates), options=options)

    # ----------------------------------------------------------------- lifecycle
    async def close(self) -> None:
        """Close the channel (calls still running are cancelled) and the shared-memory region, if any."""
        await self._close_shared_memory()
        await self._channel.close()

    async def _aregister_region(self, name: str, byte_size: int) -> None:
        request = pb.RegisterSharedMemoryRequest(name=name, byte_size=byte_size)
        with rpc_errors():
            await self._stub.RegisterSharedMemory(request, timeout=self.timeout_s, metadata=self._metadata)

    async def _aunregister_region(self, name: str) -> None:
        request = pb.UnregisterSharedMemoryRequest(name=name)
        with rpc_errors():
            await self._stub.UnregisterSharedMemory(request, timeout=self.timeout_s, metadata=self._metadata)

    # ----------------------------------------------------------------- health and info
    async def health(self, service: str = "", timeout_s: float | None = None) -> str:
        """grpc.health.v1 status of ``service`` ("" = liveness); see ``GraspGrpcClient.health``."""
        try:
            status = await self._health(service, timeout=self._timeout(timeout_s), metadata=self._metadata)
        except grpc.RpcError:
            return UNREACHABLE
        return health_name(status)

    async def is_live(self, timeout_s: float | None = None) -> bool:
        """Health of service "" is SERVING."""
        return await self.health("", timeout_s) == "SERVING"

    async def is_ready(self, timeout_s: float | None = None) -> bool:
        """Health of ``e3grasp.v1.GraspDetection`` is SERVING (warm, not draining)."""
        return await self.health(READINESS_SERVICE, timeout_s) == "SERVING"

    async def model_info(self, timeout_s: float | None = None) -> dict[str, Any]:
        """GetModelInfo as a dict; see ``GraspGrpcClient.model_info``."""
        request, timeout = pb.GetModelInfoRequest(), self._timeout(timeout_s)
        with rpc_errors():
            reply = await self._stub.GetModelInfo(request, timeout=timeout, metadata=self._metadata)
        return model_info_dict(reply)

    # ----------------------------------------------------------------- detect
    async def detect_request(self, request: Request, timeout_s: float | None = None) -> DetectResult:
        """Send a prepared request (a DetectRequest message or a ``build_payload`` result)."""
        return await self._call(lambda: request, timeout_s)

    async def _send(self, request: Request, remaining_s: float | None) -> DetectResult:
        with rpc_errors():
            reply = await self._detect_rpc(request, timeout=remaining_s, metadata=self._metadata)
        return result_from_proto(reply)

    async def stream(
        self, frames: AsyncIterable[StreamFrame] | Iterable[StreamFrame], timeout_s: float | None = None
    ) -> AsyncIterator[DetectResult]:
        """Stream frames and yield one result per processed frame: ``async for result in client.stream(frames)``.

        The semantics of ``GraspGrpcClient.stream`` (latest frame wins with ``dropped_request_ids``, a
        frame failing on the server gives a result with ``.error``, one the client refuses ends the stream
        with that error, frames numbered "0", "1", ... when they have no ``request_id``, tracking).
        Closing the generator early (``aclose()``, e.g. via ``contextlib.aclosing``) cancels the call.

        Args:
            frames: an async or a sync iterable of ``Frame`` objects, mappings with the same keys, or
                prepared requests (``DetectRequest`` messages or ``build_payload`` results). A sync one is
                read on the event loop, so it should not block (wrap a blocking camera in an async
                generator that awaits ``asyncio.to_thread``).
            timeout_s: deadline of the whole stream (default: none).
        """
        feed = StreamFeed(frames)
        call = self._stream_rpc(feed.arequests(), timeout=timeout_s, metadata=self._metadata)
        try:
            async for msg in call:
                yield result_from_proto(msg)
        except grpc.RpcError as err:
            raise feed.error(err) from None
        except asyncio.CancelledError:
            if feed.failure is None:  # cancelled from outside: let it through
                raise
            raise feed.failure from None  # grpc.aio cancels the call when the request iterator fails
        finally:
            call.cancel()
