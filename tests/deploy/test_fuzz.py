"""Malformed input against a real server: schemathesis over the OpenAPI spec (REST) and hypothesis-built
protobuf messages (gRPC). Zero 5xx other than the documented 503/504, zero INTERNAL/UNKNOWN, and the
server answers health afterwards. Counts land in ``tests/artifacts/fuzz_counts.json``. The REST contract
itself (documented statuses and content types, schema-valid data accepted) is checked by the
``schemathesis run --checks all`` CLI with ``schemathesis.toml``, bounded by ``CONTRACT_EXAMPLES``."""

from __future__ import annotations

import json
import os
import re
import subprocess
import sys
from collections import Counter
from collections.abc import Iterator
from multiprocessing import shared_memory
from pathlib import Path

import grpc
import httpx
import pytest
import schemathesis
from e3grasp_client._grpc import build_request
from e3grasp_client._proto import grasp_pb2 as pb
from e3grasp_client._proto import grasp_pb2_grpc as pb_grpc
from google.protobuf.descriptor import Descriptor, FieldDescriptor
from hypothesis import HealthCheck, example, given, settings
from hypothesis import strategies as st
from hypothesis.errors import Unsatisfiable
from schemathesis import GenerationMode

from tests.deploy.conftest import soak

REPO = Path(__file__).resolve().parents[2]
ARTIFACTS = REPO / "tests" / "artifacts"
# E3GRASP_FUZZ_SCALE multiplies the generated cases (the long run in the closing notes uses 8).
SCALE = max(1, int(os.environ.get("E3GRASP_FUZZ_SCALE", "1")))
CONTRACT_EXAMPLES = 25  # per operation and phase: about 1,500 cases, ~10 s on the loaded 2-core box
REST_EXAMPLES = 20 * SCALE  # per operation
GRPC_EXAMPLES = 60 * SCALE
SHM_EXAMPLES = 60 * SCALE
ALLOWED_5XX = {503, 504}  # overloaded / not ready, deadline: documented answers, not crashes
CRASH_CODES = {grpc.StatusCode.INTERNAL, grpc.StatusCode.UNKNOWN}
FUZZ_SETTINGS = settings(
    deadline=None, derandomize=True, database=None, suppress_health_check=list(HealthCheck), print_blob=False
)

COUNTS: dict[str, Counter] = {"rest": Counter(), "grpc": Counter(), "shared_memory": Counter()}


@pytest.fixture(scope="module", autouse=True)
def _write_counts() -> Iterator[None]:
    yield
    ARTIFACTS.mkdir(exist_ok=True)
    (ARTIFACTS / "fuzz_counts.json").write_text(json.dumps({k: dict(v) for k, v in COUNTS.items()}, indent=2))


# ------------------------------------------------------------------ REST: schemathesis
@pytest.fixture(scope="module")
def api_operations(load_server) -> list:  # noqa: ANN001
    schema = schemathesis.openapi.from_url(f"{load_server.url}/openapi.json")
    operations = [result.ok() for result in schema.get_all_operations()]
    assert any(op.path == "/v1/grasps" and op.method.lower() == "post" for op in operations)
    return operations


@pytest.mark.parametrize("mode", [GenerationMode.POSITIVE, GenerationMode.NEGATIVE], ids=["positive", "negative"])
def test_rest_api_never_answers_a_server_error(api_operations, load_server, mode) -> None:  # noqa: ANN001
    """Every operation of the served OpenAPI spec, schema-valid (positive) and schema-violating (negative)."""
    for operation in api_operations:

        @settings(FUZZ_SETTINGS, max_examples=REST_EXAMPLES)
        @given(case=operation.as_strategy(generation_mode=mode))
        def check(case) -> None:  # noqa: ANN001
            response = case.call(base_url=load_server.url, timeout=30)
            COUNTS["rest"]["cases"] += 1
            COUNTS["rest"][str(response.status_code)] += 1
            assert response.status_code < 500 or response.status_code in ALLOWED_5XX, (
                f"{case.method} {case.formatted_path} -> {response.status_code}: {response.text[:300]}"
            )

        try:
            check()
        except Unsatisfiable:  # nothing to violate (e.g. GET /livez has no parameters): no negative cases
            assert mode == GenerationMode.NEGATIVE
            COUNTS["rest"]["operations_without_negative_cases"] += 1
    assert soak.GraspClient(load_server.url).is_ready()


def test_rest_contract_has_no_failures(load_server) -> None:  # noqa: ANN001
    """``schemathesis run --checks all``: every check of every operation passes (issue 15: was 5 failures)."""
    cli = Path(sys.executable).with_name("schemathesis")
    cmd = [str(cli), "run", f"{load_server.url}/openapi.json", "--checks", "all", "--no-color"]
    cmd += ["--max-examples", str(CONTRACT_EXAMPLES), "--seed", "15", "--generation-deterministic"]
    done = subprocess.run(cmd, cwd=REPO, capture_output=True, text=True, timeout=600)
    tail = done.stdout[-4000:]
    assert "Configuration:    " in done.stdout and "schemathesis.toml" in done.stdout, tail
    assert done.returncode == 0, tail
    generated = re.search(r"(\d+) generated", done.stdout)
    assert generated is not None, tail
    COUNTS["rest"]["contract_cases"] = int(generated.group(1))


# ------------------------------------------------------------------ gRPC: hypothesis protobufs
_FLOATS = st.one_of(
    st.floats(allow_nan=True, allow_infinity=True, width=64),
    st.sampled_from([0.0, -0.0, 1e-300, -1.0, 1e308, 615.0, 0.001]),
)
_SCALARS = {
    FieldDescriptor.TYPE_DOUBLE: _FLOATS,
    FieldDescriptor.TYPE_FLOAT: st.floats(width=32, allow_nan=True, allow_infinity=True),
    FieldDescriptor.TYPE_INT32: st.integers(-(2**31), 2**31 - 1),
    FieldDescriptor.TYPE_SINT32: st.integers(-(2**31), 2**31 - 1),
    FieldDescriptor.TYPE_INT64: st.integers(-(2**63), 2**63 - 1),
    FieldDescriptor.TYPE_UINT32: st.one_of(st.integers(0, 2**32 - 1), st.sampled_from([0, 1, 96, 160, 4097])),
    FieldDescriptor.TYPE_UINT64: st.integers(0, 2**64 - 1),
    FieldDescriptor.TYPE_BOOL: st.booleans(),
    FieldDescriptor.TYPE_STRING: st.text(max_size=24),
    FieldDescriptor.TYPE_BYTES: st.one_of(
        st.binary(max_size=64),
        st.sampled_from([b"\x89PNG\r\n\x1a\n" + b"\x00" * 16, b"\xff\xd8\xff\xe0" + b"\x00" * 12, b"\x00" * 46080]),
    ),
}


@st.composite
def proto_message(draw: st.DrawFn, descriptor: Descriptor, depth: int = 0) -> object:
    """A message of ``descriptor`` with any subset of fields set to arbitrary (often invalid) values."""
    cls = getattr(pb, descriptor.name)
    values: dict[str, object] = {}
    for f in descriptor.fields:
        if not draw(st.booleans()):
            continue
        if f.type == FieldDescriptor.TYPE_MESSAGE:
            if depth >= 2 or f.message_type.full_name.startswith("google.protobuf"):
                continue
            inner = proto_message(f.message_type, depth + 1)
            value = draw(st.lists(inner, max_size=2)) if _repeated(f) else draw(inner)
        elif f.type == FieldDescriptor.TYPE_ENUM:
            known = [v.number for v in f.enum_type.values]
            value = draw(st.one_of(st.sampled_from(known), st.integers(-5, 50)))  # proto3 enums are open
            value = [value] if _repeated(f) else value
        else:
            scalar = _SCALARS[f.type]
            value = draw(st.lists(scalar, max_size=20)) if _repeated(f) else draw(scalar)
        values[f.name] = value
    return cls(**values)


def _repeated(f: FieldDescriptor) -> bool:
    if hasattr(f, "is_repeated"):  # protobuf >= 6 dropped ``label``
        return bool(f.is_repeated)
    return f.label == FieldDescriptor.LABEL_REPEATED


@st.composite
def detect_requests(draw: st.DrawFn) -> pb.DetectRequest:
    """Either a fully arbitrary DetectRequest or a valid one with a few fields overwritten."""
    if draw(st.booleans()):
        return draw(proto_message(pb.DetectRequest.DESCRIPTOR))
    rgb, depth, k = soak.load_frame()
    base = build_request(rgb, depth, k)
    base.MergeFrom(draw(proto_message(pb.DetectRequest.DESCRIPTOR)))
    if draw(st.booleans()):
        base.options.max_grasps = draw(st.integers(0, 2**32 - 1))
    return base


@pytest.fixture(scope="module")
def stub(load_server) -> Iterator[pb_grpc.GraspDetectionStub]:  # noqa: ANN001
    with grpc.insecure_channel(load_server.target) as channel:
        yield pb_grpc.GraspDetectionStub(channel)


def _detect_code(stub: pb_grpc.GraspDetectionStub, request: pb.DetectRequest) -> grpc.StatusCode:
    """The status of one unary Detect, asserting it is no crash (and that refusals say why)."""
    try:
        stub.Detect(request, timeout=30)
    except grpc.RpcError as err:
        code = err.code()
        assert code not in CRASH_CODES, f"{code.name}: {err.details()}"
        if code == grpc.StatusCode.INVALID_ARGUMENT:
            assert err.details(), "INVALID_ARGUMENT without a message"
        return code
    return grpc.StatusCode.OK


def _record(code: grpc.StatusCode) -> None:
    COUNTS["grpc"]["cases"] += 1
    COUNTS["grpc"][code.name] += 1


def test_grpc_detect_survives_arbitrary_messages(stub, load_server) -> None:  # noqa: ANN001
    @settings(FUZZ_SETTINGS, max_examples=GRPC_EXAMPLES)
    @given(request=detect_requests())
    def check(request: pb.DetectRequest) -> None:
        _record(_detect_code(stub, request))

    check()
    assert soak.GraspGrpcClient(load_server.target).is_ready()


def test_grpc_stream_survives_arbitrary_messages(stub, load_server) -> None:  # noqa: ANN001
    @settings(FUZZ_SETTINGS, max_examples=GRPC_EXAMPLES // 3)
    @given(requests=st.lists(detect_requests(), min_size=1, max_size=3))
    def check(requests: list[pb.DetectRequest]) -> None:
        try:
            replies = list(stub.DetectStream(iter(requests), timeout=30))
            code = grpc.StatusCode.OK
            for reply in replies:  # per-frame errors travel in-band and must not be crashes either
                assert reply.error.code not in ("INTERNAL", "UNKNOWN"), reply.error
        except grpc.RpcError as err:
            code = err.code()
            assert code not in CRASH_CODES, f"{code.name}: {err.details()}"
        _record(code)

    check()
    assert soak.GraspGrpcClient(load_server.target).is_ready()


# ------------------------------------------------------------------ shared-memory references, both transports
@pytest.fixture(scope="module")
def shm_region(load_server) -> Iterator[tuple[str, int]]:  # noqa: ANN001
    """A registered region holding the load frame's RGB then depth: (name, size)."""
    rgb, depth, _ = soak.load_frame()
    memory = shared_memory.SharedMemory(create=True, size=rgb.nbytes + depth.nbytes)
    memory.buf[: rgb.nbytes] = rgb.tobytes()
    memory.buf[rgb.nbytes : memory.size] = depth.tobytes()
    name = memory.name.lstrip("/")
    registered = httpx.post(f"{load_server.url}/v1/shared-memory/{name}/register", params={"byte_size": memory.size})
    assert registered.status_code == 200, registered.text
    yield name, memory.size
    memory.close()
    memory.unlink()


@st.composite
def shm_refs(draw: st.DrawFn, name: str, size: int) -> dict[str, object]:
    """Mostly plausible references into the region, often off by a little or by a lot."""
    region = draw(st.sampled_from([name, name, name, "e3grasp_unknown", "", "a/../b", "x" * 300, name + "\x00"]))
    offset = draw(st.one_of(st.integers(0, size + 8), st.sampled_from([0, 46080, size, 2**63, 2**64 - 1])))
    byte_size = draw(st.one_of(st.sampled_from([46080, 30720, 61440, 1, 0]), st.integers(0, 2**64 - 1)))
    return {"region": region, "offset": offset, "byte_size": byte_size}


def test_shared_memory_references_never_crash(shm_region, load_server, stub) -> None:  # noqa: ANN001
    """Generated references (bounds, sizes, names, dtypes, image sizes) over REST and gRPC: 4xx, never 5xx."""
    name, size = shm_region
    rgb_image, depth_image, k = soak.load_frame()
    valid_rgb = {"region": name, "offset": 0, "byte_size": rgb_image.nbytes}
    valid_depth = {"region": name, "offset": rgb_image.nbytes, "byte_size": depth_image.nbytes}

    @settings(FUZZ_SETTINGS, max_examples=SHM_EXAMPLES)
    @given(
        rgb=shm_refs(name, size), depth=shm_refs(name, size), transport=st.sampled_from(["rest", "grpc"]),
        height=st.sampled_from([96, 96, 0, 1, 95, 2**16]), width=st.sampled_from([160, 160, 0, 161]),
        dtype=st.sampled_from(["uint16", "float32", "int8"]),
    )  # fmt: skip
    @example(rgb=valid_rgb, depth=valid_depth, transport="rest", height=96, width=160, dtype="uint16")
    @example(rgb=valid_rgb, depth=valid_depth, transport="grpc", height=96, width=160, dtype="uint16")
    def check(rgb: dict, depth: dict, transport: str, height: int, width: int, dtype: str) -> None:
        COUNTS["shared_memory"]["cases"] += 1
        if transport == "rest":
            body = {"intrinsics": k, "height": height or None, "width": width or None, "depth_dtype": dtype,
                    "rgb_shm": rgb, "depth_shm": depth}  # fmt: skip
            response = httpx.post(f"{load_server.url}/v1/grasps", json=body, timeout=30)
            COUNTS["shared_memory"][f"rest {response.status_code}"] += 1
            assert response.status_code < 500 or response.status_code in ALLOWED_5XX, response.text[:300]
            return
        dtypes = {"uint16": pb.DEPTH_DTYPE_UINT16, "float32": pb.DEPTH_DTYPE_FLOAT32, "int8": 7}
        request = pb.DetectRequest(
            height=height, width=width, intrinsics=pb.CameraIntrinsics(**k), depth_dtype=dtypes[dtype],
            rgb_shm=pb.SharedMemoryRef(**rgb), depth_shm=pb.SharedMemoryRef(**depth),
        )  # fmt: skip
        COUNTS["shared_memory"][f"grpc {_detect_code(stub, request).name}"] += 1

    check()
    assert COUNTS["shared_memory"]["rest 200"] + COUNTS["shared_memory"]["grpc OK"] > 0, "no valid reference tried"
    assert soak.GraspClient(load_server.url).is_ready()
