"""``POST /v1/grasps``: one RGB-D frame in (multipart, raw octet-stream or JSON+base64), grasps out."""

from __future__ import annotations

from fastapi import APIRouter, Request

from service.rest.body import parse_detect_request
from service.rest.deps import ServiceDep
from service.rest.schemas import (
    DETECT_BODY_DOC,
    ERROR_RESPONSES,
    DetectionJSONResponse,
    DetectResponse,
    outcome_json,
)

router = APIRouter(prefix="/v1", tags=["grasps"])


@router.post(
    "/grasps",
    response_model=DetectResponse,
    responses=ERROR_RESPONSES,
    openapi_extra=DETECT_BODY_DOC,
    summary="Detect grasps in one RGB-D frame",
)
async def detect_grasps(request: Request, service: ServiceDep) -> DetectionJSONResponse:
    """Detect 6-DoF grasps; poses in the camera frame (and the base frame when extrinsics are given).

    One request is one frame. Tracking grasps across frames (stable track ids, smoothed poses, a sticky top
    grasp) is a feature of the gRPC DetectStream (`options.track`, docs/tracking.md); REST refuses `track`.
    """
    raw = await parse_detect_request(request, service.settings.max_request_bytes)
    outcome = await service.detect(raw)
    return DetectionJSONResponse(outcome_json(outcome, service.model_id))
