"""Model identity and server limits."""

from __future__ import annotations

from typing import Any

from fastapi import APIRouter

from service.rest.deps import ServiceDep
from service.rest.schemas import ModelInfoOut

router = APIRouter(prefix="/v1", tags=["model"])


@router.get("/model", response_model=ModelInfoOut)
async def model_info(service: ServiceDep) -> dict[str, Any]:
    """Model id, variant, input size, config and card, plus the server's batching and size limits."""
    return service.info()
