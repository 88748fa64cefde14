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

from abc import ABC, abstractmethod
from collections.abc import Callable, Coroutine
from typing import Any, Generic, TypeVar

from e3grasp_client._frames import EncodedFrame, ImageLike, encode_frame
from e3grasp_client._result import DetectResult
from e3grasp_client._retry import RetryPolicy, acall_with_retry, call_with_retry

_Client = TypeVar("_Client", bound="BaseGraspClient")
_AsyncClient = TypeVar("_AsyncClient", bound="AsyncBaseGraspClient")
# What ``detect`` returns: a DetectResult (sync clients) or a coroutine that gives one (async clients).
R = TypeVar("R")
AwaitedResult = Coroutine[Any, Any, DetectResult]


class DetectMethods(ABC, Generic[R]):
    """``detect`` and the transport hooks, written once for the sync and the async clients."""

    timeout_s: float
    retry: RetryPolicy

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
            return self._prepare(frame)

        return self._call(request, timeout_s)

    @abstractmethod
    def _prepare(self, frame: EncodedFrame) -> Any:
        """The transport's request for a checked, encoded frame (built once, sent on every attempt)."""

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
        built = request()
        return call_with_retry(lambda remaining: self._send(built, remaining), self.retry, timeout_s or self.timeout_s)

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
        built = request()
        return await acall_with_retry(
            lambda remaining: self._send(built, remaining), self.retry, timeout_s or self.timeout_s
        )

    @abstractmethod
    async def _send(self, request: Any, remaining_s: float | None) -> DetectResult:
        """One attempt within the remaining deadline; raises the client's errors."""
