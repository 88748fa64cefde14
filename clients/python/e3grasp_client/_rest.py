"""REST client: ``GraspClient(url).detect(rgb, depth, intrinsics, **options)``.

Three body formats (``transport=``): ``"raw"`` (default, ``application/octet-stream`` with a JSON header
of ``X-Header-Length`` bytes, then the pixel bytes: the fastest), ``"multipart"`` and ``"json"``
(base64, slow: for small tests).
"""

from __future__ import annotations

import base64
import json
import secrets
from collections.abc import Iterator
from typing import Any

import httpx

from e3grasp_client._errors import (
    DeadlineExceeded,
    E3GraspError,
    InvalidRequest,
    Overloaded,
    PayloadTooLarge,
    ServerError,
    ServerUnavailable,
)
from e3grasp_client._frames import (
    ImageLike,
    Part,
    check_same_size,
    encode_depth,
    encode_mask,
    encode_rgb,
    normalize_intrinsics,
    normalize_options,
)
from e3grasp_client._result import DetectResult
from e3grasp_client._retry import RetryPolicy, call_with_retry
from e3grasp_client.grasps import Grasps

TRANSPORTS = ("raw", "multipart", "json")
_MIME = {"raw": "application/octet-stream", "png": "image/png", "jpeg": "image/jpeg"}
# Send slices this big: about what one send() moves on loopback, so no slice is copied twice.
CHUNK_BYTES = 256 * 1024


def _retry_after(response: httpx.Response) -> float | None:
    value = response.headers.get("retry-after")
    try:
        return float(value) if value is not None else None
    except ValueError:
        return None


def raise_for_response(response: httpx.Response) -> None:
    """Map an error response to the client's error tree."""
    if response.status_code < 400:
        return
    try:
        error = response.json().get("error", {})
    except (ValueError, AttributeError):
        error = {}
    message = str(error.get("message") or response.text[:200] or response.reason_phrase)
    code, status = error.get("code", ""), response.status_code
    if status == 413:
        raise PayloadTooLarge(message)
    if status == 503:
        if code == "overloaded":
            raise Overloaded(message, _retry_after(response))
        raise ServerUnavailable(message)
    if status == 504:
        raise DeadlineExceeded(message)
    if 400 <= status < 500:
        raise InvalidRequest(message, error.get("field"))
    raise ServerError(f"HTTP {status}: {message}")


def result_from_json(body: dict[str, Any]) -> DetectResult:
    """A ``DetectResult`` from the REST response body."""
    grasps = Grasps.from_dicts(body.get("grasps") or [], frame_id=body.get("frame_id") or "camera")
    base = body.get("grasps_base")
    return DetectResult(
        grasps=grasps,
        grasps_base=None if base is None else Grasps.from_dicts(base, frame_id=body.get("base_frame_id") or "base"),
        timings=dict(body.get("timings_ms") or {}),
        warnings=list(body.get("warnings") or []),
        model_id=body.get("model_id", ""),
        request_id=body.get("request_id", ""),
        stamp=float(body.get("stamp") or 0.0),
        options=dict(body.get("options") or {}),
    )


class GraspClient:
    """Synchronous REST client of the e3grasp service.

    Args:
        url: base URL, e.g. ``"http://localhost:8000"``.
        transport: body format: ``"raw"`` (fastest), ``"multipart"`` or ``"json"``.
        timeout_s: default per-call timeout (connect + queue + compute), also sent to the server as the
            request's deadline so it never computes an answer nobody waits for.
        retry: retry policy for 503 / connection failures (honours Retry-After).
        headers: extra HTTP headers (e.g. auth for a gateway).

    Example:
        >>> with GraspClient("http://localhost:8000") as client:  # doctest: +SKIP
        ...     result = client.detect(rgb, depth, {"fx": 615, "fy": 615, "cx": 320, "cy": 240}, top_k=5)
        ...     best = result.grasps.top(1)
    """

    def __init__(
        self,
        url: str,
        *,
        transport: str = "raw",
        timeout_s: float = 10.0,
        retry: RetryPolicy | None = None,
        headers: dict[str, str] | None = None,
    ) -> None:
        if transport not in TRANSPORTS:
            raise ValueError(f"transport must be one of {TRANSPORTS}, got {transport!r}")
        self.url = url.rstrip("/")
        self.transport = transport
        self.timeout_s = timeout_s
        self.retry = retry or RetryPolicy()
        self._http = httpx.Client(base_url=self.url, headers=headers, timeout=timeout_s)

    # ----------------------------------------------------------------- lifecycle
    def close(self) -> None:
        """Close the connection pool."""
        self._http.close()

    def __enter__(self) -> GraspClient:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # ----------------------------------------------------------------- health and info
    def _get(self, path: str, timeout_s: float | None) -> httpx.Response:
        try:
            return self._http.get(path, timeout=timeout_s or self.timeout_s)
        except httpx.TimeoutException as err:
            raise DeadlineExceeded(f"GET {path} timed out: {err}") from None
        except httpx.TransportError as err:
            raise ServerUnavailable(f"cannot reach {self.url}: {err}") from None

    def is_live(self, timeout_s: float | None = None) -> bool:
        """``GET /livez`` answers 200 (False when unreachable)."""
        try:
            return self._get("/livez", timeout_s).status_code == 200
        except E3GraspError:
            return False

    def is_ready(self, timeout_s: float | None = None) -> bool:
        """``GET /readyz`` answers 200: weights loaded, warmed up, not draining."""
        try:
            return self._get("/readyz", timeout_s).status_code == 200
        except E3GraspError:
            return False

    def model_info(self, timeout_s: float | None = None) -> dict[str, Any]:
        """``GET /v1/model``: model id, variant, input size, config, card and server limits."""
        response = self._get("/v1/model", timeout_s)
        raise_for_response(response)
        return response.json()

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
        rgb_part, depth_part = encode_rgb(rgb), encode_depth(depth)
        check_same_size(rgb_part, depth_part)
        masks = {n: encode_mask(m, n) for n, m in (("workspace_mask", workspace_mask), ("object_mask", object_mask))
                 if m is not None}  # fmt: skip
        meta: dict[str, Any] = {
            "intrinsics": normalize_intrinsics(intrinsics),
            "depth_scale": float(depth_scale),
            "rgb_encoding": rgb_part.encoding,
            "depth_encoding": depth_part.encoding,
            "options": normalize_options(options),
            "request_id": request_id,
            "frame_id": frame_id,
            "stamp": float(stamp),
        }
        size = rgb_part if rgb_part.height is not None else depth_part
        if size.height is not None:
            meta["height"], meta["width"] = size.height, size.width
        if depth_part.dtype is not None:
            meta["depth_dtype"] = depth_part.dtype
        for name, part in masks.items():
            meta[f"{name}_encoding"] = part.encoding
        build = {"raw": self._raw_body, "multipart": self._multipart_body, "json": self._json_body}[self.transport]
        body = build(meta, rgb_part, depth_part, masks)
        return call_with_retry(lambda remaining: self._post(body, remaining), self.retry,
                               timeout_s or self.timeout_s)  # fmt: skip

    def _post(self, body: RequestBody, remaining_s: float | None) -> DetectResult:
        headers = {**body.headers, "Content-Length": str(body.length)}
        if remaining_s is not None:
            headers["X-Request-Timeout-Ms"] = f"{remaining_s * 1000.0:.0f}"
        try:
            response = self._http.post(
                "/v1/grasps",
                content=body.chunks(),  # type: ignore[arg-type]  # any bytes-like chunk works; views avoid copies
                headers=headers,
                timeout=remaining_s or self.timeout_s,
            )
        except httpx.TimeoutException as err:
            raise DeadlineExceeded(f"POST /v1/grasps timed out: {err}") from None
        except httpx.TransportError as err:
            raise ServerUnavailable(f"cannot reach {self.url}: {err}") from None
        raise_for_response(response)
        return result_from_json(response.json())

    @staticmethod
    def _raw_body(meta: dict[str, Any], rgb: Part, depth: Part, masks: dict[str, Part]) -> RequestBody:
        meta = {**meta, "rgb_bytes": len(rgb.data), "depth_bytes": len(depth.data)}
        for name, part in masks.items():
            meta[f"{name}_bytes"] = len(part.data)
        header = json.dumps(meta).encode()
        tail = [masks[n].data for n in ("workspace_mask", "object_mask") if n in masks]
        return RequestBody(
            [header, rgb.data, depth.data, *tail],
            {"Content-Type": "application/octet-stream", "X-Header-Length": str(len(header))},
        )

    @staticmethod
    def _multipart_body(meta: dict[str, Any], rgb: Part, depth: Part, masks: dict[str, Part]) -> RequestBody:
        # meta goes first and declares the part lengths, so the server can check the boundary where each
        # part should end instead of scanning the pixels for it.
        fields = [("rgb", rgb), ("depth", depth), *masks.items()]
        meta = {**meta, **{f"{name}_bytes": len(part.data) for name, part in fields}}
        boundary = secrets.token_hex(16)
        buffers: list[bytes | memoryview] = [
            _part_header(boundary, "meta", "application/json"),
            json.dumps(meta).encode(),
            b"\r\n",
        ]
        for name, part in fields:
            buffers += [_part_header(boundary, name, _MIME[part.encoding], filename=name), part.data, b"\r\n"]
        buffers.append(f"--{boundary}--\r\n".encode())
        return RequestBody(buffers, {"Content-Type": f"multipart/form-data; boundary={boundary}"})

    @staticmethod
    def _json_body(meta: dict[str, Any], rgb: Part, depth: Part, masks: dict[str, Part]) -> RequestBody:
        body = {
            **meta,
            "rgb": base64.b64encode(rgb.data).decode(),
            "depth": base64.b64encode(depth.data).decode(),
            **{name: base64.b64encode(part.data).decode() for name, part in masks.items()},
        }
        return RequestBody([json.dumps(body).encode()], {"Content-Type": "application/json"})


def _part_header(boundary: str, name: str, content_type: str, filename: str | None = None) -> bytes:
    disposition = f'form-data; name="{name}"' + (f'; filename="{filename}"' if filename else "")
    return f"--{boundary}\r\nContent-Disposition: {disposition}\r\nContent-Type: {content_type}\r\n\r\n".encode()


class RequestBody:
    """A request body as a list of buffers, sent in :data:`CHUNK_BYTES` slices with a Content-Length.

    Why slices: httpcore's blocking write re-slices the unsent rest of a ``bytes`` body after every
    ``send()``, which copies it again each time; a 4.6 MB body sent whole costs several ms of copying
    on loopback. Sending slices of views keeps the copies to one per slice and none of the pixels.
    """

    def __init__(self, buffers: list[bytes | memoryview], headers: dict[str, str]) -> None:
        self.buffers = [memoryview(b).cast("B") for b in buffers]
        self.headers = headers
        self.length = sum(b.nbytes for b in self.buffers)

    def chunks(self) -> Iterator[memoryview]:
        """The body in slices of at most ``CHUNK_BYTES`` (a fresh iterator per attempt, for retries)."""
        for buffer in self.buffers:
            for start in range(0, buffer.nbytes, CHUNK_BYTES):
                yield buffer[start : start + CHUNK_BYTES]
