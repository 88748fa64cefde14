"""The thin client on its own: no torch, committed gencode fresh (from the locked grpcio-tools, runtime floors
met), checks before sending, retry policy."""

from __future__ import annotations

import socket
import subprocess
import sys
from pathlib import Path
from types import ModuleType

import grpc
import numpy as np
import pytest
import tomllib
from e3grasp_client import (
    DeadlineExceeded,
    GraspClient,
    GraspGrpcClient,
    InvalidRequest,
    Overloaded,
    PayloadTooLarge,
    RetryPolicy,
    ServerError,
    ServerUnavailable,
)
from e3grasp_client._grpc import _HealthCodec, build_request, error_from_rpc, result_from_proto
from e3grasp_client._retry import call_with_retry
from grpc_health.v1 import health_pb2
from packaging.requirements import Requirement
from packaging.version import Version

from tests.script_module import load_script

REPO = Path(__file__).resolve().parents[2]
PROTO_PACKAGE = REPO / "clients" / "python" / "e3grasp_client" / "_proto"
K = {"fx": 100.0, "fy": 100.0, "cx": 32.0, "cy": 24.0}


def _dead_url() -> str:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return f"http://127.0.0.1:{s.getsockname()[1]}"


def test_client_imports_without_torch_or_model():
    code = (
        "import sys; sys.modules['torch'] = None\n"  # any 'import torch' now raises ImportError
        "import e3grasp_client, e3grasp_client.cli, e3grasp_client._grpc, e3grasp_client._rest\n"
        "bad = sorted(m for m, mod in sys.modules.items() if mod is not None\n"
        "             and m.split('.')[0] in ('model', 'service', 'cv2', 'torch'))\n"
        "assert not bad, bad\n"
    )
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert done.returncode == 0, done.stderr


def _generate_module() -> ModuleType:
    """protos/generate.py (a script, not a package), imported by path."""
    return load_script(REPO / "protos" / "generate.py", "e3grasp_protos_generate")


def _lower_bound(requirement: str) -> Version:
    """The ``>=`` floor of a requirement string such as ``grpcio>=1.85.4``."""
    floors = [Version(s.version) for s in Requirement(requirement).specifier if s.operator == ">="]
    assert len(floors) == 1, f"{requirement}: want exactly one >= floor"
    return floors[0]


def test_committed_proto_code_is_fresh(tmp_path: Path):
    generate_module = _generate_module()
    GENERATED, generate = generate_module.GENERATED, generate_module.generate
    generate(tmp_path)
    for name in (*GENERATED, "__init__.py"):
        fresh = (tmp_path / name).read_text()
        assert (PROTO_PACKAGE / name).read_text() == fresh, f"{name} is stale: run `make protos`"
    assert "from . import grasp_pb2" in (PROTO_PACKAGE / "grasp_pb2_grpc.py").read_text()


def test_client_floors_cover_what_the_generated_code_demands():
    # grasp_pb2_grpc.py raises at import under grpcio < GRPC_GENERATED_VERSION, grasp_pb2.py under a
    # protobuf older than its gencode version: the client must not install such a runtime.
    demanded = _generate_module().generated_runtime_floors(PROTO_PACKAGE)
    assert Version(demanded["grpcio"]) >= Version("1.60") and Version(demanded["protobuf"]) >= Version("4.25")
    project = tomllib.loads((REPO / "clients" / "python" / "pyproject.toml").read_text())["project"]
    declared = {Requirement(r).name: r for r in project["dependencies"]}
    for name, version in demanded.items():
        assert _lower_bound(declared[name]) >= Version(version), (
            f"clients/python/pyproject.toml says {declared[name]}, the generated code needs {name}>={version}"
        )


def test_lock_pins_the_grpcio_tools_that_wrote_the_committed_code():
    demanded = _generate_module().generated_runtime_floors(PROTO_PACKAGE)
    pins = dict(
        line.split("==", 1) for line in (REPO / "requirements" / "dev.txt").read_text().splitlines() if "==" in line
    )
    assert pins["grpcio-tools"] == demanded["grpcio"], (
        f"requirements/dev.txt has grpcio-tools=={pins['grpcio-tools']}, the committed code says "
        f"{demanded['grpcio']}: regenerate with `make protos` after `make setup`, or run `make lock`"
    )
    # ... and the locked runtime is one the generated code imports under.
    assert Version(pins["grpcio"]) >= Version(demanded["grpcio"])
    assert Version(pins["protobuf"]) >= Version(demanded["protobuf"])


@pytest.mark.parametrize(
    ("rgb", "depth", "intrinsics", "field"),
    [
        (np.zeros((48, 64), np.uint8), np.zeros((48, 64), np.uint16), K, "rgb"),
        (np.zeros((48, 64, 3), np.float32), np.zeros((48, 64), np.uint16), K, "rgb"),
        (np.zeros((48, 64, 3), np.uint8), np.zeros((48, 64), np.int8), K, "depth"),
        (np.zeros((48, 64, 3), np.uint8), np.zeros((40, 64), np.uint16), K, "depth"),
        (np.zeros((48, 64, 3), np.uint8), np.zeros((48, 64), np.uint16), None, "intrinsics"),
        (np.zeros((48, 64, 3), np.uint8), np.zeros((48, 64), np.uint16), {"fx": 1, "fy": 1, "cx": 0}, "intrinsics.cy"),
        (np.zeros((48, 64, 3), np.uint8), np.zeros((48, 64), np.uint16), {**K, "fx": float("nan")}, "intrinsics.fx"),
        (np.zeros((48, 64, 3), np.uint8), np.zeros((48, 64), np.uint16), np.eye(4), "intrinsics"),
        (b"not an image", np.zeros((48, 64), np.uint16), K, "rgb"),
    ],
)  # fmt: skip
def test_bad_frames_fail_before_sending(rgb, depth, intrinsics, field):
    # A closed port: any attempt to send would raise ServerUnavailable instead of InvalidRequest.
    for client in (GraspClient(_dead_url()), GraspGrpcClient(_dead_url().removeprefix("http://"))):
        with client, pytest.raises(InvalidRequest) as info:
            client.detect(rgb, depth, intrinsics)
        assert info.value.field == field


def test_unreachable_server_is_server_unavailable():
    rgb, depth = np.zeros((48, 64, 3), np.uint8), np.zeros((48, 64), np.uint16)
    with GraspClient(_dead_url(), retry=RetryPolicy(max_attempts=2, backoff_s=0.01)) as client:
        assert client.is_live() is False
        with pytest.raises(ServerUnavailable):
            client.detect(rgb, depth, K)


def test_request_carries_options_and_3x3_intrinsics():
    k = np.array([[100.0, 0, 32], [0, 101.0, 24], [0, 0, 1]])
    t = np.eye(4)
    request = build_request(
        np.zeros((48, 64, 3), np.uint8), np.zeros((48, 64), np.float32), k, depth_scale=1.0, top_k=7,
        extrinsics=t, roi=(1, 2, 30, 40), workspace_mask=np.ones((48, 64), bool),
    )  # fmt: skip
    assert (request.intrinsics.fx, request.intrinsics.fy, request.intrinsics.cy) == (100.0, 101.0, 24.0)
    assert request.options.max_grasps == 7 and list(request.options.extrinsics) == t.reshape(-1).tolist()
    assert request.depth_dtype == 2 and len(request.depth) == 48 * 64 * 4
    assert len(request.options.workspace_mask.data) == 48 * 64
    with pytest.raises(InvalidRequest) as info:
        build_request(np.zeros((48, 64, 3), np.uint8), np.zeros((48, 64), np.uint16), K, bogus=1)
    assert info.value.field == "options.bogus"


def test_empty_response_gives_empty_grasps():
    from e3grasp_client._proto import grasp_pb2 as pb

    result = result_from_proto(pb.DetectResponse(model_id="m", frame_id="cam"))
    assert len(result.grasps) == 0 and result.grasps.frame_id == "cam" and result.ok
    assert len(result.best) == 0


def test_health_codec_matches_the_real_messages():
    for service in ("", "e3grasp.v1.GraspDetection"):
        assert _HealthCodec.encode(service) == health_pb2.HealthCheckRequest(service=service).SerializeToString()
    for status in (0, 1, 2, 3):
        wire = health_pb2.HealthCheckResponse(status=status).SerializeToString()
        assert _HealthCodec.decode(wire) == status


def test_retry_honours_retry_after_and_gives_up():
    policy = RetryPolicy(max_attempts=3, backoff_s=0.01, max_backoff_s=0.02)
    assert policy.delay(0, 1.5) == 1.5
    assert 0 <= policy.delay(5, None) <= 0.02
    calls = []

    def flaky(_remaining):
        calls.append(1)
        if len(calls) < 3:
            raise Overloaded("busy", retry_after_s=0.01)
        return "ok"

    assert call_with_retry(flaky, policy, timeout_s=5) == "ok" and len(calls) == 3

    def always_busy(_remaining):
        raise Overloaded("busy", retry_after_s=0.01)

    with pytest.raises(Overloaded):
        call_with_retry(always_busy, policy, timeout_s=5)

    def slow_advice(_remaining):
        raise Overloaded("busy", retry_after_s=10)

    with pytest.raises(Overloaded):  # a 10 s Retry-After cannot fit a 0.5 s timeout: fail now, do not sleep
        call_with_retry(slow_advice, policy, timeout_s=0.5)

    def invalid(_remaining):
        raise InvalidRequest("no", "depth")

    with pytest.raises(InvalidRequest):  # never retried
        call_with_retry(invalid, policy, timeout_s=5)
    with pytest.raises(DeadlineExceeded):
        call_with_retry(lambda _r: "never", policy, timeout_s=0)


class _Status(grpc.RpcError):
    """A gRPC status as grpc raises it (code, details, trailing metadata)."""

    def __init__(self, code: grpc.StatusCode, details: str, metadata: tuple = ()) -> None:
        self._code, self._details, self._metadata = code, details, metadata

    def code(self) -> grpc.StatusCode:
        return self._code

    def details(self) -> str:
        return self._details

    def trailing_metadata(self) -> tuple:
        return self._metadata


def test_grpc_status_mapping():
    cases = [
        (_Status(grpc.StatusCode.INVALID_ARGUMENT, "depth: bad", (("e3grasp-field", "depth"),)), InvalidRequest),
        (_Status(grpc.StatusCode.RESOURCE_EXHAUSTED, "queue full", (("retry-after", "2"),)), Overloaded),
        (_Status(grpc.StatusCode.RESOURCE_EXHAUSTED, "Received message larger than max"), PayloadTooLarge),
        (_Status(grpc.StatusCode.DEADLINE_EXCEEDED, ""), DeadlineExceeded),
        (_Status(grpc.StatusCode.UNAVAILABLE, "draining"), ServerUnavailable),
        (_Status(grpc.StatusCode.CANCELLED, "CANCELLED"), ServerUnavailable),  # dropped by a stopping server
        (_Status(grpc.StatusCode.INTERNAL, "boom"), ServerError),
    ]
    for status, kind in cases:
        assert type(error_from_rpc(status)) is kind, status.code()
    assert error_from_rpc(cases[0][0]).field == "depth"
    assert error_from_rpc(cases[1][0]).retry_after_s == 2.0
