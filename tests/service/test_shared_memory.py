"""Same-host shared memory against a real server (``--shared-memory``): lifecycle, parity, every refusal."""

from __future__ import annotations

import os
from collections.abc import Iterator
from multiprocessing import shared_memory
from pathlib import Path

import grpc
import httpx
import numpy as np
import pytest
from conftest import Served
from e3grasp_client import GraspClient
from e3grasp_client._proto import grasp_pb2 as pb
from e3grasp_client._proto import grasp_pb2_grpc as pb_grpc

SHM_DIR = Path("/dev/shm")


@pytest.fixture
def region(scene) -> Iterator[shared_memory.SharedMemory]:
    """A region holding the scene's RGB then its depth, unlinked afterwards."""
    rgb, depth, _ = scene
    memory = shared_memory.SharedMemory(create=True, size=rgb.nbytes + depth.nbytes)
    memory.buf[: rgb.nbytes] = rgb.tobytes()
    memory.buf[rgb.nbytes : rgb.nbytes + depth.nbytes] = depth.tobytes()
    yield memory
    memory.close()
    try:
        memory.unlink()
    except FileNotFoundError:
        pass


def _name(memory: shared_memory.SharedMemory) -> str:
    return memory.name.lstrip("/")


def _register(url: str, name: str, byte_size: int) -> httpx.Response:
    return httpx.post(f"{url}/v1/shared-memory/{name}/register", params={"byte_size": byte_size}, timeout=10)


def _shm_body(scene, name: str, **changes) -> dict:
    rgb, depth, intrinsics = scene
    body = {
        "intrinsics": intrinsics,
        "height": rgb.shape[0],
        "width": rgb.shape[1],
        "rgb_shm": {"region": name, "offset": 0, "byte_size": rgb.nbytes},
        "depth_shm": {"region": name, "offset": rgb.nbytes, "byte_size": depth.nbytes},
        "options": {"max_grasps": 10},
    }
    body.update(changes)
    return body


def _grpc_request(scene, name: str, **ref_changes) -> pb.DetectRequest:
    rgb, depth, k = scene
    rgb_ref = {"region": name, "offset": 0, "byte_size": rgb.nbytes, **ref_changes}
    return pb.DetectRequest(
        height=rgb.shape[0],
        width=rgb.shape[1],
        intrinsics=pb.CameraIntrinsics(**k),
        rgb_shm=pb.SharedMemoryRef(**rgb_ref),
        depth_shm=pb.SharedMemoryRef(region=name, offset=rgb.nbytes, byte_size=depth.nbytes),
        options=pb.DetectOptions(max_grasps=10),
    )


def _grasps_json(response: httpx.Response) -> list:
    assert response.status_code == 200, response.text
    return response.json()["grasps"]


def test_register_detect_unregister_matches_the_raw_path(server: Served, scene, region):
    rgb, depth, intrinsics = scene
    name = _name(region)
    status = _register(server.url, name, region.size)
    assert status.status_code == 200, status.text
    assert status.json() == {"enabled": True, "regions": [{"name": name, "byte_size": region.size, "requests": 0}]}

    via_shm = _grasps_json(httpx.post(f"{server.url}/v1/grasps", json=_shm_body(scene, name), timeout=60))
    with GraspClient(server.url) as client:
        inline = client.detect(rgb, depth, intrinsics, max_grasps=10).grasps
    assert len(via_shm) == len(inline) > 0
    np.testing.assert_allclose([g["position"] for g in via_shm], inline.translations, atol=1e-6)
    np.testing.assert_allclose([g["score"] for g in via_shm], inline.scores, atol=1e-6)

    with grpc.insecure_channel(server.target) as channel:
        stub = pb_grpc.GraspDetectionStub(channel)
        reply = stub.Detect(_grpc_request(scene, name), timeout=60)
        listed = stub.GetSharedMemoryStatus(pb.SharedMemoryStatusRequest(name=name), timeout=10)
    np.testing.assert_allclose([(g.position.x, g.position.y, g.position.z) for g in reply.grasps],
                               inline.translations, atol=1e-5)  # fmt: skip
    assert listed.enabled and listed.regions[0].requests == 2  # the REST and the gRPC request

    gone = httpx.post(f"{server.url}/v1/shared-memory/{name}/unregister", timeout=10)
    assert gone.status_code == 200 and gone.json()["regions"][0]["name"] == name
    assert httpx.get(f"{server.url}/v1/shared-memory", timeout=10).json()["regions"] == []
    after = httpx.post(f"{server.url}/v1/grasps", json=_shm_body(scene, name), timeout=60)
    assert after.status_code == 422 and after.json()["error"]["field"] == "rgb_shm.region"


@pytest.mark.parametrize(
    ("change", "field"),
    [
        ({"rgb_shm": {"region": "e3grasp_no_such_region", "offset": 0, "byte_size": 230400}}, "rgb_shm.region"),
        ({"rgb_shm": {"region": "{name}", "offset": 200000, "byte_size": 230400}}, "rgb_shm.offset"),
        ({"rgb_shm": {"region": "{name}", "offset": 0, "byte_size": 1000}}, "rgb_shm.byte_size"),
        ({"depth_dtype": "float32"}, "depth_shm.byte_size"),  # the uint16 bytes read as the wrong dtype
        ({"height": None}, "height"),
        ({"rgb_encoding": "png"}, "rgb_encoding"),
        ({"rgb": "AAAA"}, "rgb_shm"),  # bytes and a reference at once
        ({"rgb_shm": {"region": "{name}", "offset": -1, "byte_size": 230400}}, "rgb_shm.offset"),
    ],
)
def test_every_bad_reference_is_422_naming_the_field(server: Served, scene, region, change, field):
    name = _name(region)
    assert _register(server.url, name, region.size).status_code == 200
    change = {k: ({**v, "region": v["region"].format(name=name)} if isinstance(v, dict) else v)
              for k, v in change.items()}  # fmt: skip
    response = httpx.post(f"{server.url}/v1/grasps", json=_shm_body(scene, name, **change), timeout=60)
    assert response.status_code == 422, response.text
    assert response.json()["error"]["field"] == field


def test_grpc_bad_references_are_invalid_argument_naming_the_field(server: Served, scene, region):
    name = _name(region)
    with grpc.insecure_channel(server.target) as channel:
        stub = pb_grpc.GraspDetectionStub(channel)
        stub.RegisterSharedMemory(pb.RegisterSharedMemoryRequest(name=name, byte_size=region.size), timeout=10)
        for changes, field in (({"offset": region.size}, "rgb_shm.offset"), ({"region": "nope"}, "rgb_shm.region"),
                               ({"byte_size": 7}, "rgb_shm.byte_size")):  # fmt: skip
            with pytest.raises(grpc.RpcError) as err:
                stub.Detect(_grpc_request(scene, name, **changes), timeout=30)
            assert err.value.code() == grpc.StatusCode.INVALID_ARGUMENT
            assert dict(err.value.trailing_metadata())["e3grasp-field"] == field
        with pytest.raises(grpc.RpcError) as err:
            stub.UnregisterSharedMemory(pb.UnregisterSharedMemoryRequest(name="never_registered"), timeout=10)
        assert err.value.code() == grpc.StatusCode.NOT_FOUND


def test_a_region_removed_after_registering_is_refused_clearly(server: Served, scene, region):
    name = _name(region)
    assert _register(server.url, name, region.size).status_code == 200
    region.unlink()
    response = httpx.post(f"{server.url}/v1/grasps", json=_shm_body(scene, name), timeout=60)
    assert response.status_code == 422
    assert response.json()["error"]["field"] == "rgb_shm.region" and "removed" in response.json()["error"]["message"]
    assert name not in [r["name"] for r in httpx.get(f"{server.url}/v1/shared-memory", timeout=10).json()["regions"]]


def test_register_refuses_what_is_not_this_users_region(server: Served, tmp_path, region):
    missing = _register(server.url, "e3grasp_does_not_exist", 100)
    assert missing.status_code == 404 and missing.json()["error"]["field"] == "name"
    assert _register(server.url, _name(region), region.size + 1).json()["error"]["field"] == "byte_size"
    for bad in ("..", "a%2Fb", ".hidden"):
        assert 400 <= _register(server.url, bad, 100).status_code < 500
    link = SHM_DIR / f"e3grasp_link_{os.getpid()}"
    target = tmp_path / "secret"
    target.write_bytes(b"x" * 4096)
    link.symlink_to(target)
    try:
        refused = _register(server.url, link.name, 100)
        assert refused.status_code == 422 and refused.json()["error"]["field"] == "name"
    finally:
        link.unlink()
    if os.geteuid() == 0:  # only root can hand a region to another user; CI runs as root
        other = SHM_DIR / f"e3grasp_other_{os.getpid()}"
        other.write_bytes(b"\0" * 4096)
        os.chown(other, 65534, 65534)
        try:
            refused = _register(server.url, other.name, 100)
            assert refused.status_code == 422 and "another user" in refused.json()["error"]["message"]
        finally:
            other.unlink()


def test_disabled_unless_the_server_asks_for_it(plain_server: Served, scene, region):
    response = _register(plain_server.url, _name(region), region.size)
    assert response.status_code == 422 and "--shared-memory" in response.json()["error"]["message"]
    status = httpx.get(f"{plain_server.url}/v1/shared-memory", timeout=10).json()
    assert status == {"enabled": False, "regions": []}
    detect = httpx.post(f"{plain_server.url}/v1/grasps", json=_shm_body(scene, _name(region)), timeout=60)
    assert detect.status_code == 422 and detect.json()["error"]["field"] == "rgb_shm"
