"""Detect and draw: the overlay PNG that ``POST /v1/grasps/overlay`` and the demo page both serve.

Drawing uses ``e3grasp_client.overlay`` (one implementation for the server, the CLIs and robots) on the
RGB the service already decoded (it travels in the :class:`~service.core.DetectOutcome`), off the event
loop: at 640×480 it is a few ms of numpy plus PNG encoding.
"""

from __future__ import annotations

import asyncio
import time
from dataclasses import dataclass

from e3grasp_client.overlay import draw_grasps, encode_png
from fastapi import Request

from service.core import DetectOutcome, GraspService
from service.rest.body import parse_detect_request


@dataclass
class RenderedDetection:
    """A detection plus its overlay: what the overlay route and the demo page both serve."""

    outcome: DetectOutcome
    png: bytes
    render_ms: float


def _render(outcome: DetectOutcome, draw: int) -> bytes:
    # The outcome carries the RGB and intrinsics the service decoded and checked: nothing is decoded twice.
    result = outcome.result
    assert outcome.rgb is not None and outcome.intrinsics is not None  # set by GraspService.detect
    return encode_png(draw_grasps(outcome.rgb, result.grasps, outcome.intrinsics, top_k=draw, heatmap=result.heatmap))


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
    png = await asyncio.to_thread(_render, outcome, draw)
    return RenderedDetection(outcome, png, (time.perf_counter() - started) * 1000.0)
