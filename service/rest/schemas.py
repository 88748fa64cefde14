"""REST request/response schemas and the OpenAPI text the routes share, so route files hold only routes.

Inputs: ``FrameMeta`` (and ``FrameJSON`` = meta + base64 payloads); outputs: ``DetectResponse`` with
``GraspOut`` items, ``ModelInfoOut``, ``HealthOut``, ``ErrorOut``, ``NotFoundOut``. Below them: the
documented error table (``ERROR_RESPONSES``), the detect request body (``DETECT_BODY_DOC``), the PNG and
sample-file responses, ``outcome_json``, the JSON body of a detection, and ``DetectionJSONResponse``,
which sends it.
"""

from __future__ import annotations

from typing import Any

import orjson
from e3grasp_client.rest_json import detection_json
from fastapi.responses import JSONResponse
from pydantic import BaseModel, ConfigDict, Field

from service.core import DetectOutcome

_FOCAL = {"type": "number", "exclusiveMinimum": 0}
_ROW = {"type": "array", "items": {"type": "number"}, "minItems": 3, "maxItems": 3}
_MATRIX = {"type": "array", "items": _ROW, "minItems": 3, "maxItems": 3, "description": "3x3 camera matrix K"}
# What e3grasp_client.camera.CameraIntrinsics.from_any reads (the server parses with it, not with pydantic).
INTRINSICS_SCHEMA: dict[str, Any] = {
    "anyOf": [
        {
            "type": "object",
            "required": ["fx", "fy", "cx", "cy"],
            "properties": {"fx": _FOCAL, "fy": _FOCAL, "cx": {"type": "number"}, "cy": {"type": "number"}},
        },
        {"type": "object", "required": ["K"], "properties": {"K": _MATRIX}},
        _MATRIX,
    ]
}


def _intrinsics_required(schema: dict[str, Any]) -> None:
    schema["required"] = sorted({*schema.get("required", []), "intrinsics"})


# Schema-valid deadlines start here: the JSON parser reads sub-microsecond numbers (down to 5e-324) as 0.
MIN_TIMEOUT_MS = 0.001


class FrameMeta(BaseModel):
    """Everything about a frame except its pixels (the ``meta`` part, the raw header, or the JSON body)."""

    model_config = ConfigDict(extra="forbid", json_schema_extra=_intrinsics_required)

    intrinsics: Any = Field(
        None,
        description="{fx, fy, cx, cy} in pixels, or a 3x3 matrix K. Required.",
        json_schema_extra=INTRINSICS_SCHEMA,
    )
    depth_scale: float | None = Field(None, description="metres per depth unit (default 0.001, RealSense D4xx)")
    height: int | None = Field(None, ge=1, description="image rows; required for raw payloads")
    width: int | None = Field(None, ge=1, description="image columns; required for raw payloads")
    depth_dtype: str = Field("uint16", description="raw depth dtype: uint16 or float32 (little-endian)")
    rgb_encoding: str = Field("auto", description="auto, raw, png or jpeg")
    depth_encoding: str = Field("auto", description="auto, raw or png (16-bit)")
    workspace_mask_encoding: str = Field("auto", description="auto, raw (uint8) or png")
    object_mask_encoding: str = Field("auto", description="auto, raw (uint8) or png")
    options: dict[str, Any] = Field(
        default_factory=dict,
        description="detection options (DetectOptions names: max_grasps, min_score, nms_distance, nms_angle_deg, "
        "min_width, max_width, collision_check, roi, extrinsics, base_frame_id, workspace ('none' | 'auto'), "
        "workspace_box [x_min, y_min, z_min, x_max, y_max, z_max] m, workspace_box_frame ('camera' | 'base'), "
        "rank ('model' | 'geometry'))",
    )
    request_id: str = Field("", description="echoed; assigned when empty")
    frame_id: str = Field("", description="camera frame name echoed in the result (default 'camera')")
    stamp: float = Field(0.0, description="capture time in seconds, echoed")
    timeout_ms: float | None = Field(
        None, ge=MIN_TIMEOUT_MS, description="deadline (ms); X-Request-Timeout-Ms header also works"
    )
    rgb_bytes: int | None = Field(
        None, ge=0, description="octet-stream: length of the rgb part; multipart: optional hint (meta sent first)"
    )
    depth_bytes: int | None = Field(None, ge=0, description="length of the depth part (as rgb_bytes)")
    workspace_mask_bytes: int = Field(0, ge=0, description="length of the workspace mask (as rgb_bytes)")
    object_mask_bytes: int = Field(0, ge=0, description="length of the object mask (as rgb_bytes)")


class SharedMemoryRefIn(BaseModel):
    """RAW pixels inside a registered same-host shared-memory region (``serve --shared-memory``)."""

    model_config = ConfigDict(extra="forbid")

    region: str = Field(..., description="the region's registered name")
    offset: int = Field(0, ge=0, description="bytes from the start of the region")
    byte_size: int = Field(..., ge=1, description="H*W*3 for rgb; H*W*2 (uint16) or H*W*4 (float32) for depth")


class FrameJSON(FrameMeta):
    """The JSON path: meta fields plus base64 payloads (simple, ~10x slower than raw; for small tests), or
    shared-memory references instead of the pixels (same host: the fastest path)."""

    rgb: str = Field("", description="base64 of raw RGB bytes, PNG or JPEG (or give rgb_shm)")
    depth: str = Field("", description="base64 of raw depth bytes or a 16-bit PNG (or give depth_shm)")
    workspace_mask: str | None = Field(None, description="base64 mask (PNG or raw uint8)")
    object_mask: str | None = Field(None, description="base64 mask (PNG or raw uint8)")
    rgb_shm: SharedMemoryRefIn | None = Field(None, description="the RGB in shared memory (height, width required)")
    depth_shm: SharedMemoryRefIn | None = Field(None, description="the depth in shared memory (as rgb_shm)")


class SharedMemoryRegionOut(BaseModel):
    name: str
    byte_size: int = Field(description="bytes mapped")
    requests: int = Field(description="detect requests that read from it")


class SharedMemoryStatusOut(BaseModel):
    """The registered same-host shared-memory regions (``enabled`` false: started without --shared-memory)."""

    enabled: bool
    regions: list[SharedMemoryRegionOut]


class GraspOut(BaseModel):
    """One grasp. Gripper frame: x = approach, y = closing, z = x × y; quaternion (x, y, z, w)."""

    score: float
    width: float = Field(description="jaw opening (m)")
    height: float = Field(description="finger height (m)")
    depth: float = Field(description="fingertip reach past the grasp point along approach (m)")
    position: list[float] = Field(description="grasp point (x, y, z) in frame_id (m)")
    quaternion: list[float] = Field(description="orientation (x, y, z, w)")
    rotation_matrix: list[list[float]] = Field(description="3x3 rotation, columns = approach, closing, height")
    object_id: int = -1
    frame_id: str


class DetectResponse(BaseModel):
    """Result of ``POST /v1/grasps``."""

    request_id: str
    model_id: str
    frame_id: str
    stamp: float
    grasps: list[GraspOut] = Field(description="in frame_id, by descending score")
    base_frame_id: str | None = None
    grasps_base: list[GraspOut] | None = Field(None, description="the same grasps in base_frame_id (extrinsics)")
    timings_ms: dict[str, float] = Field(description="decode, queue, inference, preprocess, network, ... (ms)")
    warnings: list[str]
    options: dict[str, Any] = Field(description="the options actually applied")


class ModelInfoOut(BaseModel):
    """``GET /v1/model``: the detector's info() plus server limits."""

    model_config = ConfigDict(extra="allow", protected_namespaces=())

    model_id: str


class HealthOut(BaseModel):
    status: str
    model_id: str | None = None


class ErrorBody(BaseModel):
    code: str = Field(description="invalid_argument, payload_too_large, overloaded, deadline_exceeded, ...")
    message: str
    field: str | None = Field(None, description="the request field at fault, when known")


class ErrorOut(BaseModel):
    error: ErrorBody


class NotFoundOut(BaseModel):
    """A 404: no such sample, part or asset."""

    detail: str


# ------------------------------------------------------------------ OpenAPI text shared by the routes
ERROR_RESPONSES: dict[int | str, dict[str, Any]] = {
    code: {"model": ErrorOut, "description": text}
    for code, text in {
        413: "request or image too large",
        415: "unsupported content type",
        422: "invalid input; error.field names the part at fault",
        503: "queue full (Retry-After says when to retry) or not ready",
        504: "deadline passed; the frame was not computed",
    }.items()
}

DETECT_BODY_DOC: dict[str, Any] = {
    "requestBody": {
        "required": True,
        "description": "One RGB-D frame: multipart, raw octet-stream or JSON + base64.",
        "content": {
            "multipart/form-data": {
                "schema": {
                    "type": "object",
                    "required": ["rgb", "depth", "meta"],
                    "properties": {
                        "rgb": {"type": "string", "format": "binary", "description": "PNG/JPEG or raw RGB8"},
                        "depth": {"type": "string", "format": "binary", "description": "16-bit PNG or raw"},
                        "meta": {**FrameMeta.model_json_schema(), "description": "FrameMeta as JSON"},
                        "workspace_mask": {"type": "string", "format": "binary"},
                        "object_mask": {"type": "string", "format": "binary"},
                    },
                },
                "encoding": {"meta": {"contentType": "application/json"}},
            },
            "application/octet-stream": {
                "schema": {"type": "string", "format": "binary"},
                "description": "X-Header-Length: N; N bytes of FrameMeta JSON, then rgb, depth, masks",
            },
            "application/json": {"schema": FrameJSON.model_json_schema(ref_template="#/components/schemas/{model}")},
        },
    }
}

DRAW_DOC = "draw at most this many grasps (best first); the detection's own max_grasps still applies"
HEATMAP_DOC = "blend the predicted grasp-location heatmap under the grasps"

PNG_RESPONSES: dict[int | str, dict[str, Any]] = {
    200: {"content": {"image/png": {}}, "description": "the RGB image with the grasps drawn"},
    **ERROR_RESPONSES,
}

SAMPLE_FILE_RESPONSES: dict[int | str, dict[str, Any]] = {
    200: {"content": {"image/png": {}, "image/jpeg": {}}, "description": "the image file as stored"},
    404: {"model": NotFoundOut, "description": "no such sample, or a part other than rgb / depth"},
}


def outcome_json(outcome: DetectOutcome, model_id: str) -> dict[str, Any]:
    """The JSON body of a DetectResponse (``e3grasp_client.rest_json.detection_json``, as the CLIs write)."""
    result = outcome.result
    return detection_json(
        result.grasps,
        model_id=result.model_id or model_id,
        timings_ms=outcome.timings_ms,
        warnings=result.warnings,
        options=outcome.applied_options(),
        grasps_base=result.grasps_base,
        request_id=outcome.request_id,
        stamp=outcome.stamp,
    )


class DetectionJSONResponse(JSONResponse):
    """A JSON response serialised by orjson: a 50-grasp answer in ~0.04 ms instead of the stdlib's ~0.4 ms.

    The floats are the same shortest round-trip decimals; a non-finite float (none is expected) becomes
    ``null`` instead of failing the request.
    """

    def render(self, content: Any) -> bytes:
        return orjson.dumps(content)
