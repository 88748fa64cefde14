"""The demo page: ``GET /`` serves a plain HTML + JS page (no build step, no CDN) to try the detector.

The page picks a bundled sample frame or uploads RGB + depth + intrinsics, sets top-k / min score /
width range, and shows the overlay, a sortable grasp table and the timing breakdown. Its API:

* ``GET /v1/demo/samples``: frames found in the sample directories, with their intrinsics;
* ``GET /v1/demo/samples/{name}/{rgb|depth}``: a sample's image files (the page uploads them back);
* ``POST /v1/demo/detect``: the inputs of ``POST /v1/grasps``; the JSON response plus ``overlay_png``.

Sample directories: the repo's ``samples/`` (and ``e3grasp/samples/`` in a wheel), ``settings.samples_dir``
when the service settings have one, and the ``E3GRASP_SAMPLES_DIR`` environment variable (``os.pathsep``
separated). A sample is a sub-directory with ``rgb.png`` or ``color.png`` (or ``.jpg``), a 16-bit
``depth.png`` and an ``intrinsics.json`` with fx, fy, cx, cy (or K) and depth_scale.
"""

from __future__ import annotations

import base64
import json
import os
import re
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from fastapi import APIRouter, HTTPException, Query, Request
from fastapi.responses import FileResponse, HTMLResponse, JSONResponse

from service.core import GraspService
from service.rest.deps import ServiceDep
from service.rest.routes.detect import _BODY_DOC, _ERRORS, outcome_json
from service.rest.routes.overlay import DRAW_DOC, HEATMAP_DOC, detect_and_render

STATIC_DIR = Path(__file__).resolve().parents[1] / "static"
REPO_ROOT = Path(__file__).resolve().parents[3]
DEFAULT_SAMPLE_DIRS = (REPO_ROOT / "samples", REPO_ROOT / "e3grasp" / "samples")
SAMPLES_ENV = "E3GRASP_SAMPLES_DIR"
RGB_NAMES = ("rgb.png", "color.png", "rgb.jpg", "color.jpg")
MAX_INTRINSICS_BYTES = 64 * 1024
SAMPLE_NAME = re.compile(r"^[A-Za-z0-9][A-Za-z0-9_.-]{0,127}$")
# The page's assets, fixed at import: nothing outside this set is ever served from disk.
ASSETS = {p.name: p for p in STATIC_DIR.glob("*") if p.suffix in (".js", ".css")}
MEDIA_TYPES = {".js": "text/javascript", ".css": "text/css", ".png": "image/png", ".jpg": "image/jpeg"}

router = APIRouter(tags=["demo"])


@dataclass(frozen=True)
class Sample:
    """One sample frame on disk."""

    name: str
    rgb: Path
    depth: Path
    intrinsics: dict[str, Any]


def sample_dirs(service: GraspService) -> list[Path]:
    """Directories searched for samples, in priority order (earlier wins on a name clash)."""
    dirs = [Path(p) for p in os.environ.get(SAMPLES_ENV, "").split(os.pathsep) if p]
    configured = getattr(service.settings, "samples_dir", None)
    if configured:
        dirs.insert(0, Path(configured))
    return [*dirs, *DEFAULT_SAMPLE_DIRS]


def _read_intrinsics(path: Path) -> dict[str, Any] | None:
    try:
        if path.stat().st_size > MAX_INTRINSICS_BYTES:
            return None
        data = json.loads(path.read_text())
    except (OSError, ValueError):
        return None
    if not isinstance(data, dict):
        return None
    if "fx" not in data and isinstance(data.get("K"), list) and len(data["K"]) == 3:
        k = data["K"]
        data = {**data, "fx": k[0][0], "fy": k[1][1], "cx": k[0][2], "cy": k[1][2]}
    if not all(isinstance(data.get(k), (int, float)) for k in ("fx", "fy", "cx", "cy")):
        return None
    return data


def find_samples(dirs: list[Path]) -> dict[str, Sample]:
    """Every valid sample under ``dirs`` (one level deep), by name; broken ones are skipped."""
    found: dict[str, Sample] = {}
    for root in dirs:
        if not root.is_dir():
            continue
        for folder in sorted(root.iterdir()):
            if not folder.is_dir() or folder.name in found or not SAMPLE_NAME.match(folder.name):
                continue
            rgb = next((folder / n for n in RGB_NAMES if (folder / n).is_file()), None)
            depth = folder / "depth.png"
            intrinsics = _read_intrinsics(folder / "intrinsics.json")
            if rgb is not None and depth.is_file() and intrinsics is not None:
                found[folder.name] = Sample(folder.name, rgb, depth, intrinsics)
    return found


def _sample_json(sample: Sample) -> dict[str, Any]:
    k = sample.intrinsics
    return {
        "name": sample.name,
        "width": k.get("width"),
        "height": k.get("height"),
        "intrinsics": {key: float(k[key]) for key in ("fx", "fy", "cx", "cy")},
        "depth_scale": float(k.get("depth_scale", 0.001)),
        "rgb_url": f"/v1/demo/samples/{sample.name}/rgb",
        "depth_url": f"/v1/demo/samples/{sample.name}/depth",
    }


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
    return {"samples": [_sample_json(s) for s in samples.values()]}


@router.get("/v1/demo/samples/{name}/{part}", summary="A sample frame's RGB or depth image")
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
    responses=_ERRORS,
    openapi_extra=_BODY_DOC,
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
