"""Thin Python client for the e3grasp service (REST + gRPC) and the numpy-only ``Grasps`` type.

Depends on numpy, httpx, grpcio and protobuf only (no torch), so a robot controller installs it alone::

    from e3grasp_client import GraspClient
    with GraspClient("http://localhost:8000") as client:
        result = client.detect(rgb, depth, {"fx": 615.0, "fy": 615.0, "cx": 320.0, "cy": 240.0}, top_k=5)
        pose = result.grasps.top(1).as_matrices()[0]   # 4x4 in the camera frame

``AsyncGraspClient`` and ``AsyncGraspGrpcClient`` are the asyncio twins of ``GraspClient`` and
``GraspGrpcClient`` (same methods, options, results and errors; ``await`` / ``async with`` /
``async for``)::

    async with AsyncGraspClient("http://localhost:8000") as client:
        results = await asyncio.gather(*(client.detect(rgb, depth, k) for rgb, depth, k in cameras))
"""

from e3grasp_client._async_grpc import AsyncGraspGrpcClient
from e3grasp_client._async_rest import AsyncGraspClient
from e3grasp_client._errors import (
    DeadlineExceeded,
    E3GraspError,
    InvalidRequest,
    Overloaded,
    PayloadTooLarge,
    ServerError,
    ServerUnavailable,
)
from e3grasp_client._frames import Frame
from e3grasp_client._grpc import GraspGrpcClient
from e3grasp_client._rest import GraspClient
from e3grasp_client._result import DetectResult
from e3grasp_client._retry import RetryPolicy
from e3grasp_client.camera import CameraIntrinsics
from e3grasp_client.grasps import Grasps, matrix_to_quaternion, quaternion_to_matrix

__all__ = [
    "AsyncGraspClient",
    "AsyncGraspGrpcClient",
    "CameraIntrinsics",
    "DeadlineExceeded",
    "DetectResult",
    "E3GraspError",
    "Frame",
    "GraspClient",
    "GraspGrpcClient",
    "Grasps",
    "InvalidRequest",
    "Overloaded",
    "PayloadTooLarge",
    "RetryPolicy",
    "ServerError",
    "ServerUnavailable",
    "matrix_to_quaternion",
    "quaternion_to_matrix",
]
__version__ = "0.1.0"
