"""No-op servers on the stacks ``e3grasp serve`` uses: what moving one frame costs before any of our code.

``python -m benchmarks.transport_floor --http-port P --grpc-port Q`` serves

* ``POST /v1/grasps`` on FastAPI + uvicorn (the service's HTTP implementation): reads the whole body
  and answers a fixed DetectResponse JSON;
* ``e3grasp.v1.GraspDetection/Detect`` and ``DetectStream`` on grpc.aio: parse the request with the
  service's zero-copy decoder and answer a fixed DetectResponse.

The fixed answer holds as many grasps as the real one (``--grasps``), so a client's parse cost is the
same on both. ``e3grasp bench serve`` measures these round-robin with the real paths and reports
``floor_*`` and each path's overhead above its floor: the part of the overhead that is ours.
"""

from __future__ import annotations

import argparse
import asyncio
import json
import sys
from collections.abc import AsyncIterator
from typing import Any

import grpc
import numpy as np
import uvicorn
from e3grasp_client._proto import grasp_pb2 as pb
from e3grasp_client.grasps import Grasps
from e3grasp_client.wire import DetectPayload, decode_request, grasps_to_proto
from fastapi import FastAPI, Request
from fastapi.responses import Response

MAX_MESSAGE_BYTES = 64 * 1024 * 1024


def canned_grasps(n: int) -> Grasps:
    """``n`` plausible grasps (distinct poses, scores descending)."""
    rng = np.random.default_rng(0)
    q = rng.normal(size=(n, 4))
    return Grasps.from_quaternions(
        np.linspace(0.9, 0.1, n), np.full(n, 0.05), rng.uniform(-0.2, 0.2, (n, 3)) + [0, 0, 0.6], q
    )


def _timings() -> dict[str, float]:
    return {"decode": 0.0, "queue": 0.0, "inference": 0.0, "total": 0.0}


def rest_app(grasps: Grasps) -> FastAPI:
    body = json.dumps(
        {
            "request_id": "floor",
            "model_id": "floor",
            "frame_id": "camera",
            "stamp": 0.0,
            "grasps": grasps.to_dicts(),
            "base_frame_id": None,
            "grasps_base": None,
            "timings_ms": _timings(),
            "warnings": [],
            "options": {},
        }
    ).encode()
    app = FastAPI()

    @app.get("/readyz")
    async def ready() -> dict[str, str]:
        return {"status": "ready"}

    @app.post("/v1/grasps")
    async def detect(request: Request) -> Response:
        await request.body()
        return Response(body, media_type="application/json")

    # No-op region calls, so a shared_memory=True client's floor is its tiny request through this stack.
    @app.post("/v1/shared-memory/{name}/{action}")
    async def shared_memory() -> dict[str, object]:
        return {"enabled": True, "regions": []}

    return app


def grpc_response(grasps: Grasps) -> bytes:
    response = pb.DetectResponse(
        request_id="floor", model_id="floor", grasps=grasps_to_proto(grasps), timings_ms=_timings()
    )
    return response.SerializeToString()


def grpc_server(answer: bytes, port: int) -> grpc.aio.Server:
    async def detect(_request: DetectPayload, _context: Any) -> bytes:
        return answer

    async def stream(requests: AsyncIterator[DetectPayload], _context: Any) -> AsyncIterator[bytes]:
        async for _ in requests:
            yield answer

    def as_is(data: bytes) -> bytes:
        return data

    async def region_call(_request: bytes, _context: Any) -> bytes:
        return pb.SharedMemoryStatus(enabled=True).SerializeToString()

    handlers = {
        "Detect": grpc.unary_unary_rpc_method_handler(detect, decode_request, as_is),
        "DetectStream": grpc.stream_stream_rpc_method_handler(stream, decode_request, as_is),
        **{
            rpc: grpc.unary_unary_rpc_method_handler(region_call, as_is, as_is)
            for rpc in ("RegisterSharedMemory", "UnregisterSharedMemory", "GetSharedMemoryStatus")
        },
    }
    limits = [(f"grpc.max_{way}_message_length", MAX_MESSAGE_BYTES) for way in ("receive", "send")]
    server = grpc.aio.server(options=limits)
    server.add_generic_rpc_handlers((grpc.method_handlers_generic_handler("e3grasp.v1.GraspDetection", handlers),))
    server.add_insecure_port(f"127.0.0.1:{port}")
    return server


async def serve(args: argparse.Namespace) -> None:
    grasps = canned_grasps(args.grasps)
    server = grpc_server(grpc_response(grasps), args.grpc_port)
    await server.start()
    config = uvicorn.Config(rest_app(grasps), host="127.0.0.1", port=args.http_port, log_level="warning")
    try:
        await uvicorn.Server(config).serve()
    finally:
        await server.stop(0)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m benchmarks.transport_floor", description=__doc__.split("\n\n")[0])
    p.add_argument("--http-port", type=int, required=True)
    p.add_argument("--grpc-port", type=int, required=True)
    p.add_argument("--grasps", type=int, default=50, help="grasps in the fixed answer")
    asyncio.run(serve(p.parse_args(argv)))
    return 0


if __name__ == "__main__":
    sys.exit(main())
