"""REST client: ``GraspClient(url).detect(rgb, depth, intrinsics, **options)``, and what its asyncio twin
(``AsyncGraspClient``, ``_async_rest.py``) shares with it.

Three body formats (``transport=``): ``"raw"`` (default, ``application/octet-stream`` with a JSON header
of ``X-Header-Length`` bytes, then the pixel bytes: the fastest), ``"multipart"`` and ``"json"``
(base64, slow: for small tests).

Shared by both flavours, so only the I/O differs between them: :class:`RestClientCommon` (the constructor,
``_prepare``, the POST's headers), :func:`body_from_frame` (an encoded frame → the request body),
:func:`transport_errors` (httpx failures → the client's errors) and :func:`result_from_response` /
:func:`model_info_from_response` (a response → the result, or the error its status means).
"""

from __future__ import annotations

import base64
import json
import secrets
from collections.abc import AsyncIterator, Callable, Iterator
from contextlib import contextmanager
from typing import Any, Generic, TypeVar

import httpx

from e3grasp_client._base import BaseGraspClient
from e3grasp_client._errors import DeadlineExceeded, E3GraspError, ServerUnavailable
from e3grasp_client._frames import EncodedFrame, Part
from e3grasp_client._http_status import raise_for_response
from e3grasp_client._result import DetectResult
from e3grasp_client._retry import RetryPolicy
from e3grasp_client.rest_json import result_from_json
from e3grasp_client.shared_memory import DEFAULT_SLOTS, SharedMemoryLease, SharedMemoryPool

TRANSPORTS = ("raw", "multipart", "json")
_MIME = {"raw": "application/octet-stream", "png": "image/png", "jpeg": "image/jpeg"}
# Send slices this big: about what one send() moves on loopback, so no slice is copied twice.
CHUNK_BYTES = 256 * 1024
DETECT_PATH, MODEL_PATH, LIVE_PATH, READY_PATH = "/v1/grasps", "/v1/model", "/livez", "/readyz"
SHM_PATH = "/v1/shared-memory/{name}/{action}"


# The connection pool's class: httpx.Client (GraspClient) or httpx.AsyncClient (AsyncGraspClient).
HttpClient = TypeVar("HttpClient", httpx.Client, httpx.AsyncClient)


class RestClientCommon(Generic[HttpClient]):
    """Constructor, request building and the POST's options of ``GraspClient`` and ``AsyncGraspClient``.

    The two differ in ``_http_class``, the httpx client their pool is (both take the same arguments).
    """

    _http_class: type[HttpClient]
    _shm_pool: SharedMemoryPool | None
    # The flavour's region calls: the sync client posts them, the async one runs them on its loop.
    _register_region: Callable[[str, int], None]
    _unregister_region: Callable[[str], None]

    def __init__(
        self,
        url: str,
        *,
        transport: str = "raw",
        timeout_s: float = 10.0,
        retry: RetryPolicy | None = None,
        headers: dict[str, str] | None = None,
        max_connections: int = 100,
        shared_memory: bool = False,
        shared_memory_slots: int = DEFAULT_SLOTS,
    ) -> None:
        """The arguments are described on :class:`GraspClient`."""
        if transport not in TRANSPORTS:
            raise ValueError(f"transport must be one of {TRANSPORTS}, got {transport!r}")
        self.url = url.rstrip("/")
        self.transport = transport
        self.timeout_s = timeout_s
        self.retry = retry or RetryPolicy()
        limits = httpx.Limits(max_connections=max_connections, max_keepalive_connections=max_connections)
        self._http: HttpClient = self._http_class(base_url=self.url, headers=headers, timeout=timeout_s, limits=limits)
        if shared_memory:
            self._shm_pool = SharedMemoryPool(self._register_region, self._unregister_region, shared_memory_slots)

    def _prepare(self, frame: EncodedFrame, lease: SharedMemoryLease | None = None) -> RequestBody:
        return body_from_frame(frame, self.transport, lease)

    def _timeout(self, timeout_s: float | None) -> float:
        return timeout_s or self.timeout_s

    def _post_options(self, body: RequestBody, remaining_s: float | None) -> dict[str, Any]:
        """``headers`` and ``timeout`` of one ``POST /v1/grasps`` attempt (the deadline goes to the server)."""
        headers = {**body.headers, "Content-Length": str(body.length)}
        if remaining_s is not None:
            headers["X-Request-Timeout-Ms"] = f"{remaining_s * 1000.0:.0f}"
        return {"headers": headers, "timeout": self._timeout(remaining_s)}


@contextmanager
def transport_errors(what: str, url: str) -> Iterator[None]:
    """Map httpx's timeouts to ``DeadlineExceeded`` and its connection failures to ``ServerUnavailable``."""
    try:
        yield
    except httpx.TimeoutException as err:
        raise DeadlineExceeded(f"{what} timed out: {err}") from None
    except httpx.TransportError as err:
        # chained, so a caller can tell a refused connection (httpx.ConnectError: nothing was sent) from one
        # that broke with the request in flight
        raise ServerUnavailable(f"cannot reach {url}: {err}") from err


def result_from_response(response: httpx.Response) -> DetectResult:
    """The ``DetectResult`` of a ``POST /v1/grasps`` response, or the error its status means."""
    raise_for_response(response)
    return result_from_json(response.json())


def model_info_from_response(response: httpx.Response) -> dict[str, Any]:
    """The body of a ``GET /v1/model`` response, or the error its status means."""
    raise_for_response(response)
    info: dict[str, Any] = response.json()
    return info


class GraspClient(RestClientCommon[httpx.Client], BaseGraspClient):
    """Synchronous REST client of the e3grasp service (``AsyncGraspClient`` is its asyncio twin).

    Args:
        url: base URL, e.g. ``"http://localhost:8000"``.
        transport: body format: ``"raw"`` (fastest), ``"multipart"`` or ``"json"``.
        timeout_s: default per-call timeout (connect + queue + compute), also sent to the server as the
            request's deadline so it never computes an answer nobody waits for.
        retry: retry policy for 503 / connection failures (honours Retry-After).
        headers: extra HTTP headers (e.g. auth for a gateway).
        max_connections: most connections the pool keeps open (= requests in flight at once, for a client
            shared by threads or, in ``AsyncGraspClient``, by tasks); more wait for one within their timeout.
        shared_memory: same host as a server started with ``--shared-memory``: raw pixels go through a
            shared-memory region this client owns instead of the socket (docs/shared-memory.md).
        shared_memory_slots: frames that may be in flight at once through the region.

    Example:
        >>> with GraspClient("http://localhost:8000") as client:  # doctest: +SKIP
        ...     result = client.detect(rgb, depth, {"fx": 615, "fy": 615, "cx": 320, "cy": 240}, top_k=5)
        ...     best = result.grasps.top(1)
    """

    _http_class = httpx.Client

    # ----------------------------------------------------------------- lifecycle
    def close(self) -> None:
        """Close the connection pool (and unregister and unlink the shared-memory region, if any)."""
        if self._shm_pool is not None:
            self._shm_pool.close()
        self._http.close()

    def _register_region(self, name: str, byte_size: int) -> None:
        path = SHM_PATH.format(name=name, action="register")
        with transport_errors(f"POST {path}", self.url):
            raise_for_response(self._http.post(path, params={"byte_size": byte_size}))

    def _unregister_region(self, name: str) -> None:
        path = SHM_PATH.format(name=name, action="unregister")
        with transport_errors(f"POST {path}", self.url):
            raise_for_response(self._http.post(path))

    # ----------------------------------------------------------------- health and info
    def _get(self, path: str, timeout_s: float | None) -> httpx.Response:
        with transport_errors(f"GET {path}", self.url):
            return self._http.get(path, timeout=self._timeout(timeout_s))

    def _answers_ok(self, path: str, timeout_s: float | None) -> bool:
        try:
            return self._get(path, timeout_s).status_code == 200
        except E3GraspError:
            return False

    def is_live(self, timeout_s: float | None = None) -> bool:
        """``GET /livez`` answers 200 (False when unreachable)."""
        return self._answers_ok(LIVE_PATH, timeout_s)

    def is_ready(self, timeout_s: float | None = None) -> bool:
        """``GET /readyz`` answers 200: weights loaded, warmed up, not draining."""
        return self._answers_ok(READY_PATH, timeout_s)

    def model_info(self, timeout_s: float | None = None) -> dict[str, Any]:
        """``GET /v1/model``: model id, variant, input size, config, card and server limits."""
        return model_info_from_response(self._get(MODEL_PATH, timeout_s))

    # ----------------------------------------------------------------- detect
    def _send(self, body: RequestBody, remaining_s: float | None) -> DetectResult:
        content: Any = body.chunks()  # memoryview slices: httpx sends any bytes-like chunk, views avoid copies
        with transport_errors(f"POST {DETECT_PATH}", self.url):
            response = self._http.post(DETECT_PATH, content=content, **self._post_options(body, remaining_s))
        return result_from_response(response)


def body_from_frame(frame: EncodedFrame, transport: str, lease: SharedMemoryLease | None = None) -> RequestBody:
    """The REST request body of a checked, encoded frame in body format ``transport`` (pixels stay views).

    The one step from an :class:`EncodedFrame` to a REST request: ``GraspClient`` and ``AsyncGraspClient``
    both call it (``RestClientCommon._prepare``). With a ``lease`` holding the pixels, the body is a small
    JSON document with ``rgb_shm`` / ``depth_shm`` references, whatever ``transport`` says.
    """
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
    if lease is not None and (lease.rgb or lease.depth):
        return _json_body(meta, frame.rgb, frame.depth, frame.masks, lease)
    build = {"raw": _raw_body, "multipart": _multipart_body, "json": _json_body}[transport]
    return build(meta, frame.rgb, frame.depth, frame.masks)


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


def _json_body(
    meta: dict[str, Any], rgb: Part, depth: Part, masks: dict[str, Part], lease: SharedMemoryLease | None = None
) -> RequestBody:
    """JSON with base64 payloads; an image the ``lease`` holds goes as its ``*_shm`` reference instead."""
    body = {**meta, **{name: base64.b64encode(part.data).decode() for name, part in masks.items()}}
    for name, part in (("rgb", rgb), ("depth", depth)):
        ref = getattr(lease, name) if lease is not None else None
        if ref is not None:
            body[f"{name}_shm"] = ref.as_dict()
        else:
            body[name] = base64.b64encode(part.data).decode()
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

    async def achunks(self) -> AsyncIterator[memoryview]:
        """:meth:`chunks` as an async iterator, the body type of ``httpx.AsyncClient``."""
        for chunk in self.chunks():
            yield chunk
