"""gRPC client: ``GraspGrpcClient(target).detect(...)`` (unary) and ``.stream(frames)`` (bidirectional), and
what its asyncio twin (``AsyncGraspGrpcClient``, ``_async_grpc.py``, on ``grpc.aio``) shares with it.

Message limits are raised on the client as well (64 MiB), so a 1280x720 RGB-D frame (4.6 MB, over
gRPC's 4 MiB default) passes and the server's own limit decides what is too large.

Shared by both flavours, so only the I/O differs between them: :class:`GrpcClientCommon` (the constructor, the
bound RPCs, ``_prepare``), :func:`payload_from_frame` (an encoded frame → the request), :func:`rpc_errors`
/ :func:`error_from_rpc` (a gRPC status → the client's errors), :func:`result_from_proto`,
:func:`health_name`, :func:`model_info_dict` and :class:`StreamFeed` (a stream's frames → its requests).
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from collections.abc import AsyncIterable, AsyncIterator, Callable, Iterable, Iterator, Mapping
from typing import Any

import grpc
import numpy as np
from google.protobuf import json_format

from e3grasp_client._auth import ApiKeyInterceptor, open_channel
from e3grasp_client._base import BaseGraspClient
from e3grasp_client._errors import InvalidRequest
from e3grasp_client._frames import EncodedFrame, Frame, ImageLike, Part, encode_frame
from e3grasp_client._grpc_status import error_from_rpc, rpc_errors, stream_error
from e3grasp_client._result import DetectResult
from e3grasp_client._retry import RetryPolicy
from e3grasp_client.shared_memory import DEFAULT_SLOTS, SharedMemoryLease, SharedMemoryPool
from e3grasp_client.wire import SERVICE_NAME, DetectPayload, encode_request, grasps_from_proto, pb, pb_grpc

CLIENT_MAX_MESSAGE_BYTES = 64 * 1024 * 1024
READINESS_SERVICE = SERVICE_NAME
DETECT_METHOD = f"/{READINESS_SERVICE}/Detect"
STREAM_METHOD = f"/{READINESS_SERVICE}/DetectStream"
_ENCODING = {"raw": pb.ENCODING_RAW, "png": pb.ENCODING_PNG, "jpeg": pb.ENCODING_JPEG}
_DTYPE = {"uint16": pb.DEPTH_DTYPE_UINT16, "float32": pb.DEPTH_DTYPE_FLOAT32}
_SCALARS = {"max_grasps", "min_score", "nms_distance", "nms_angle_deg", "min_width", "max_width",
            "collision_check", "base_frame_id", "track", "workspace", "workspace_box_frame", "rank"}  # fmt: skip


def result_from_proto(msg: pb.DetectResponse) -> DetectResult:
    """A ``DetectResult`` from a DetectResponse."""
    result = DetectResult(
        grasps=grasps_from_proto(msg.grasps, msg.frame_id or "camera"),
        timings=dict(msg.timings_ms),
        warnings=list(msg.warnings),
        model_id=msg.model_id,
        request_id=msg.request_id,
        stamp=msg.stamp,
        options=json_format.MessageToDict(msg.applied_options) if msg.HasField("applied_options") else {},
        dropped_request_ids=list(msg.dropped_request_ids),
        error=stream_error(msg.error) if msg.HasField("error") else None,
    )
    if msg.base_frame_id:
        result.grasps_base = grasps_from_proto(msg.grasps_base, msg.base_frame_id)
    return result


def _options_proto(options: Mapping[str, Any], masks: Mapping[str, Part]) -> pb.DetectOptions:
    out = pb.DetectOptions()
    for key, value in options.items():
        if key in _SCALARS:
            try:
                setattr(out, key, value)
            except (TypeError, ValueError) as err:
                raise InvalidRequest(f"options.{key}: {err}", f"options.{key}") from None
        elif key in ("roi", "workspace_box"):
            getattr(out, key).extend(float(v) for v in value)
        elif key == "extrinsics":
            out.extrinsics.extend(float(v) for v in np.asarray(value, dtype=np.float64).reshape(-1))
        else:
            raise InvalidRequest(f"options.{key}: unknown option", f"options.{key}")
    for name, part in masks.items():
        getattr(out, name).CopyFrom(pb.Mask(data=bytes(part.data), encoding=_ENCODING[part.encoding]))
    return out


def build_payload(rgb: ImageLike, depth: ImageLike, intrinsics: Any, **kwargs: Any) -> DetectPayload:
    """A request from numpy arrays (or PNG/JPEG bytes) whose pixels stay views of the arrays until it is
    serialised; checks shapes before anything is sent. Keep the arrays unchanged until the call returns.

    Takes the arguments of ``detect`` (``depth_scale``, ``request_id``, ``frame_id``, ``stamp``, masks,
    options) except ``timeout_s``.
    """
    return payload_from_frame(encode_frame(rgb, depth, intrinsics, **kwargs))


def payload_from_frame(frame: EncodedFrame, lease: SharedMemoryLease | None = None) -> DetectPayload:
    """The ``DetectPayload`` of a checked, encoded frame (the pixels stay views).

    The one step from an :class:`EncodedFrame` to a gRPC request: ``GraspGrpcClient`` and
    ``AsyncGraspGrpcClient`` both call it (``GrpcClientCommon._prepare``), and so do ``stream`` frames.
    With a ``lease``, the parts it holds travel as ``rgb_shm`` / ``depth_shm`` references, not bytes.
    """
    header = pb.DetectRequest(
        request_id=frame.request_id,
        rgb_encoding=_ENCODING[frame.rgb.encoding],
        depth_encoding=_ENCODING[frame.depth.encoding],
        depth_dtype=_DTYPE.get(frame.depth.dtype or "uint16", pb.DEPTH_DTYPE_UINT16),
        height=frame.size.height or 0,
        width=frame.size.width or 0,
        depth_scale=frame.depth_scale,
        intrinsics=pb.CameraIntrinsics(**frame.intrinsics),
        options=_options_proto(frame.options, frame.masks),
        frame_id=frame.frame_id,
        stamp=frame.stamp,
    )
    pixels = {"rgb": frame.rgb.data, "depth": frame.depth.data}
    for name, ref in (("rgb", lease.rgb if lease else None), ("depth", lease.depth if lease else None)):
        if ref is not None:
            getattr(header, f"{name}_shm").CopyFrom(
                pb.SharedMemoryRef(region=ref.region, offset=ref.offset, byte_size=ref.byte_size)
            )
            pixels[name] = b""
    return DetectPayload(header, pixels["rgb"], pixels["depth"])


def build_request(rgb: ImageLike, depth: ImageLike, intrinsics: Any, **kwargs: Any) -> pb.DetectRequest:
    """A self-contained DetectRequest message (the pixels copied in); same arguments as ``build_payload``."""
    return build_payload(rgb, depth, intrinsics, **kwargs).to_message()


class _HealthCodec:
    """grpc.health.v1 Check messages by hand (two fields), so the client needs no grpcio-health-checking."""

    @staticmethod
    def encode(service: str) -> bytes:
        data = service.encode()
        if not data:
            return b""
        if len(data) > 127:
            raise ValueError("service name too long")
        return b"\x0a" + bytes([len(data)]) + data

    @staticmethod
    def decode(data: bytes) -> int:
        # HealthCheckResponse { ServingStatus status = 1; } → b"\x08" + varint; absent = UNKNOWN (0).
        return data[1] if len(data) >= 2 and data[0] == 0x08 else 0


UNREACHABLE = "UNREACHABLE"
_HEALTH_NAMES = {1: "SERVING", 2: "NOT_SERVING", 3: "SERVICE_UNKNOWN"}


def health_name(status: int) -> str:
    """A grpc.health.v1 ServingStatus number as its name (``SERVING``, ``NOT_SERVING`` ...)."""
    return _HEALTH_NAMES.get(status, "UNKNOWN")


def model_info_dict(reply: pb.ModelInfo) -> dict[str, Any]:
    """A GetModelInfo reply as the dict ``model_info()`` returns (proto field names kept)."""
    return json_format.MessageToDict(reply, preserving_proto_field_name=True)


def channel_options(max_message_bytes: int) -> list[tuple[str, Any]]:
    """Channel options of both flavours: the send/receive limits raised to ``max_message_bytes``."""
    return [
        ("grpc.max_send_message_length", max_message_bytes),
        ("grpc.max_receive_message_length", max_message_bytes),
    ]


StreamFrame = Frame | Mapping[str, Any] | pb.DetectRequest | DetectPayload
Request = pb.DetectRequest | DetectPayload


def stream_request(frame: StreamFrame, number: str) -> Request:
    """One stream frame as its request, with id ``number`` when it brings none.

    ``Frame`` objects and mappings with its keys are checked and encoded (``build_payload``); prepared
    requests (``DetectRequest`` messages, ``build_payload`` results) go as they are.
    """
    if isinstance(frame, (pb.DetectRequest, DetectPayload)):
        header = frame if isinstance(frame, pb.DetectRequest) else frame.header
        if not header.request_id:
            header.request_id = number
        return frame
    f = frame if isinstance(frame, Frame) else Frame(**frame)
    return build_payload(
        f.rgb, f.depth, f.intrinsics, depth_scale=f.depth_scale, request_id=f.request_id or number,
        frame_id=f.frame_id, stamp=f.stamp, **f.options,
    )  # fmt: skip


class StreamFeed:
    """The requests of one ``DetectStream``: frames numbered "0", "1", ... and made requests by
    :func:`stream_request`, for the sync (:meth:`requests`) or the asyncio (:meth:`arequests`) channel.

    gRPC reports a failure of the request iterator (a bad frame, a camera error) only as a cancelled
    call; the feed keeps the failure, so the stream raises it instead (:meth:`error`).
    """

    def __init__(self, frames: Iterable[StreamFrame] | AsyncIterable[StreamFrame]) -> None:
        self._frames = frames
        self._count = 0
        self.failure: Exception | None = None

    def _next(self, frame: StreamFrame) -> Request:
        request = stream_request(frame, str(self._count))
        self._count += 1
        return request

    def requests(self) -> Iterator[Request]:
        """The requests of a sync iterable of frames."""
        try:
            if not isinstance(self._frames, Iterable):
                raise TypeError("GraspGrpcClient.stream takes an iterable of frames; use AsyncGraspGrpcClient")
            for frame in self._frames:
                yield self._next(frame)
        except Exception as err:
            self.failure = err
            raise

    async def arequests(self) -> AsyncIterator[Request]:
        """The requests of an async or a sync iterable of frames."""
        try:
            if isinstance(self._frames, AsyncIterable):
                async for frame in self._frames:
                    yield self._next(frame)
            else:
                for frame in self._frames:
                    yield self._next(frame)
        except Exception as err:
            self.failure = err
            raise

    def error(self, err: grpc.RpcError) -> Exception:
        """What the stream raises for ``err``: the feed's own failure, else the mapped status."""
        return self.failure or error_from_rpc(err)


class GrpcClientCommon(ABC):
    """Constructor, the bound RPCs and request building of ``GraspGrpcClient`` and ``AsyncGraspGrpcClient``.

    The two differ in ``_open_channel``: a ``grpc`` or a ``grpc.aio`` channel, and how the API key goes.
    """

    _shm_pool: SharedMemoryPool | None
    # The flavour's region calls: the sync client sends the RPC, the async one runs it on its loop.
    _register_region: Callable[[str, int], None]
    _unregister_region: Callable[[str], None]

    def __init__(
        self,
        target: str,
        *,
        timeout_s: float = 10.0,
        retry: RetryPolicy | None = None,
        max_message_bytes: int = CLIENT_MAX_MESSAGE_BYTES,
        api_key: str | None = None,
        tls: bool = False,
        root_certificates: bytes | None = None,
        shared_memory: bool = False,
        shared_memory_slots: int = DEFAULT_SLOTS,
    ) -> None:
        """The arguments are described on :class:`GraspGrpcClient`."""
        tls = tls or target.startswith("grpcs://") or root_certificates is not None
        self.target = target.removeprefix("grpc://").removeprefix("grpcs://")
        self.timeout_s = timeout_s
        self.retry = retry or RetryPolicy()
        self._channel = self._open_channel(channel_options(max_message_bytes), tls, root_certificates, api_key)
        self._bind(self._channel)
        if shared_memory:
            self._shm_pool = SharedMemoryPool(self._register_region, self._unregister_region, shared_memory_slots)

    @abstractmethod
    def _open_channel(
        self, options: list[tuple[str, Any]], tls: bool, root_certificates: bytes | None, api_key: str | None
    ) -> Any:
        """The channel to ``self.target`` (over TLS when ``tls``, trusting ``root_certificates`` when given)
        whose calls send ``api_key``."""

    def _bind(self, channel: Any) -> None:
        """The RPCs on ``channel`` (a ``grpc.Channel`` or a ``grpc.aio.Channel``: the same calls make them).

        Detect and DetectStream use the zero-copy request encoder (wire); GetModelInfo uses the stub.
        """
        self._stub = pb_grpc.GraspDetectionStub(channel)
        self._detect_rpc = channel.unary_unary(
            DETECT_METHOD, request_serializer=encode_request, response_deserializer=pb.DetectResponse.FromString
        )
        self._stream_rpc = channel.stream_stream(
            STREAM_METHOD, request_serializer=encode_request, response_deserializer=pb.DetectResponse.FromString
        )
        self._health = channel.unary_unary(
            "/grpc.health.v1.Health/Check",
            request_serializer=_HealthCodec.encode,
            response_deserializer=_HealthCodec.decode,
        )

    def _prepare(self, frame: EncodedFrame, lease: SharedMemoryLease | None = None) -> DetectPayload:
        return payload_from_frame(frame, lease)

    def _timeout(self, timeout_s: float | None) -> float:
        return timeout_s or self.timeout_s


class GraspGrpcClient(GrpcClientCommon, BaseGraspClient):
    """Synchronous gRPC client of the e3grasp service (``AsyncGraspGrpcClient`` is its asyncio twin).

    Args:
        target: ``host:port`` (a ``grpc://`` prefix is accepted).
        timeout_s: default per-call deadline, propagated to the server.
        retry: retry policy for RESOURCE_EXHAUSTED-with-retry-after and UNAVAILABLE.
        max_message_bytes: client-side send/receive limit.
        api_key: sent as ``x-api-key`` metadata on every call (servers started with ``E3GRASP_API_KEY``).
        tls: connect over TLS with the system's CA roots (also implied by a ``grpcs://`` prefix).
        root_certificates: PEM CA bundle to trust instead (implies TLS), e.g. a self-signed server cert.
        shared_memory: same host as a server started with ``--shared-memory``: raw pixels go through a
            shared-memory region this client owns instead of the socket (docs/shared-memory.md).
        shared_memory_slots: frames that may be in flight at once through the region.

    Example:
        >>> with GraspGrpcClient("localhost:50051") as client:  # doctest: +SKIP
        ...     for result in client.stream(frames):
        ...         print(result.request_id, len(result.grasps))
    """

    def _open_channel(
        self, options: list[tuple[str, Any]], tls: bool, root_certificates: bytes | None, api_key: str | None
    ) -> grpc.Channel:
        self._raw_channel = open_channel(self.target, options, tls=tls, root_certificates=root_certificates)
        return grpc.intercept_channel(self._raw_channel, ApiKeyInterceptor(api_key)) if api_key else self._raw_channel

    # ----------------------------------------------------------------- lifecycle
    def close(self) -> None:
        """Close the channel (and unregister and unlink the shared-memory region, if any)."""
        if self._shm_pool is not None:
            self._shm_pool.close()
        self._raw_channel.close()

    def _register_region(self, name: str, byte_size: int) -> None:
        with rpc_errors():
            self._stub.RegisterSharedMemory(pb.RegisterSharedMemoryRequest(name=name, byte_size=byte_size),
                                            timeout=self.timeout_s)  # fmt: skip

    def _unregister_region(self, name: str) -> None:
        with rpc_errors():
            self._stub.UnregisterSharedMemory(pb.UnregisterSharedMemoryRequest(name=name), timeout=self.timeout_s)

    # ----------------------------------------------------------------- health and info
    def health(self, service: str = "", timeout_s: float | None = None) -> str:
        """grpc.health.v1 status of ``service`` ("" = liveness): ``SERVING``, ``NOT_SERVING``, ``UNKNOWN``
        or ``UNREACHABLE``."""
        try:
            status = self._health(service, timeout=self._timeout(timeout_s))
        except grpc.RpcError:
            return UNREACHABLE
        return health_name(status)

    def is_live(self, timeout_s: float | None = None) -> bool:
        """Health of service "" is SERVING."""
        return self.health("", timeout_s) == "SERVING"

    def is_ready(self, timeout_s: float | None = None) -> bool:
        """Health of ``e3grasp.v1.GraspDetection`` is SERVING (warm, not draining)."""
        return self.health(READINESS_SERVICE, timeout_s) == "SERVING"

    def model_info(self, timeout_s: float | None = None) -> dict[str, Any]:
        """GetModelInfo as a dict (model id, variant, input size, limits, full info)."""
        with rpc_errors():
            reply = self._stub.GetModelInfo(pb.GetModelInfoRequest(), timeout=self._timeout(timeout_s))
        return model_info_dict(reply)

    # ----------------------------------------------------------------- detect
    def detect_request(self, request: Request, timeout_s: float | None = None) -> DetectResult:
        """Send a prepared request (a DetectRequest message or a ``build_payload`` result)."""
        return self._call(lambda: request, timeout_s)

    def _send(self, request: Request, remaining_s: float | None) -> DetectResult:
        with rpc_errors():
            return result_from_proto(self._detect_rpc(request, timeout=remaining_s))

    def stream(self, frames: Iterable[StreamFrame], timeout_s: float | None = None) -> Iterator[DetectResult]:
        """Stream frames and yield one result per processed frame (the camera-process path).

        Frames the server could not get to before a newer one arrived are skipped (latest frame wins);
        their ids appear in the next result's ``dropped_request_ids``. A frame that fails on the server
        yields a result with ``.error`` set and the stream goes on; one the client refuses (or an error
        of ``frames`` itself) ends the stream with that error. Frames without a ``request_id`` are
        numbered "0", "1", ...

        With ``options={"track": True}`` the server tracks grasps across this stream's frames: each grasp
        carries a stable ``track_ids`` entry (0 until its track is confirmed) and its ``ages``, poses are
        smoothed, and ``grasps[0]`` (the top-1) changes only when another grasp wins by a margin
        (docs/tracking.md). The state lives as long as the stream.

        Args:
            frames: ``Frame`` objects, mappings with the same keys, or prepared requests (``DetectRequest``
                messages or ``build_payload`` results).
            timeout_s: deadline of the whole stream (default: none).
        """
        feed = StreamFeed(frames)
        try:
            for msg in self._stream_rpc(feed.requests(), timeout=timeout_s):
                yield result_from_proto(msg)
        except grpc.RpcError as err:
            raise feed.error(err) from None
