"""Same-host shared memory: register, unregister and status of the regions detect requests point into."""

from __future__ import annotations

from typing import Annotated, Any

from fastapi import APIRouter, Path, Query

from service.rest.deps import ServiceDep
from service.rest.schemas import ERROR_RESPONSES, ErrorOut, SharedMemoryStatusOut
from service.shared_memory import DEFAULT_MAX_REGION_BYTES, NAME_REGEX, RegionStatus

router = APIRouter(prefix="/v1/shared-memory", tags=["shared memory"])
RESPONSES: dict[int | str, dict[str, Any]] = {
    404: {"model": ErrorOut, "description": "no such region (on this host, or registered)"},
    422: ERROR_RESPONSES[422],
}
RegionName = Annotated[
    str, Path(pattern=NAME_REGEX, description="POSIX shared-memory name (as multiprocessing.shared_memory's)")
]


def _status(service: ServiceDep, regions: list[RegionStatus]) -> SharedMemoryStatusOut:
    return SharedMemoryStatusOut.model_validate(
        {"enabled": service.shared_memory.enabled, "regions": [r.as_dict() for r in regions]}
    )


@router.get("", response_model=SharedMemoryStatusOut, responses=RESPONSES, summary="All registered regions")
async def shared_memory_status(service: ServiceDep) -> SharedMemoryStatusOut:
    """The registered regions; ``enabled`` is false when the server was started without --shared-memory."""
    return _status(service, service.shared_memory.status() if service.shared_memory.enabled else [])


@router.get("/{name}", response_model=SharedMemoryStatusOut, responses=RESPONSES, summary="One region")
async def shared_memory_region(name: RegionName, service: ServiceDep) -> SharedMemoryStatusOut:
    """One registered region (404 when it is not registered)."""
    return _status(service, service.shared_memory.status(name))


@router.post("/{name}/register", response_model=SharedMemoryStatusOut, responses=RESPONSES, summary="Register a region")
async def register_shared_memory(
    name: RegionName,
    service: ServiceDep,
    byte_size: Annotated[
        int, Query(ge=1, le=DEFAULT_MAX_REGION_BYTES, description="bytes to map from the region's start (<= its size)")
    ],
) -> SharedMemoryStatusOut:
    """Map ``byte_size`` bytes of the POSIX region ``name`` (``/dev/shm/<name>``, owned by the server's user).

    Detect requests (``POST /v1/grasps`` as JSON) then send ``rgb_shm`` / ``depth_shm`` references into it
    instead of pixels. Registering a name again re-maps it.
    """
    return _status(service, [service.shared_memory.register(name, byte_size)])


@router.post(
    "/{name}/unregister", response_model=SharedMemoryStatusOut, responses=RESPONSES, summary="Unregister a region"
)
async def unregister_shared_memory(name: RegionName, service: ServiceDep) -> SharedMemoryStatusOut:
    """Forget the region; requests already reading from it finish first."""
    return _status(service, [service.shared_memory.unregister(name)])
