"""Build and start the grpc.aio server: GraspDetection + grpc.health.v1, message limits raised.

Health: service ``""`` = liveness (SERVING while the process runs), ``e3grasp.v1.GraspDetection`` =
readiness (SERVING after warm-up, NOT_SERVING while warming up or draining), as sglang splits them.
"""

from __future__ import annotations

import grpc
from e3grasp_client.wire import SERVICE_NAME, decode_request, pb
from grpc_health.v1 import health_pb2, health_pb2_grpc
from grpc_health.v1.health import aio as health_aio

from service.config import ServiceSettings
from service.core import GraspService
from service.grpc.servicer import GraspDetectionServicer
from service.security import grpc_interceptors, grpc_server_credentials

READINESS_SERVICE = SERVICE_NAME


class GrpcServer:
    """The gRPC half of the process; ``start`` binds, ``set_ready``/``drain`` drive health."""

    def __init__(self, service: GraspService, settings: ServiceSettings) -> None:
        limit = settings.max_request_bytes
        self.settings = settings
        self.server = grpc.aio.server(
            interceptors=grpc_interceptors(settings.api_key.get_secret_value() if settings.api_key else None),
            options=[
                ("grpc.max_receive_message_length", limit),
                ("grpc.max_send_message_length", limit),
                ("grpc.so_reuseport", 0),  # a busy port must fail the bind, not be shared silently
            ],
        )
        add_servicer(GraspDetectionServicer(service), self.server)
        self.health = health_aio.HealthServicer()
        health_pb2_grpc.add_HealthServicer_to_server(self.health, self.server)
        self.address = f"{settings.host}:{settings.grpc_port}"
        self.port = 0

    async def start(self) -> int:
        """Bind and start; liveness SERVING, readiness NOT_SERVING. Returns the bound port."""
        s = self.settings
        if s.tls_cert_file and s.tls_key_file:
            creds = grpc_server_credentials(s.tls_cert_file, s.tls_key_file, s.tls_client_ca_file)
            self.port = self.server.add_secure_port(self.address, creds)
        else:
            self.port = self.server.add_insecure_port(self.address)
        if not self.port:
            raise OSError(f"cannot bind gRPC to {self.address}")
        await self.health.set("", health_pb2.HealthCheckResponse.SERVING)
        await self.health.set(READINESS_SERVICE, health_pb2.HealthCheckResponse.NOT_SERVING)
        await self.server.start()
        return self.port

    async def set_ready(self) -> None:
        await self.health.set(READINESS_SERVICE, health_pb2.HealthCheckResponse.SERVING)

    async def mark_not_serving(self) -> None:
        """Every health service NOT_SERVING (load balancers stop sending); RPCs are still accepted."""
        await self.health.enter_graceful_shutdown()

    async def drain(self, grace_s: float) -> None:
        """Health NOT_SERVING, refuse new RPCs, let in-flight ones finish within ``grace_s``."""
        await self.health.enter_graceful_shutdown()
        await self.server.stop(grace_s)


def add_servicer(servicer: GraspDetectionServicer, server: grpc.aio.Server) -> None:
    """Register the service like the generated ``add_GraspDetectionServicer_to_server``, except that
    Detect and DetectStream requests are parsed by ``decode_request`` (pixels stay views of the received
    buffer: two 4.6 MB copies fewer per 1280x720 frame)."""
    detect_response = pb.DetectResponse.SerializeToString
    handlers = {
        "Detect": grpc.unary_unary_rpc_method_handler(
            servicer.Detect, request_deserializer=decode_request, response_serializer=detect_response
        ),
        "DetectStream": grpc.stream_stream_rpc_method_handler(
            servicer.DetectStream, request_deserializer=decode_request, response_serializer=detect_response
        ),
        "GetModelInfo": grpc.unary_unary_rpc_method_handler(
            servicer.GetModelInfo,
            request_deserializer=pb.GetModelInfoRequest.FromString,
            response_serializer=pb.ModelInfo.SerializeToString,
        ),
        **{
            rpc: grpc.unary_unary_rpc_method_handler(
                getattr(servicer, rpc),
                request_deserializer=request_type.FromString,
                response_serializer=pb.SharedMemoryStatus.SerializeToString,
            )
            for rpc, request_type in (
                ("RegisterSharedMemory", pb.RegisterSharedMemoryRequest),
                ("UnregisterSharedMemory", pb.UnregisterSharedMemoryRequest),
                ("GetSharedMemoryStatus", pb.SharedMemoryStatusRequest),
            )
        },
    }
    server.add_generic_rpc_handlers((grpc.method_handlers_generic_handler(SERVICE_NAME, handlers),))
    server.add_registered_method_handlers(SERVICE_NAME, handlers)
