"""REST request/response schemas. Inputs: ``FrameMeta`` (and ``FrameJSON`` = meta + base64 payloads);
outputs: ``DetectResponse`` with ``GraspOut`` items, ``ModelInfoOut``, ``HealthOut``, ``ErrorOut``."""

from __future__ import annotations

from typing import Any

from pydantic import BaseModel, ConfigDict, Field


class FrameMeta(BaseModel):
    """Everything about a frame except its pixels (the ``meta`` part, the raw header, or the JSON body)."""

    model_config = ConfigDict(extra="forbid")

    intrinsics: Any = Field(None, description="{fx, fy, cx, cy} in pixels, or a 3x3 matrix K. Required.")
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
    timeout_ms: float | None = Field(None, gt=0, description="deadline; X-Request-Timeout-Ms header also works")
    rgb_bytes: int | None = Field(
        None, ge=0, description="octet-stream: length of the rgb part; multipart: optional hint (meta sent first)"
    )
    depth_bytes: int | None = Field(None, ge=0, description="length of the depth part (as rgb_bytes)")
    workspace_mask_bytes: int = Field(0, ge=0, description="length of the workspace mask (as rgb_bytes)")
    object_mask_bytes: int = Field(0, ge=0, description="length of the object mask (as rgb_bytes)")


class FrameJSON(FrameMeta):
    """The JSON path: meta fields plus base64 payloads (simple, ~10x slower than raw; for small tests)."""

    rgb: str = Field(..., description="base64 of raw RGB bytes, PNG or JPEG")
    depth: str = Field(..., description="base64 of raw depth bytes or a 16-bit PNG")
    workspace_mask: str | None = Field(None, description="base64 mask (PNG or raw uint8)")
    object_mask: str | None = Field(None, description="base64 mask (PNG or raw uint8)")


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
