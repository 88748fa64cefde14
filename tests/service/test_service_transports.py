"""REST (raw, multipart, JSON) and gRPC (unary, stream) against the real server: same frame, same grasps."""

from __future__ import annotations

import threading

import cv2
import httpx
import numpy as np
import pytest
from conftest import MAX_REQUEST_BYTES, Served, make_scene
from e3grasp_client import Frame, GraspClient, GraspGrpcClient, PayloadTooLarge


def _rows(result) -> np.ndarray:
    return result.grasps.as_graspnet_array()


def test_every_transport_returns_the_same_grasps(server: Served, scene):
    rgb, depth, k = scene
    results = {}
    for transport in ("raw", "multipart", "json"):
        with GraspClient(server.url, transport=transport) as client:
            results[f"rest_{transport}"] = client.detect(rgb, depth, k, depth_scale=0.001, top_k=20)
    with GraspGrpcClient(server.target) as client:
        results["grpc_unary"] = client.detect(rgb, depth, k, depth_scale=0.001, top_k=20)
        (streamed,) = list(client.stream([Frame(rgb, depth, k, 0.001, request_id="f0", options={"top_k": 20})]))
        results["grpc_stream"] = streamed
    reference = _rows(results["rest_raw"])
    assert len(reference) > 0
    for name, result in results.items():
        assert result.model_id == "random-init-s0-seed0", name
        assert result.grasps.frame_id == "camera", name
        # gRPC carries score/width/height/depth as float32: compare at that precision.
        np.testing.assert_allclose(_rows(result), reference, atol=2e-6, err_msg=name)
        assert {"decode", "queue", "inference", "network", "total"} <= set(result.timings), name
        assert result.options["max_grasps"] == 20, name
    assert streamed.request_id == "f0" and streamed.ok


def test_png_payloads_give_the_raw_result(server: Served, scene):
    rgb, depth, k = scene
    ok_rgb, rgb_png = cv2.imencode(".png", cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR))
    ok_depth, depth_png = cv2.imencode(".png", depth)
    assert ok_rgb and ok_depth
    with GraspClient(server.url, transport="multipart") as client:
        from_png = client.detect(rgb_png.tobytes(), depth_png.tobytes(), k, top_k=20)
        from_raw = client.detect(rgb, depth, k, top_k=20)
    np.testing.assert_allclose(_rows(from_png), _rows(from_raw), atol=1e-9)


def test_extrinsics_give_base_frame_grasps(server: Served, scene):
    rgb, depth, k = scene
    t = np.eye(4)
    t[:3, :3] = [[0, 0, 1], [-1, 0, 0], [0, -1, 0]]
    t[:3, 3] = [0.1, 0.2, 0.5]
    for client in (GraspClient(server.url), GraspGrpcClient(server.target)):
        with client:
            result = client.detect(rgb, depth, k, top_k=5, extrinsics=t, base_frame_id="base_link")
        assert result.grasps_base is not None and result.grasps_base.frame_id == "base_link"
        expected = result.grasps.transformed(t, "base_link")
        np.testing.assert_allclose(result.grasps_base.translations, expected.translations, atol=1e-6)
        np.testing.assert_allclose(result.grasps_base.rotations, expected.rotations, atol=1e-6)


def test_model_info_over_both_transports(server: Served):
    with GraspClient(server.url) as rest, GraspGrpcClient(server.target) as grpc_client:
        info = rest.model_info()
        grpc_info = grpc_client.model_info()
        assert rest.is_live() and rest.is_ready() and grpc_client.is_live() and grpc_client.is_ready()
    assert info["model_id"] == grpc_info["model_id"] == "random-init-s0-seed0"
    assert info["input_size"] == [160, 96]
    assert (grpc_info["input_width"], grpc_info["input_height"]) == (160, 96)
    assert info["server"]["max_batch_size"] == 4 and int(grpc_info["max_request_bytes"]) == MAX_REQUEST_BYTES


def test_1280x720_passes_over_grpc_and_oversize_is_refused(server: Served):
    rgb, depth, k = make_scene(720, 1280)
    assert rgb.nbytes + depth.nbytes > 4 * 1024 * 1024  # over gRPC's default 4 MiB message limit
    with GraspGrpcClient(server.target, timeout_s=60) as client:
        result = client.detect(rgb, depth, k, top_k=5)
    assert 0 < len(result.grasps) <= 5
    big_rgb, big_depth, big_k = make_scene(1080, 1920)
    big_depth = big_depth.astype(np.float32) / 1000.0  # float32 metres: 14.5 MB in all, over the 8 MB cap
    with GraspGrpcClient(server.target) as client, pytest.raises(PayloadTooLarge, match="larger than max"):
        client.detect(big_rgb, big_depth, big_k, depth_scale=1.0)
    with GraspClient(server.url) as client, pytest.raises(PayloadTooLarge, match="max_request_bytes"):
        client.detect(big_rgb, big_depth, big_k, depth_scale=1.0)


def test_concurrent_requests_are_batched(server: Served, scene):
    rgb, depth, k = scene
    before_frames = server.metric("e3grasp_batch_size_sum")
    before_batches = server.metric("e3grasp_batch_size_count")
    results, errors = [], []
    clients = [GraspClient(server.url) for _ in range(4)]
    for client in clients:  # connect first, so the four requests leave together
        assert client.is_live()
    start = threading.Barrier(len(clients))

    def one(client: GraspClient) -> None:
        try:
            start.wait(30)
            results.append(client.detect(rgb, depth, k, top_k=3))
        except Exception as err:  # noqa: BLE001 - surfaced by the assert below
            errors.append(err)

    threads = [threading.Thread(target=one, args=(c,)) for c in clients]
    for t in threads:
        t.start()
    for t in threads:
        t.join(60)
    for client in clients:
        client.close()
    assert not errors and len(results) == 4
    frames = server.metric("e3grasp_batch_size_sum") - before_frames
    batches = server.metric("e3grasp_batch_size_count") - before_batches
    assert frames == 4
    assert batches < frames  # at least one network call held more than one frame
    assert any(r.timings.get("batch_size", 1) > 1 for r in results)


def test_openapi_and_docs(server: Served):
    spec = httpx.get(f"{server.url}/openapi.json").json()
    assert {"/v1/grasps", "/v1/model", "/livez", "/readyz", "/metrics"} <= set(spec["paths"])
    body = spec["paths"]["/v1/grasps"]["post"]["requestBody"]["content"]
    assert {"multipart/form-data", "application/octet-stream", "application/json"} <= set(body)
    assert httpx.get(f"{server.url}/docs").status_code == 200
