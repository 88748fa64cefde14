"""The REST app factory: ``create_app(service)`` wires routers, error mapping and request metrics.

Routers live one per file under ``service/rest/routes/``; a new page is one file plus one
``include_router`` line below. Every ``ServiceError`` is mapped to a status code in one handler.
"""

from __future__ import annotations

import logging
import time
from typing import Any

from fastapi import FastAPI, Request
from fastapi.exceptions import RequestValidationError
from fastapi.responses import JSONResponse
from starlette.types import ASGIApp, Message, Receive, Scope, Send

from e3grasp import __version__
from service.core import GraspService
from service.errors import (
    DeadlineExceeded,
    InvalidInput,
    NotFound,
    NotReady,
    Overloaded,
    PayloadTooLarge,
    ServiceError,
)
from service.rest.disconnect import CancelOnDisconnectMiddleware
from service.rest.routes import demo, detect, health, info, metrics, overlay, shared_memory
from service.security import install_api_key

log = logging.getLogger("e3grasp.rest")

_STATUS: list[tuple[type[ServiceError], int, str]] = [
    (InvalidInput, 422, "invalid_argument"),
    (PayloadTooLarge, 413, "payload_too_large"),
    (Overloaded, 503, "overloaded"),
    (DeadlineExceeded, 504, "deadline_exceeded"),
    (NotReady, 503, "not_ready"),
    (NotFound, 404, "not_found"),
]


def error_response(exc: ServiceError) -> JSONResponse:
    """Map a service error to its status code, JSON body and headers."""
    status, code = 500, "internal"
    for kind, kind_status, kind_code in _STATUS:
        if isinstance(exc, kind):
            status, code = kind_status, kind_code
            break
    field = getattr(exc, "field", None)
    if field is None and isinstance(exc, InvalidInput):
        field = exc.field
    headers = {}
    if isinstance(exc, Overloaded):
        headers["Retry-After"] = str(exc.retry_after_s)
    elif isinstance(exc, NotReady):
        headers["Retry-After"] = "1"
    return JSONResponse({"error": {"code": code, "message": exc.message, "field": field}}, status, headers)


class RequestMetricsMiddleware:
    """Pure-ASGI middleware counting requests by route and status code (cheaper than BaseHTTPMiddleware)."""

    def __init__(self, app: ASGIApp, service: GraspService) -> None:
        self.app = app
        self.service = service

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] != "http":
            await self.app(scope, receive, send)
            return
        started = time.perf_counter()
        status = {"code": 500}

        async def send_wrapper(message: Message) -> None:
            if message["type"] == "http.response.start":
                status["code"] = message["status"]
            await send(message)

        try:
            await self.app(scope, receive, send_wrapper)
        finally:
            # The router leaves the matched APIRoute in the (shared) scope: label by its path template,
            # so unknown paths cannot grow the label set.
            matched = scope.get("route")
            route = getattr(matched, "path", None) or "other"
            self.service.metrics.observe_request("rest", route, str(status["code"]), time.perf_counter() - started)


def create_app(service: GraspService) -> FastAPI:
    """Build the REST app around the process's one service.

    Args:
        service: shared detector + batcher; the caller starts and stops it (REST and gRPC share it).
    """
    app = FastAPI(
        title="e3grasp",
        version=__version__,
        description="6-DoF grasp detection (E3GNet) for RGB-D frames. Camera frame OpenCV, metres; "
        "gripper x = approach, y = closing; quaternions (x, y, z, w).",
    )
    app.state.service = service
    app.include_router(health.router)
    app.include_router(info.router)
    app.include_router(metrics.router)
    app.include_router(detect.router)
    app.include_router(overlay.router)
    app.include_router(demo.router)
    app.include_router(shared_memory.router)

    @app.exception_handler(ServiceError)
    async def _service_error(_: Request, exc: ServiceError) -> JSONResponse:
        return error_response(exc)

    @app.exception_handler(RequestValidationError)
    async def _validation_error(_: Request, exc: RequestValidationError) -> JSONResponse:
        first: dict[str, Any] = exc.errors()[0] if exc.errors() else {}
        field = ".".join(str(x) for x in first.get("loc", ()) if x != "body") or "body"
        return error_response(InvalidInput(field, str(first.get("msg", "invalid"))))

    @app.exception_handler(Exception)
    async def _unexpected(_: Request, exc: Exception) -> JSONResponse:
        log.exception("unhandled error")
        return JSONResponse({"error": {"code": "internal", "message": type(exc).__name__, "field": None}}, 500)

    app.add_middleware(CancelOnDisconnectMiddleware)  # inside the metrics one: cancelled requests count as 499
    app.add_middleware(RequestMetricsMiddleware, service=service)
    key = service.settings.api_key
    install_api_key(app, key.get_secret_value() if key is not None else None)  # outermost: refuse before all
    return app
