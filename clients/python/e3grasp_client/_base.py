"""What all four clients share: the ``detect`` signature, the frame checks, retries, lifecycle.

``GraspClient`` / ``GraspGrpcClient`` (sync) and ``AsyncGraspClient`` / ``AsyncGraspGrpcClient``
(asyncio) are twins, as httpx's ``Client`` / ``AsyncClient`` and tritonclient's ``aio`` clients are.
:class:`DetectMethods` writes ``detect`` once for all of them: it checks and encodes the frame
(``encode_frame``) and hands it to the transport's ``_prepare`` (an :class:`EncodedFrame` → its own
request: an HTTP body or a ``DetectPayload``), both inside the request builder it passes to ``_call``.
``_call`` is where the flavours part: :class:`BaseGraspClient` builds the request and runs
:func:`call_with_retry` around a blocking ``_send``; :class:`AsyncBaseGraspClient`'s ``_call`` is a
coroutine that builds it and awaits :func:`acall_with_retry` around an ``async`` ``_send``. So an async
``detect`` does nothing until it is awaited, like an ``async def``, and its errors (a bad frame's
``InvalidRequest`` included) arrive from the ``await``, where ``asyncio.gather`` can collect them.
"""

from __future__ import annotations

import asyncio
from abc import ABC, abstractmethod
from collections.abc import Callable, Coroutine
from dataclasses import dataclass
from typing import Any, Generic, TypeVar

from e3grasp_client._frames import EncodedFrame, ImageLike, encode_frame
from e3grasp_client._result import DetectResult
from e3grasp_client._retry import RetryPolicy, acall_with_retry, call_with_retry
from e3grasp_client.shared_memory import SharedMemoryLease, SharedMemoryPool

_Client = TypeVar("_Client", bound="BaseGraspClient")
_AsyncClient = TypeVar("_AsyncClient", bound="AsyncBaseGraspClient")
# What ``detect`` returns: a DetectResult (sync clients) or a coroutine that gives one (async clients).
R = TypeVar("R")
AwaitedResult = Coroutine[Any, Any, DetectResult]


@dataclass
class Leased:
    """A built request whose pixels sit in a shared-memory slot, released once the call is over."""

    request: Any
    lease: SharedMemoryLease


def _unwrap(built: Any) -> tuple[Any, SharedMemoryLease | None]:
    return (built.request, built.lease) if isinstance(built, Leased) else (built, None)


class DetectMethods(ABC, Generic[R]):
    """``detect`` and the transport hooks, written once for the sync and the async clients."""

    timeout_s: float
    retry: RetryPolicy
    # Set by clients built with ``shared_memory=True`` (same host as the server): frames go through it.
    _shm_pool: SharedMemoryPool | None = None

    def detect(
        self,
        rgb: ImageLike,
        depth: ImageLike,
        intrinsics: Any,
        *,
        depth_scale: float = 0.001,
        timeout_s: float | None = None,
        request_id: str = "",
        frame_id: str = "",
        stamp: float = 0.0,
        workspace_mask: Any = None,
        object_mask: Any = None,
        **options: Any,
    ) -> R:
        """Detect grasps in one frame (async clients: ``await client.detect(...)``, which runs nothing until awaited).

        Args:
            rgb: (H, W, 3) uint8 RGB array, or PNG/JPEG bytes.
            depth: (H, W) uint16 / float32 array in sensor units, or 16-bit PNG bytes.
            intrinsics: mapping with fx, fy, cx, cy (pixels), or a 3×3 matrix K.
            depth_scale: metres per depth unit.
            timeout_s: this call's timeout (default: the client's).
            request_id, frame_id, stamp: echoed in the result.
            workspace_mask, object_mask: optional (H, W) masks (non-zero = True) or PNG bytes.
            **options: detection options: ``top_k``/``max_grasps``, ``min_score``, ``nms_distance``,
                ``nms_angle_deg``, ``min_width``, ``max_width``, ``collision_check``, ``roi``,
                ``extrinsics`` (4×4 camera-to-base), ``base_frame_id``; ``workspace="auto"`` (only grasps on
                things standing on the dominant support surface), ``workspace_box`` (x_min, y_min, z_min,
                x_max, y_max, z_max in m) with ``workspace_box_frame`` ``"camera"`` or ``"base"``, and
                ``rank="geometry"`` (network score combined with an antipodal contact score).

        Returns:
            :class:`DetectResult` (``.grasps``, ``.timings``, ``.warnings``, ``.model_id``); the async
            clients return a coroutine that gives it.

        Raises:
            InvalidRequest: bad input (``.field`` names it), before sending when the client can tell.
            PayloadTooLarge, Overloaded, DeadlineExceeded, ServerUnavailable, ServerError.
        """

        def request() -> Any:
            frame = encode_frame(
                rgb, depth, intrinsics, depth_scale=depth_scale, request_id=request_id, frame_id=frame_id,
                stamp=stamp, workspace_mask=workspace_mask, object_mask=object_mask, **options,
            )  # fmt: skip
            if self._shm_pool is None:
                return self._prepare(frame)
            lease = self._shm_pool.lease(frame)
            return Leased(self._prepare(frame, lease), lease)

        return self._call(request, timeout_s)

    @abstractmethod
    def _prepare(self, frame: EncodedFrame, lease: SharedMemoryLease | None = None) -> Any:
        """The transport's request for a checked, encoded frame (built once, sent on every attempt); with a
        ``lease``, the parts it holds travel as shared-memory references instead of bytes."""

    @abstractmethod
    def _call(self, request: Callable[[], Any], timeout_s: float | None) -> R:
        """Build the request with ``request()`` (once, however many attempts follow) and send it with
        retries within ``timeout_s`` (default: the client's)."""


class BaseGraspClient(DetectMethods[DetectResult]):
    """The method set both synchronous clients offer (``GraspClient``, ``GraspGrpcClient``)."""

    @abstractmethod
    def close(self) -> None:
        """Release the connection."""

    def __enter__(self: _Client) -> _Client:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def _call(self, request: Callable[[], Any], timeout_s: float | None) -> DetectResult:
        built, lease = _unwrap(request())
        try:
            return call_with_retry(lambda remaining: self._send(built, remaining), self.retry,
                                   timeout_s or self.timeout_s)  # fmt: skip
        finally:
            if lease is not None:
                lease.release()

    @abstractmethod
    def _send(self, request: Any, remaining_s: float | None) -> DetectResult:
        """One attempt within the remaining deadline; raises the client's errors."""


class AsyncBaseGraspClient(DetectMethods[AwaitedResult]):
    """The method set both asyncio clients offer (``AsyncGraspClient``, ``AsyncGraspGrpcClient``)."""

    @abstractmethod
    async def close(self) -> None:
        """Release the connection."""

    async def __aenter__(self: _AsyncClient) -> _AsyncClient:
        return self

    async def __aexit__(self, *exc: object) -> None:
        await self.close()

    async def _call(self, request: Callable[[], Any], timeout_s: float | None) -> DetectResult:
        if self._shm_pool is None:
            built, lease = request(), None
        else:
            # The copy into the slot (and, on the first frame, the region's registration, which
            # ``_register_region`` sends back to this loop) runs in a worker thread, off the event loop.
            self._loop = asyncio.get_running_loop()
            built, lease = _unwrap(await asyncio.to_thread(request))
        try:
            return await acall_with_retry(
                lambda remaining: self._send(built, remaining), self.retry, timeout_s or self.timeout_s
            )
        finally:
            if lease is not None:
                lease.release()

    def _register_region(self, name: str, byte_size: int) -> None:
        """The pool's registration callback, called from the worker thread: run the RPC on the loop."""
        asyncio.run_coroutine_threadsafe(self._aregister_region(name, byte_size), self._loop).result()

    def _unregister_region(self, name: str) -> None:
        asyncio.run_coroutine_threadsafe(self._aunregister_region(name), self._loop).result()

    @abstractmethod
    async def _aregister_region(self, name: str, byte_size: int) -> None:
        """Register a shared-memory region with the server (the transport's lifecycle call)."""

    @abstractmethod
    async def _aunregister_region(self, name: str) -> None:
        """Unregister a shared-memory region."""

    async def _close_shared_memory(self) -> None:
        """Unregister (on this loop) and unlink the client's region, if it has one."""
        if self._shm_pool is None:
            return
        name = self._shm_pool.region_name
        if name is not None:
            try:
                await self._aunregister_region(name)
            except Exception:  # noqa: BLE001 - the server may be gone; the region is still ours to unlink
                pass
        self._shm_pool.close(notify=False)

    @abstractmethod
    async def _send(self, request: Any, remaining_s: float | None) -> DetectResult:
        """One attempt within the remaining deadline; raises the client's errors."""
