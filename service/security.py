"""Optional API key (REST header / gRPC metadata) and TLS for both servers.

Both are off by default (a robot cell's loopback or a mesh with mTLS needs neither) and switched on by
settings: ``api_key`` (``E3GRASP_API_KEY``) and ``tls_cert_file`` + ``tls_key_file`` (PEM), with
``tls_client_ca_file`` for mutual TLS on gRPC. Keys are compared in constant time. Health, metrics and
the OpenAPI docs stay open, as probes and scrapers carry no key (BentoML and LitServe do the same);
everything else answers REST 401 / gRPC UNAUTHENTICATED without touching the model.

Clients send the key as ``X-API-Key: <key>`` or ``Authorization: Bearer <key>`` (REST) and as
``x-api-key`` or ``authorization: Bearer <key>`` metadata (gRPC).
"""

from __future__ import annotations

import hmac
import json
from collections.abc import Awaitable, Callable, Iterable
from pathlib import Path
from typing import Any

import grpc
from starlette.types import ASGIApp, Receive, Scope, Send

API_KEY_HEADER = "x-api-key"
# Paths and RPCs that never need the key: probes, scrapers and the API description.
OPEN_REST_PATHS = frozenset({"/livez", "/readyz", "/healthz", "/metrics", "/docs", "/openapi.json", "/redoc"})
OPEN_GRPC_PREFIXES = ("/grpc.health.v1.Health/",)
UNAUTHORIZED_MESSAGE = "missing or wrong API key (send X-API-Key or Authorization: Bearer)"


class TlsConfigError(ValueError):
    """A TLS file is missing or unreadable; the message names the setting."""


def key_matches(presented: str | None, expected: str) -> bool:
    """Constant-time comparison (no early exit that leaks how much of the key was right)."""
    if not presented:
        return False
    return hmac.compare_digest(presented.encode(), expected.encode())


def _bearer(value: str | None) -> str | None:
    if value and value[:7].lower() == "bearer ":
        return value[7:].strip()
    return None


def presented_key(headers: Iterable[tuple[str, str]]) -> str | None:
    """The key a request carries in ``x-api-key`` or ``authorization: Bearer`` (names case-insensitive)."""
    auth = None
    for name, value in headers:
        lower = name.lower()
        if lower == API_KEY_HEADER:
            return value
        if lower == "authorization":
            auth = _bearer(value)
    return auth


class ApiKeyMiddleware:
    """Pure-ASGI middleware: 401 for HTTP requests without the key, except :data:`OPEN_REST_PATHS`.

    Runs before routing and body parsing, so an unauthenticated upload is refused before it is read.
    """

    def __init__(self, app: ASGIApp, api_key: str, open_paths: frozenset[str] = OPEN_REST_PATHS) -> None:
        if not api_key:
            raise ValueError("api_key must be non-empty")
        self.app = app
        self.api_key = api_key
        self.open_paths = open_paths

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] != "http" or scope.get("path", "") in self.open_paths:
            await self.app(scope, receive, send)
            return
        headers = [(k.decode("latin-1"), v.decode("latin-1")) for k, v in scope.get("headers", [])]
        if key_matches(presented_key(headers), self.api_key):
            await self.app(scope, receive, send)
            return
        body = json.dumps(
            {"error": {"code": "unauthenticated", "message": UNAUTHORIZED_MESSAGE, "field": API_KEY_HEADER}}
        )
        await send(
            {
                "type": "http.response.start",
                "status": 401,
                "headers": [
                    (b"content-type", b"application/json"),
                    (b"www-authenticate", b'Bearer realm="e3grasp"'),
                    (b"content-length", str(len(body)).encode()),
                ],
            }
        )
        await send({"type": "http.response.body", "body": body.encode()})


def install_api_key(app: Any, api_key: str | None) -> None:
    """Add :class:`ApiKeyMiddleware` to a Starlette/FastAPI app when a key is configured (no-op otherwise).

    Added last, so it is the outermost middleware and refuses requests before metrics or routing.
    """
    if api_key:
        app.add_middleware(ApiKeyMiddleware, api_key=api_key)


def _unauthenticated_handler(method: grpc.RpcMethodHandler) -> grpc.RpcMethodHandler:
    """A handler of the same arity as ``method`` that aborts with UNAUTHENTICATED."""

    async def abort_unary(_request: Any, context: grpc.aio.ServicerContext) -> None:
        await context.abort(grpc.StatusCode.UNAUTHENTICATED, UNAUTHORIZED_MESSAGE)

    async def abort_stream(_request: Any, context: grpc.aio.ServicerContext) -> Any:
        await context.abort(grpc.StatusCode.UNAUTHENTICATED, UNAUTHORIZED_MESSAGE)
        yield  # pragma: no cover - makes this an async generator; abort raises first

    de, ser = method.request_deserializer, method.response_serializer
    if method.unary_unary:
        return grpc.unary_unary_rpc_method_handler(abort_unary, de, ser)
    if method.unary_stream:
        return grpc.unary_stream_rpc_method_handler(abort_stream, de, ser)
    if method.stream_unary:
        return grpc.stream_unary_rpc_method_handler(abort_unary, de, ser)
    return grpc.stream_stream_rpc_method_handler(abort_stream, de, ser)


class ApiKeyInterceptor(grpc.aio.ServerInterceptor):
    """gRPC server interceptor: UNAUTHENTICATED for calls without the key, except the health service."""

    def __init__(self, api_key: str, open_prefixes: tuple[str, ...] = OPEN_GRPC_PREFIXES) -> None:
        if not api_key:
            raise ValueError("api_key must be non-empty")
        self.api_key = api_key
        self.open_prefixes = open_prefixes

    async def intercept_service(
        self,
        continuation: Callable[[grpc.HandlerCallDetails], Awaitable[grpc.RpcMethodHandler]],
        handler_call_details: grpc.HandlerCallDetails,
    ) -> grpc.RpcMethodHandler:
        method = handler_call_details.method or ""
        if method.startswith(self.open_prefixes):
            return await continuation(handler_call_details)
        metadata = [
            (k, v if isinstance(v, str) else v.decode("latin-1"))
            for k, v in handler_call_details.invocation_metadata or ()
        ]
        if key_matches(presented_key(metadata), self.api_key):
            return await continuation(handler_call_details)
        handler = await continuation(handler_call_details)
        if handler is None:  # unknown method: let gRPC answer UNIMPLEMENTED
            return handler
        return _unauthenticated_handler(handler)


def grpc_interceptors(api_key: str | None) -> list[grpc.aio.ServerInterceptor]:
    """The interceptors the gRPC server needs for these settings (empty without a key)."""
    return [ApiKeyInterceptor(api_key)] if api_key else []


def _read(path: str | None, setting: str) -> bytes | None:
    if path is None:
        return None
    p = Path(path)
    if not p.is_file():
        raise TlsConfigError(f"{setting}: {path!r} does not exist or is not a file")
    try:
        return p.read_bytes()
    except OSError as err:
        raise TlsConfigError(f"{setting}: cannot read {path!r}: {err}") from err


def grpc_server_credentials(cert_file: str, key_file: str, client_ca_file: str | None = None) -> grpc.ServerCredentials:
    """TLS credentials for ``server.add_secure_port``; with ``client_ca_file`` clients must present a cert (mTLS).

    Raises:
        TlsConfigError: a file is missing or unreadable (names the setting).
    """
    cert = _read(cert_file, "tls_cert_file")
    key = _read(key_file, "tls_key_file")
    ca = _read(client_ca_file, "tls_client_ca_file")
    return grpc.ssl_server_credentials([(key, cert)], root_certificates=ca, require_client_auth=ca is not None)


def uvicorn_ssl_options(cert_file: str | None, key_file: str | None) -> dict[str, Any]:
    """``uvicorn.Config`` keyword arguments for HTTPS (empty for plain HTTP).

    Raises:
        TlsConfigError: only one of the two files given, or a file is missing.
    """
    if not cert_file and not key_file:
        return {}
    if not (cert_file and key_file):
        raise TlsConfigError("tls_cert_file and tls_key_file must be given together")
    _read(cert_file, "tls_cert_file")
    _read(key_file, "tls_key_file")
    return {"ssl_certfile": cert_file, "ssl_keyfile": key_file}
