"""Liveness and readiness: ``/livez`` never touches the model; ``/readyz`` = warm and not draining."""

from __future__ import annotations

from fastapi import APIRouter
from fastapi.responses import JSONResponse

from service.rest.deps import ServiceDep
from service.rest.schemas import HealthOut

router = APIRouter(tags=["health"])


@router.get("/livez", response_model=HealthOut)
async def livez() -> JSONResponse:
    """The process and its event loop answer."""
    return JSONResponse({"status": "alive"})


@router.get("/readyz", response_model=HealthOut, responses={503: {"model": HealthOut}})
async def readyz(service: ServiceDep) -> JSONResponse:
    """Weights loaded, warm-up done at every batch size, not draining: 200; otherwise 503."""
    if service.ready:
        return JSONResponse({"status": "ready", "model_id": service.model_id})
    status = "draining" if service.draining else "warming_up"
    return JSONResponse({"status": status, "model_id": service.model_id}, status_code=503, headers={"Retry-After": "1"})
