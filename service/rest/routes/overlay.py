"""``POST /v1/grasps/overlay``: the same inputs as ``POST /v1/grasps``, the grasps drawn on the RGB as a PNG.

Drawing uses ``e3grasp_client.overlay`` (one implementation for the server, the CLIs and robots) and
runs off the event loop: at 640×480 it is a few ms of numpy plus PNG encoding.
"""

from __future__ import annotations

import asyncio
import time
from dataclasses import dataclass
from typing import Any

from e3grasp_client.overlay import draw_grasps, encode_png
from fastapi import APIRouter, Query, Request
from fastapi.responses import Response

from model.types import CameraIntrinsics
from service.codecs import decode_rgb
from service.core import DetectOutcome, GraspService
from service.frames import RawFrame
from service.rest.body import parse_detect_request
from service.rest.deps import ServiceDep
from service.rest.routes.detect import _BODY_DOC, _ERRORS

router = APIRouter(prefix="/v1", tags=["grasps"])

DRAW_DOC = "draw at most this many grasps (best first); the detection's own max_grasps still applies"
HEATMAP_DOC = "blend the predicted grasp-location heatmap under the grasps"


@dataclass
class RenderedDetection:
    """A detection plus its overlay: what the overlay route and the demo page both serve."""

    outcome: DetectOutcome
    png: bytes
    render_ms: float


def _render(raw: RawFrame, outcome: DetectOutcome, draw: int, max_pixels: int) -> bytes:
    # The service decoded this RGB already but does not hand it back; decoding again costs a few ms.
    rgb = decode_rgb(raw.rgb, raw.rgb_encoding, raw.height, raw.width, max_pixels=max_pixels)
    result = outcome.result
    intrinsics = CameraIntrinsics.from_any(raw.intrinsics)
    return encode_png(draw_grasps(rgb, result.grasps, intrinsics, top_k=draw, heatmap=result.heatmap))


async def detect_and_render(request: Request, service: GraspService, *, draw: int, heatmap: bool) -> RenderedDetection:
    """Parse a detect request of any content type, run it, and render the overlay PNG.

    Raises:
        ServiceError: as ``POST /v1/grasps`` (mapped to 4xx/5xx by the app's handler).
    """
    raw = await parse_detect_request(request, service.settings.max_request_bytes)
    if heatmap:
        raw.options = {**dict(raw.options or {}), "return_heatmap": True}
    outcome = await service.detect(raw)
    started = time.perf_counter()
    png = await asyncio.to_thread(_render, raw, outcome, draw, service.settings.max_image_pixels)
    return RenderedDetection(outcome, png, (time.perf_counter() - started) * 1000.0)


_PNG_RESPONSES: dict[int | str, dict[str, Any]] = {
    200: {"content": {"image/png": {}}, "description": "the RGB image with the grasps drawn"},
    **_ERRORS,
}


@router.post(
    "/grasps/overlay",
    response_class=Response,
    responses=_PNG_RESPONSES,
    openapi_extra=_BODY_DOC,
    summary="Detect grasps and return them drawn on the RGB image (PNG)",
)
async def overlay_png(
    request: Request,
    service: ServiceDep,
    draw: int = Query(20, ge=0, le=1000, description=DRAW_DOC),
    heatmap: bool = Query(False, description=HEATMAP_DOC),
) -> Response:
    """Gripper outlines coloured by score (red → green), rank labels, optional heatmap; timings in headers."""
    rendered = await detect_and_render(request, service, draw=draw, heatmap=heatmap)
    outcome = rendered.outcome
    timings = {**outcome.timings_ms, "overlay": rendered.render_ms}
    headers = {
        "X-Request-Id": outcome.request_id,
        "X-Grasp-Count": str(len(outcome.result.grasps)),
        "X-Timings-Ms": ",".join(f"{k}={v:.2f}" for k, v in timings.items()),
    }
    return Response(rendered.png, media_type="image/png", headers=headers)
