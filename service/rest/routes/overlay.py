"""``POST /v1/grasps/overlay``: the same inputs as ``POST /v1/grasps``, the grasps drawn on the RGB as a PNG.

Drawing uses ``e3grasp_client.overlay`` (one implementation for the server, the CLIs and robots) and
runs off the event loop: at 640×480 it is a few ms of numpy plus PNG encoding.
"""

from __future__ import annotations

from fastapi import APIRouter, Query, Request
from fastapi.responses import Response

from service.rest.deps import ServiceDep
from service.rest.render import detect_and_render
from service.rest.schemas import DETECT_BODY_DOC, DRAW_DOC, HEATMAP_DOC, PNG_RESPONSES

router = APIRouter(prefix="/v1", tags=["grasps"])


@router.post(
    "/grasps/overlay",
    response_class=Response,
    responses=PNG_RESPONSES,
    openapi_extra=DETECT_BODY_DOC,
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
