"""Bad input never gives a 5xx or kills a worker: each case is a 4xx / INVALID_ARGUMENT naming the field."""

from __future__ import annotations

import json

import grpc
import httpx
import numpy as np
import pytest
from conftest import Served
from e3grasp_client._grpc import build_request
from e3grasp_client._proto import grasp_pb2 as pb
from e3grasp_client._proto import grasp_pb2_grpc as pb_grpc

H, W = 48, 64
K = {"fx": 60.0, "fy": 60.0, "cx": 32.0, "cy": 24.0}
RGB = bytes(H * W * 3)
DEPTH = (700).to_bytes(2, "little") * (H * W)
BROKEN_PNG = b"\x89PNG\r\n\x1a\n" + b"\x00\x00\x00\x0dIHDR" + (64).to_bytes(4, "big") * 2 + b"garbage"


def raw_post(url: str, meta: dict, rgb: bytes = RGB, depth: bytes = DEPTH, **headers: str) -> httpx.Response:
    header = json.dumps(meta).encode()
    return httpx.post(
        f"{url}/v1/grasps",
        content=header + rgb + depth,
        headers={"Content-Type": "application/octet-stream", "X-Header-Length": str(len(header)), **headers},
        timeout=30,
    )


def meta(**changes) -> dict:
    base = {"intrinsics": K, "height": H, "width": W, "rgb_bytes": len(RGB), "depth_bytes": len(DEPTH)}
    base.update(changes)
    return {k: v for k, v in base.items() if v is not None}


RAW_CASES = [
    ("rgb", meta(rgb_bytes=len(RGB) - 3, depth_bytes=len(DEPTH) + 3), RGB, DEPTH),  # wrong rgb size
    ("depth", meta(depth_bytes=len(DEPTH) - 2), RGB, DEPTH[:-2]),  # wrong depth size
    ("intrinsics", meta(intrinsics=None), RGB, DEPTH),
    ("intrinsics.fx", meta(intrinsics={**K, "fx": float("nan")}), RGB, DEPTH),
    ("intrinsics.cy", meta(intrinsics={"fx": 1, "fy": 1, "cx": 1}), RGB, DEPTH),
    ("depth_scale", meta(depth_scale=float("nan")), RGB, DEPTH),
    ("depth", meta(depth_dtype="float32"), RGB, DEPTH),  # uint16 bytes declared float32: size mismatch
    ("depth_dtype", meta(depth_dtype="uint8"), RGB, DEPTH),
    ("options.top_kk", meta(options={"top_kk": 3}), RGB, DEPTH),
    ("options.max_grasps", meta(options={"max_grasps": -1}), RGB, DEPTH),
    ("rgb", meta(rgb_bytes=len(BROKEN_PNG)), BROKEN_PNG, DEPTH),
    ("depth", meta(depth_bytes=len(BROKEN_PNG)), RGB, BROKEN_PNG),
    ("height", meta(height=None, width=None), RGB, DEPTH),  # raw without a size
    ("colour_space", meta(colour_space="bgr"), RGB, DEPTH),  # unknown meta key
    ("depth", meta(depth_bytes=len(DEPTH)), RGB, b"\xff\xd8\xff" + DEPTH[3:]),  # JPEG depth
]


@pytest.mark.parametrize(("field", "frame_meta", "rgb", "depth"), RAW_CASES, ids=[c[0] for c in RAW_CASES])
def test_raw_bad_input_is_422_naming_the_field(server: Served, field, frame_meta, rgb, depth):
    response = raw_post(server.url, frame_meta, rgb, depth)
    assert response.status_code == 422, response.text
    error = response.json()["error"]
    assert error["field"] == field, error
    assert error["code"] == "invalid_argument"


def test_other_bad_bodies_are_4xx(server: Served):
    url = f"{server.url}/v1/grasps"
    cases = {
        "empty octet-stream": httpx.post(url, content=b"", headers={"Content-Type": "application/octet-stream"}),
        "empty json": httpx.post(url, content=b"", headers={"Content-Type": "application/json"}),
        "no content type": httpx.post(url, content=b"abc"),
        "json not an object": httpx.post(url, content=b"[1, 2]", headers={"Content-Type": "application/json"}),
        "bad base64": httpx.post(url, json={"rgb": "@@@", "depth": "AA==", "intrinsics": K}),
        "json missing depth": httpx.post(url, json={"rgb": "AAAA", "intrinsics": K}),
        "missing header length": httpx.post(url, content=b"{}", headers={"Content-Type": "application/octet-stream"}),
        "multipart without meta": httpx.post(url, files={"rgb": ("rgb", RGB), "depth": ("depth", DEPTH)}),
        "multipart unknown part": httpx.post(
            url, files={"rgb": ("r", RGB), "depth": ("d", DEPTH), "extra": ("x", b"1")}, data={"meta": "{}"}
        ),
        "multipart broken": httpx.post(
            url, content=b"--x\r\nnope", headers={"Content-Type": "multipart/form-data; boundary=x"}
        ),
        "bad timeout header": raw_post(server.url, meta(), **{"X-Request-Timeout-Ms": "soon"}),
        "nan json": httpx.post(
            url, content=b'{"rgb": "AA==", "depth": "AA==", "intrinsics": {"fx": NaN, "fy": 1, "cx": 0, "cy": 0}}',
            headers={"Content-Type": "application/json"},
        ),
    }  # fmt: skip
    fields = {}
    for name, response in cases.items():
        assert 400 <= response.status_code < 500, (name, response.status_code, response.text)
        fields[name] = response.json()["error"]["field"]
    assert fields["empty octet-stream"] == "body"
    assert fields["no content type"] == "content-type"
    assert fields["bad base64"] == "rgb"
    assert fields["json missing depth"] == "depth"
    assert fields["missing header length"] == "x-header-length"
    assert fields["multipart without meta"] == "meta"
    assert fields["multipart unknown part"] == "extra"
    assert fields["bad timeout header"] == "x-request-timeout-ms"
    assert fields["nan json"] == "intrinsics.fx"


def _grpc_cases() -> list[tuple[str, pb.DetectRequest]]:
    rgb = np.zeros((H, W, 3), np.uint8)
    depth = np.full((H, W), 700, np.uint16)

    def req(**options) -> pb.DetectRequest:
        return build_request(rgb, depth, K, **options)

    short_depth = req()
    short_depth.depth = short_depth.depth[:-2]
    no_k = req()
    no_k.ClearField("intrinsics")
    nan_k = req()
    nan_k.intrinsics.fx = float("nan")
    wrong_dtype = req()
    wrong_dtype.depth_dtype = pb.DEPTH_DTYPE_FLOAT32
    broken = req()
    broken.rgb = BROKEN_PNG
    bad_roi = req()
    bad_roi.options.roi.extend([1.0, 2.0])
    nan_scale = req()
    nan_scale.depth_scale = float("nan")
    return [
        ("depth", short_depth),
        ("intrinsics", no_k),
        ("intrinsics.fx", nan_k),
        ("depth", wrong_dtype),
        ("rgb", broken),
        ("options.roi", bad_roi),
        ("depth_scale", nan_scale),
        ("options.max_grasps", req(max_grasps=0)),
        ("rgb", pb.DetectRequest(intrinsics=pb.CameraIntrinsics(fx=1, fy=1, cx=0, cy=0))),  # empty frame
    ]


def test_grpc_bad_input_is_invalid_argument_naming_the_field(server: Served):
    with grpc.insecure_channel(server.target) as channel:
        stub = pb_grpc.GraspDetectionStub(channel)
        for field, request in _grpc_cases():
            with pytest.raises(grpc.RpcError) as info:
                stub.Detect(request, timeout=30)
            err = info.value
            assert err.code() == grpc.StatusCode.INVALID_ARGUMENT, (field, err.details())
            assert err.details().startswith(f"{field}:"), (field, err.details())
            assert dict(err.trailing_metadata())["e3grasp-field"] == field


def test_stream_reports_a_bad_frame_and_goes_on(server: Served):
    rgb, depth = np.zeros((H, W, 3), np.uint8), np.full((H, W), 700, np.uint16)
    bad = build_request(rgb, depth, K, request_id="bad")
    bad.intrinsics.fx = -1
    good = build_request(rgb, depth, K, request_id="good")
    with grpc.insecure_channel(server.target) as channel:
        stub = pb_grpc.GraspDetectionStub(channel)
        # One frame at a time so latest-frame-wins does not drop the first.
        responses = [next(iter(stub.DetectStream(iter([r]), timeout=30))) for r in (bad, good)]
    assert responses[0].error.code == "INVALID_ARGUMENT" and responses[0].error.field == "intrinsics.fx"
    assert responses[1].request_id == "good" and not responses[1].HasField("error")


def test_no_5xx_and_still_alive_after_bad_input(server: Served):
    # /readyz answers 503 while warming up (polled by the fixture): only detect routes count here.
    codes = {
        dict(lab)["code"]
        for (name, lab) in server.metrics()
        if name == "e3grasp_requests_total" and dict(lab)["route"] in ("/v1/grasps", "Detect", "DetectStream")
    }
    assert codes and not any(c.startswith("5") or c == "INTERNAL" or c == "UNKNOWN" for c in codes), codes
    assert server.metric("e3grasp_requests_total", transport="rest", route="/v1/grasps", code="422") >= len(RAW_CASES)
    assert server.metric("e3grasp_requests_total", transport="grpc", route="Detect", code="INVALID_ARGUMENT") >= 9
    assert httpx.get(f"{server.url}/livez").status_code == 200
    assert httpx.get(f"{server.url}/readyz").status_code == 200
