"""``POST /v1/grasps``: one RGB-D frame in (multipart, raw octet-stream or JSON+base64), grasps out."""

from __future__ import annotations

from typing import Any

from fastapi import APIRouter, Request
from fastapi.responses import JSONResponse

from service.core import DetectOutcome
from service.rest.body import parse_detect_request
from service.rest.deps import ServiceDep
from service.rest.schemas import DetectResponse, ErrorOut, FrameJSON, FrameMeta

router = APIRouter(prefix="/v1", tags=["grasps"])

_ERRORS: dict[int | str, dict[str, Any]] = {
    code: {"model": ErrorOut, "description": text}
    for code, text in {
        413: "request or image too large",
        415: "unsupported content type",
        422: "invalid input; error.field names the part at fault",
        503: "queue full (Retry-After says when to retry) or not ready",
        504: "deadline passed; the frame was not computed",
    }.items()
}

_BODY_DOC = {
    "requestBody": {
        "required": True,
        "description": __doc__,
        "content": {
            "multipart/form-data": {
                "schema": {
                    "type": "object",
                    "required": ["rgb", "depth", "meta"],
                    "properties": {
                        "rgb": {"type": "string", "format": "binary", "description": "PNG/JPEG or raw RGB8"},
                        "depth": {"type": "string", "format": "binary", "description": "16-bit PNG or raw"},
                        "meta": {"type": "string", "description": "JSON, see FrameMeta"},
                        "workspace_mask": {"type": "string", "format": "binary"},
                        "object_mask": {"type": "string", "format": "binary"},
                    },
                }
            },
            "application/octet-stream": {
                "schema": {"type": "string", "format": "binary"},
                "description": "X-Header-Length: N; N bytes of FrameMeta JSON, then rgb, depth, masks",
            },
            "application/json": {"schema": FrameJSON.model_json_schema(ref_template="#/components/schemas/{model}")},
        },
    }
}


def outcome_json(outcome: DetectOutcome, model_id: str) -> dict[str, Any]:
    """The JSON body of a DetectResponse (built directly: the fields are already wire-shaped)."""
    result = outcome.result
    base = result.grasps_base
    return {
        "request_id": outcome.request_id,
        "model_id": result.model_id or model_id,
        "frame_id": result.grasps.frame_id,
        "stamp": outcome.stamp,
        "grasps": result.grasps.to_dicts(),
        "base_frame_id": None if base is None else base.frame_id,
        "grasps_base": None if base is None else base.to_dicts(),
        "timings_ms": outcome.timings_ms,
        "warnings": list(result.warnings),
        "options": outcome.applied_options(),
    }


@router.post(
    "/grasps",
    response_model=DetectResponse,
    responses=_ERRORS,
    openapi_extra=_BODY_DOC,
    summary="Detect grasps in one RGB-D frame",
)
async def detect_grasps(request: Request, service: ServiceDep) -> JSONResponse:
    """Detect 6-DoF grasps; poses in the camera frame (and the base frame when extrinsics are given).

    One request is one frame. Tracking grasps across frames (stable track ids, smoothed poses, a sticky top
    grasp) is a feature of the gRPC DetectStream (`options.track`, docs/tracking.md); REST refuses `track`.
    """
    raw = await parse_detect_request(request, service.settings.max_request_bytes)
    outcome = await service.detect(raw)
    return JSONResponse(outcome_json(outcome, service.model_id))


__all__ = ["FrameMeta", "outcome_json", "router"]
