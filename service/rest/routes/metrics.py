"""Prometheus text exposition (never waits on the model)."""

from __future__ import annotations

from fastapi import APIRouter, Response

from service.metrics import CONTENT_TYPE_LATEST
from service.rest.deps import ServiceDep

router = APIRouter(tags=["health"])


@router.get("/metrics", response_class=Response)
async def metrics(service: ServiceDep) -> Response:
    """Request counts by transport/route/code, latency, queue and batch-size histograms, queue depth."""
    return Response(service.metrics.render(), media_type=CONTENT_TYPE_LATEST)
