"""The clients' ``shared_memory=True`` against a real ``--shared-memory`` server: parity, cleanup, SIGTERM."""

from __future__ import annotations

import asyncio
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import httpx
import numpy as np
import pytest
from conftest import REPO, Served
from e3grasp_client import (
    AsyncGraspClient,
    AsyncGraspGrpcClient,
    GraspClient,
    GraspGrpcClient,
    InvalidRequest,
)

SHM_DIR = Path("/dev/shm")


def _ours() -> set[str]:
    return {p.name for p in SHM_DIR.glob("e3grasp_*")}


def _registered(server: Served) -> list[str]:
    return [r["name"] for r in httpx.get(f"{server.url}/v1/shared-memory", timeout=10).json()["regions"]]


@pytest.mark.parametrize("client_class", [GraspClient, GraspGrpcClient], ids=["rest", "grpc"])
def test_sync_clients_detect_through_shared_memory_like_the_raw_path(server: Served, scene, client_class):
    rgb, depth, k = scene
    address = server.url if client_class is GraspClient else server.target
    before = _ours()
    with client_class(address) as plain:
        expected = plain.detect(rgb, depth, k, max_grasps=10).grasps
    with client_class(address, shared_memory=True) as client:
        results = [client.detect(rgb, depth, k, max_grasps=10).grasps for _ in range(3)]
        name = client._shm_pool.region_name
        assert name is not None and name in _ours() and name in _registered(server)
        status = httpx.get(f"{server.url}/v1/shared-memory/{name}", timeout=10).json()["regions"][0]
        assert status["requests"] == 3  # every frame went through the region, none inline
    for grasps in results:
        np.testing.assert_allclose(grasps.translations, expected.translations, atol=1e-6)
        np.testing.assert_allclose(grasps.scores, expected.scores, atol=1e-6)
    assert name not in _registered(server) and _ours() == before  # unregistered and unlinked on close


def test_async_clients_share_memory_under_concurrency(server: Served, scene):
    rgb, depth, k = scene

    async def run() -> tuple[list, list, str | None, str | None]:
        async with (
            AsyncGraspClient(server.url, shared_memory=True) as rest,
            AsyncGraspGrpcClient(server.target, shared_memory=True) as grpc_client,
        ):
            calls = [c.detect(rgb, depth, k, max_grasps=5) for c in (rest, grpc_client) for _ in range(12)]
            results = await asyncio.gather(*calls)
            names = rest._shm_pool.region_name, grpc_client._shm_pool.region_name
        return [r.grasps for r in results[:12]], [r.grasps for r in results[12:]], *names

    with GraspClient(server.url) as plain:
        expected = plain.detect(rgb, depth, k, max_grasps=5).grasps
    rest_grasps, grpc_grasps, rest_name, grpc_name = asyncio.run(run())
    for grasps in rest_grasps + grpc_grasps:
        np.testing.assert_allclose(grasps.translations, expected.translations, atol=1e-5)
    assert rest_name and grpc_name and {rest_name, grpc_name}.isdisjoint(_ours() | set(_registered(server)))


def test_a_server_without_shared_memory_refuses_clearly_and_nothing_leaks(plain_server: Served, scene):
    rgb, depth, k = scene
    before = _ours()
    with GraspGrpcClient(plain_server.target, shared_memory=True) as client:
        with pytest.raises(InvalidRequest, match="--shared-memory"):
            client.detect(rgb, depth, k)
    assert _ours() == before


CHILD = """
import sys, time
import numpy as np
sys.path.insert(0, {tests!r})
from conftest import make_scene
from e3grasp_client import GraspGrpcClient
rgb, depth, k = make_scene()
client = GraspGrpcClient({target!r}, shared_memory=True)
client.detect(rgb, depth, k, max_grasps=1)
print(client._shm_pool.region_name, flush=True)
{ending}
"""


@pytest.mark.parametrize("ending", ["time.sleep(120)", "sys.exit(0)"], ids=["sigterm", "exit-without-close"])
def test_no_segment_is_left_after_sigterm_or_exit_without_close(server: Served, ending):
    code = textwrap.dedent(CHILD).format(tests=str(REPO / "tests" / "service"), target=server.target, ending=ending)
    child = subprocess.Popen([sys.executable, "-c", code], cwd=REPO, stdout=subprocess.PIPE, text=True)
    try:
        assert child.stdout is not None
        name = child.stdout.readline().strip()
        assert name.startswith("e3grasp_") and (SHM_DIR / name).exists()
        if ending.startswith("time.sleep"):
            child.send_signal(signal.SIGTERM)
        child.wait(timeout=60)
    finally:
        if child.poll() is None:
            child.kill()
    deadline = time.monotonic() + 20  # the resource tracker unlinks once it sees the process gone
    while (SHM_DIR / name).exists() and time.monotonic() < deadline:
        time.sleep(0.1)
    assert not (SHM_DIR / name).exists()
