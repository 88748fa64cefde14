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

from e3grasp_client._base import BaseGraspClient
from e3grasp_client._errors import DeadlineExceeded, E3GraspError, ServerUnavailable
from e3grasp_client._frames import EncodedFrame, Part
from e3grasp_client._http_status import raise_for_response
from e3grasp_client._result import DetectResult
from e3grasp_client._retry import RetryPolicy
from e3grasp_client.rest_json import result_from_json

TRANSPORTS = ("raw", "multipart", "json")
_MIME = {"raw": "application/octet-stream", "png": "image/png", "jpeg": "image/jpeg"}
# Send slices this big: about what one send() moves on loopback, so no slice is copied twice.
CHUNK_BYTES = 256 * 1024


class GraspClient(BaseGraspClient):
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
    def _prepare(self, frame: EncodedFrame) -> RequestBody:
        meta: dict[str, Any] = {
            "intrinsics": frame.intrinsics,
            "depth_scale": frame.depth_scale,
            "rgb_encoding": frame.rgb.encoding,
            "depth_encoding": frame.depth.encoding,
            "options": frame.options,
            "request_id": frame.request_id,
            "frame_id": frame.frame_id,
            "stamp": frame.stamp,
        }
        if frame.size.height is not None:
            meta["height"], meta["width"] = frame.size.height, frame.size.width
        if frame.depth.dtype is not None:
            meta["depth_dtype"] = frame.depth.dtype
        for name, part in frame.masks.items():
            meta[f"{name}_encoding"] = part.encoding
        build = {"raw": self._raw_body, "multipart": self._multipart_body, "json": self._json_body}[self.transport]
        return build(meta, frame.rgb, frame.depth, frame.masks)

    def _send(self, body: RequestBody, remaining_s: float | None) -> DetectResult:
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
