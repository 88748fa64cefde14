"""Pure proto ↔ domain conversions (frames in; responses, ModelInfo, stream errors out) and the one gRPC
status mapping of service errors. ``Grasps`` ↔ ``Grasp`` messages is ``e3grasp_client.wire``'s."""

from __future__ import annotations

from typing import Any, cast

import grpc
from e3grasp_client.wire import Buffer, DetectPayload, grasps_to_proto, pb
from google.protobuf import json_format, struct_pb2

from service.config import ServiceSettings
from service.core import DetectOutcome
from service.errors import (
    DeadlineExceeded,
    InvalidInput,
    NotFound,
    NotReady,
    Overloaded,
    PayloadTooLarge,
    ServiceError,
)
from service.frames import RawFrame
from service.shared_memory import RegionStatus, SharedMemoryRef

ENCODINGS: dict[int, str] = {
    pb.ENCODING_UNSPECIFIED: "auto",
    pb.ENCODING_RAW: "raw",
    pb.ENCODING_PNG: "png",
    pb.ENCODING_JPEG: "jpeg",
}
DEPTH_DTYPES: dict[int, str] = {
    pb.DEPTH_DTYPE_UNSPECIFIED: "uint16",
    pb.DEPTH_DTYPE_UINT16: "uint16",
    pb.DEPTH_DTYPE_FLOAT32: "float32",
}
SCALAR_OPTIONS = (
    "max_grasps", "min_score", "nms_distance", "nms_angle_deg", "min_width", "max_width", "collision_check",
    "base_frame_id", "workspace", "workspace_box_frame", "rank",
)  # fmt: skip
RETRY_AFTER_KEY = "retry-after"
FIELD_KEY = "e3grasp-field"


def _encoding(value: int, field: str) -> str:
    if value not in ENCODINGS:
        raise InvalidInput(field, f"unknown encoding value {value}")
    return ENCODINGS[value]


def options_from_proto(msg: pb.DetectOptions) -> tuple[dict[str, Any], dict[str, tuple[Buffer, str]]]:
    """Option mapping (only the fields set) and mask payloads."""
    options: dict[str, Any] = {name: getattr(msg, name) for name in SCALAR_OPTIONS if msg.HasField(name)}
    if msg.roi:
        if len(msg.roi) != 4:
            raise InvalidInput("options.roi", f"needs 4 values (u_min, v_min, u_max, v_max), got {len(msg.roi)}")
        options["roi"] = tuple(msg.roi)
    if msg.workspace_box:
        if len(msg.workspace_box) != 6:
            raise InvalidInput(
                "options.workspace_box",
                f"needs 6 values (x_min, y_min, z_min, x_max, y_max, z_max), got {len(msg.workspace_box)}",
            )
        options["workspace_box"] = tuple(msg.workspace_box)
    if msg.extrinsics:
        if len(msg.extrinsics) != 16:
            raise InvalidInput("options.extrinsics", f"needs 16 values (4x4 row-major), got {len(msg.extrinsics)}")
        options["extrinsics"] = [list(msg.extrinsics[i : i + 4]) for i in range(0, 16, 4)]
    masks: dict[str, tuple[Buffer, str]] = {}
    for name in ("workspace_mask", "object_mask"):
        if msg.HasField(name):
            mask = getattr(msg, name)
            masks[name] = (mask.data, _encoding(mask.encoding, f"options.{name}.encoding"))
    return options, masks


def frame_from_proto(request: DetectPayload) -> RawFrame:
    """A ``RawFrame`` from a decoded DetectRequest (no pixel work: decoding happens in the service).

    ``request`` comes from ``e3grasp_client.wire.decode_request``: the pixels are views of the
    received buffer, every other field is in ``request.header``.
    """
    req = request.header
    if req.depth_dtype not in DEPTH_DTYPES:
        raise InvalidInput("depth_dtype", f"unknown value {req.depth_dtype}")
    intrinsics = None
    if req.HasField("intrinsics"):
        k = req.intrinsics
        intrinsics = {"fx": k.fx, "fy": k.fy, "cx": k.cx, "cy": k.cy}
    options, masks = options_from_proto(req.options) if req.HasField("options") else ({}, {})
    return RawFrame(
        rgb=request.rgb,
        depth=request.depth,
        intrinsics=intrinsics,
        rgb_encoding=_encoding(req.rgb_encoding, "rgb_encoding"),
        depth_encoding=_encoding(req.depth_encoding, "depth_encoding"),
        depth_dtype=DEPTH_DTYPES[req.depth_dtype],
        height=req.height or None,
        width=req.width or None,
        depth_scale=req.depth_scale if req.HasField("depth_scale") else None,
        options=options,
        masks=masks,
        request_id=req.request_id,
        frame_id=req.frame_id,
        stamp=req.stamp,
        rgb_shm=_shm_ref(req, "rgb_shm"),
        depth_shm=_shm_ref(req, "depth_shm"),
    )


def _shm_ref(req: pb.DetectRequest, name: str) -> SharedMemoryRef | None:
    if not req.HasField(name):
        return None
    ref = getattr(req, name)
    return SharedMemoryRef(ref.region, ref.offset, ref.byte_size)


def shared_memory_status_to_proto(enabled: bool, regions: list[RegionStatus]) -> pb.SharedMemoryStatus:
    """The SharedMemoryStatus reply of the three shared-memory RPCs."""
    return pb.SharedMemoryStatus(
        enabled=enabled,
        regions=[pb.SharedMemoryRegion(name=r.name, byte_size=r.byte_size, requests=r.requests) for r in regions],
    )


def to_struct(values: dict[str, Any]) -> struct_pb2.Struct:
    """A JSON-like dict as a protobuf Struct."""
    out = struct_pb2.Struct()
    json_format.ParseDict(values, out)
    return out


def outcome_to_proto(outcome: DetectOutcome, model_id: str) -> pb.DetectResponse:
    """The DetectResponse for a served detection."""
    result = outcome.result
    response = pb.DetectResponse(
        request_id=outcome.request_id,
        model_id=result.model_id or model_id,
        frame_id=result.grasps.frame_id,
        stamp=outcome.stamp,
        grasps=grasps_to_proto(result.grasps),
        timings_ms=outcome.timings_ms,
        warnings=list(result.warnings),
        applied_options=to_struct(outcome.applied_options()),
    )
    if result.grasps_base is not None:
        response.base_frame_id = result.grasps_base.frame_id
        response.grasps_base.extend(grasps_to_proto(result.grasps_base))
    return response


def model_info_to_proto(info: dict[str, Any], model_id: str, settings: ServiceSettings) -> pb.ModelInfo:
    """The ModelInfo reply: ``GraspService.info()`` in ``info`` plus the fields a client reads directly."""
    size = info.get("input_size") or (0, 0)
    return pb.ModelInfo(
        model_id=model_id,
        variant=str(info.get("variant", "")),
        input_width=int(size[0]),
        input_height=int(size[1]),
        max_batch_size=settings.max_batch_size,
        max_request_bytes=settings.max_request_bytes,
        info=to_struct(cast(dict[str, Any], _jsonable(info))),
    )


def _jsonable(value: object) -> object:
    """Tuples → lists, numbers → float, so Struct accepts the info dict."""
    if isinstance(value, dict):
        return {str(k): _jsonable(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_jsonable(v) for v in value]
    if isinstance(value, bool) or value is None or isinstance(value, str):
        return value
    if isinstance(value, (int, float)):
        return float(value)
    return str(value)


def status_for(exc: ServiceError) -> tuple[grpc.StatusCode, str, tuple[tuple[str, str], ...]]:
    """(status code, details, trailing metadata) of a service error: the one gRPC mapping."""
    if isinstance(exc, InvalidInput):
        return grpc.StatusCode.INVALID_ARGUMENT, exc.message, ((FIELD_KEY, exc.field),)
    if isinstance(exc, PayloadTooLarge):
        return grpc.StatusCode.RESOURCE_EXHAUSTED, exc.message, ((FIELD_KEY, exc.field),)
    if isinstance(exc, Overloaded):
        return grpc.StatusCode.RESOURCE_EXHAUSTED, exc.message, ((RETRY_AFTER_KEY, str(exc.retry_after_s)),)
    if isinstance(exc, DeadlineExceeded):
        return grpc.StatusCode.DEADLINE_EXCEEDED, exc.message, ()
    if isinstance(exc, NotFound):
        return grpc.StatusCode.NOT_FOUND, exc.message, ((FIELD_KEY, exc.field),)
    if isinstance(exc, NotReady):
        return grpc.StatusCode.UNAVAILABLE, exc.message, ((RETRY_AFTER_KEY, "1"),)
    return grpc.StatusCode.INTERNAL, exc.message, ()


def error_to_proto(exc: ServiceError) -> pb.Error:
    """A per-frame error message for DetectStream responses."""
    code, details, _ = status_for(exc)
    return pb.Error(code=code.name, field=getattr(exc, "field", "") or "", message=details)
