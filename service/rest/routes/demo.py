"""The demo page: ``GET /`` serves a plain HTML + JS page (no build step, no CDN) to try the detector.

The page picks a bundled sample frame or uploads RGB + depth + intrinsics, sets top-k / min score /
width range, and shows the overlay, a sortable grasp table and the timing breakdown. Its API:

* ``GET /v1/demo/samples``: frames found in the sample directories (``service/rest/samples.py``);
* ``GET /v1/demo/samples/{name}/{rgb|depth}``: a sample's image files (the page uploads them back);
* ``POST /v1/demo/detect``: the inputs of ``POST /v1/grasps``; the JSON response plus ``overlay_png``.
"""

from __future__ import annotations

import base64
from pathlib import Path
from typing import Any

from fastapi import APIRouter, HTTPException, Query, Request
from fastapi.responses import FileResponse, HTMLResponse, JSONResponse

from service.rest.deps import ServiceDep
from service.rest.render import detect_and_render
from service.rest.samples import find_samples, sample_dirs, sample_json
from service.rest.schemas import (
    DETECT_BODY_DOC,
    DRAW_DOC,
    ERROR_RESPONSES,
    HEATMAP_DOC,
    SAMPLE_FILE_RESPONSES,
    outcome_json,
)

STATIC_DIR = Path(__file__).resolve().parents[1] / "static"
# The page's assets, fixed at import: nothing outside this set is ever served from disk.
ASSETS = {p.name: p for p in STATIC_DIR.glob("*") if p.suffix in (".js", ".css")}
MEDIA_TYPES = {".js": "text/javascript", ".css": "text/css", ".png": "image/png", ".jpg": "image/jpeg"}

router = APIRouter(tags=["demo"])


@router.get("/", include_in_schema=False)
async def demo_page() -> HTMLResponse:
    """The demo page."""
    return HTMLResponse((STATIC_DIR / "index.html").read_text(encoding="utf-8"))


@router.get("/demo/{asset}", include_in_schema=False)
async def demo_asset(asset: str) -> FileResponse:
    """The page's script and style sheet (a fixed set of files)."""
    path = ASSETS.get(asset)
    if path is None:
        raise HTTPException(404, f"no demo asset {asset!r}")
    return FileResponse(path, media_type=MEDIA_TYPES[path.suffix], headers={"Cache-Control": "no-cache"})


@router.get("/v1/demo/samples", summary="Sample frames the demo page offers")
async def list_samples(service: ServiceDep) -> dict[str, Any]:
    """Sample frames found in the sample directories, with their intrinsics and depth scale."""
    samples = find_samples(sample_dirs(service))
    return {"samples": [sample_json(s) for s in samples.values()]}


@router.get(
    "/v1/demo/samples/{name}/{part}",
    response_class=FileResponse,
    responses=SAMPLE_FILE_RESPONSES,
    summary="A sample frame's RGB or depth image",
)
async def sample_file(name: str, part: str, service: ServiceDep) -> FileResponse:
    """The sample's RGB (PNG/JPEG) or 16-bit depth PNG, exactly as stored."""
    if part not in ("rgb", "depth"):
        raise HTTPException(404, f"unknown part {part!r}; use rgb or depth")
    sample = find_samples(sample_dirs(service)).get(name)
    if sample is None:
        raise HTTPException(404, f"no sample named {name!r}")
    path = sample.rgb if part == "rgb" else sample.depth
    return FileResponse(path, media_type=MEDIA_TYPES.get(path.suffix, "application/octet-stream"))


@router.post(
    "/v1/demo/detect",
    responses=ERROR_RESPONSES,
    openapi_extra=DETECT_BODY_DOC,
    summary="Detect grasps and return the JSON result plus the overlay PNG (base64)",
)
async def demo_detect(
    request: Request,
    service: ServiceDep,
    draw: int = Query(20, ge=0, le=1000, description=DRAW_DOC),
    heatmap: bool = Query(False, description=HEATMAP_DOC),
) -> JSONResponse:
    """What ``POST /v1/grasps`` returns, plus ``overlay_png`` and the overlay's time in ``timings_ms``."""
    rendered = await detect_and_render(request, service, draw=draw, heatmap=heatmap)
    body = outcome_json(rendered.outcome, service.model_id)
    body["timings_ms"] = {**body["timings_ms"], "overlay": rendered.render_ms}
    body["overlay_png"] = base64.b64encode(rendered.png).decode("ascii")
    return JSONResponse(body)
