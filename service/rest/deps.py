"""FastAPI dependencies: the shared :class:`GraspService` lives on ``app.state.service``."""

from __future__ import annotations

from typing import Annotated

from fastapi import Depends, Request

from service.core import GraspService


def get_service(request: Request) -> GraspService:
    """The process's one service (detector + batcher), set by ``create_app``."""
    return request.app.state.service


ServiceDep = Annotated[GraspService, Depends(get_service)]
