"""Same-host shared memory: register, unregister and status of the regions detect requests point into."""

from __future__ import annotations

from typing import Any

from fastapi import APIRouter

from service.rest.deps import ServiceDep
from service.rest.schemas import ERROR_RESPONSES, SharedMemoryRegisterIn, SharedMemoryStatusOut
from service.shared_memory import RegionStatus

router = APIRouter(prefix="/v1/shared-memory", tags=["shared memory"])
RESPONSES: dict[int | str, dict[str, Any]] = {422: ERROR_RESPONSES[422]}


def _status(service: ServiceDep, regions: list[RegionStatus]) -> SharedMemoryStatusOut:
    return SharedMemoryStatusOut.model_validate(
        {"enabled": service.shared_memory.enabled, "regions": [r.as_dict() for r in regions]}
    )


@router.get("", response_model=SharedMemoryStatusOut, responses=RESPONSES, summary="All registered regions")
async def shared_memory_status(service: ServiceDep) -> SharedMemoryStatusOut:
    """The registered regions; ``enabled`` is false when the server was started without --shared-memory."""
    return _status(service, service.shared_memory.status() if service.shared_memory.enabled else [])


@router.get("/{name}", response_model=SharedMemoryStatusOut, responses=RESPONSES, summary="One region")
async def shared_memory_region(name: str, service: ServiceDep) -> SharedMemoryStatusOut:
    """One registered region (422 with ``error.field`` = ``name`` when it is not registered)."""
    return _status(service, service.shared_memory.status(name))


@router.post("/{name}/register", response_model=SharedMemoryStatusOut, responses=RESPONSES, summary="Register a region")
async def register_shared_memory(name: str, body: SharedMemoryRegisterIn, service: ServiceDep) -> SharedMemoryStatusOut:
    """Map ``byte_size`` bytes of the POSIX region ``name`` (``/dev/shm/<name>``, owned by the server's user).

    Detect requests (``POST /v1/grasps`` as JSON) then send ``rgb_shm`` / ``depth_shm`` references into it
    instead of pixels. Registering a name again re-maps it.
    """
    return _status(service, [service.shared_memory.register(name, body.byte_size)])


@router.post(
    "/{name}/unregister", response_model=SharedMemoryStatusOut, responses=RESPONSES, summary="Unregister a region"
)
async def unregister_shared_memory(name: str, service: ServiceDep) -> SharedMemoryStatusOut:
    """Forget the region; requests already reading from it finish first."""
    return _status(service, [service.shared_memory.unregister(name)])
