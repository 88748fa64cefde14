"""What the REST and gRPC clients share: the ``detect`` signature, the frame checks, retries, lifecycle.

A transport supplies two things: ``_prepare`` (an :class:`EncodedFrame` → its own request: an HTTP body
or a ``DetectPayload``) and ``_send`` (one attempt within the remaining deadline). Everything else, the
checks that fail before sending included, is written once here, as httpx's ``BaseClient`` does for its
sync and async clients.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from typing import Any, TypeVar

from e3grasp_client._frames import EncodedFrame, ImageLike, encode_frame
from e3grasp_client._result import DetectResult
from e3grasp_client._retry import RetryPolicy, call_with_retry

_Client = TypeVar("_Client", bound="BaseGraspClient")


class BaseGraspClient(ABC):
    """The method set both synchronous clients offer (``GraspClient``, ``GraspGrpcClient``)."""

    timeout_s: float
    retry: RetryPolicy

    # ----------------------------------------------------------------- lifecycle
    @abstractmethod
    def close(self) -> None:
        """Release the connection."""

    def __enter__(self: _Client) -> _Client:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # ----------------------------------------------------------------- detect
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
    ) -> DetectResult:
        """Detect grasps in one frame.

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
            :class:`DetectResult` (``.grasps``, ``.timings``, ``.warnings``, ``.model_id``).

        Raises:
            InvalidRequest: bad input (``.field`` names it), before sending when the client can tell.
            PayloadTooLarge, Overloaded, DeadlineExceeded, ServerUnavailable, ServerError.
        """
        frame = encode_frame(
            rgb, depth, intrinsics, depth_scale=depth_scale, request_id=request_id, frame_id=frame_id,
            stamp=stamp, workspace_mask=workspace_mask, object_mask=object_mask, **options,
        )  # fmt: skip
        return self._call(self._prepare(frame), timeout_s)

    def _call(self, request: Any, timeout_s: float | None) -> DetectResult:
        """Send ``request`` with retries within ``timeout_s`` (default: the client's)."""
        return call_with_retry(lambda remaining: self._send(request, remaining), self.retry,
                               timeout_s or self.timeout_s)  # fmt: skip

    @abstractmethod
    def _prepare(self, frame: EncodedFrame) -> Any:
        """The transport's request for a checked, encoded frame (built once, sent on every attempt)."""

    @abstractmethod
    def _send(self, request: Any, remaining_s: float | None) -> DetectResult:
        """One attempt within the remaining deadline; raises the client's errors."""
