"""The client examples run as scripts against the real ``e3grasp serve`` on loopback (REST and gRPC)."""

from __future__ import annotations

import importlib.util
import json
import os
import socket
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path
from types import ModuleType

import cv2
import httpx
import numpy as np
import pytest
from e3grasp_client import Grasps, quaternion_to_matrix

REPO = Path(__file__).resolve().parents[2]
EXAMPLES = REPO / "clients" / "python" / "examples"
REAL = REPO.parent / "shared" / "data" / "real" / "nvlabs_6dof_graspnet"

pytestmark = pytest.mark.real_data


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.fixture(scope="module")
def server(tmp_path_factory: pytest.TempPathFactory) -> Iterator[tuple[str, str]]:
    if not REAL.is_dir():
        pytest.fail(f"real sample frames not found at {REAL}")
    http_port, grpc_port = _free_port(), _free_port()
    log = (tmp_path_factory.mktemp("log") / "serve.log").open("w+")
    cmd = [sys.executable, "-m", "e3grasp.cli", "serve", "--random-init", "--input-size", "160x120"]
    cmd += ["--host", "127.0.0.1", "--http-port", str(http_port), "--grpc-port", str(grpc_port)]
    cmd += ["--max-batch-size", "1", "--num-threads", "1", "--log-level", "warning"]
    proc = subprocess.Popen(cmd, cwd=REPO, stdout=log, stderr=subprocess.STDOUT)
    url = f"http://127.0.0.1:{http_port}"
    deadline = time.monotonic() + 180  # torch import + warm-up on a busy 2-core machine
    try:
        while True:
            if proc.poll() is not None:
                log.seek(0)
                pytest.fail(f"e3grasp serve exited with {proc.returncode}:\n{log.read()[-3000:]}")
            try:
                if httpx.get(f"{url}/readyz", timeout=1.0).status_code == 200:
                    break
            except httpx.TransportError:
                pass
            if time.monotonic() > deadline:
                pytest.fail("e3grasp serve did not become ready in 180 s")
            time.sleep(0.3)
        yield url, f"127.0.0.1:{grpc_port}"
    finally:
        proc.terminate()
        try:
            proc.wait(timeout=30)
        except subprocess.TimeoutExpired:
            proc.kill()
        log.close()


def _run_example(name: str, *args: str) -> list[dict]:
    env = {**os.environ, "PYTHONPATH": str(EXAMPLES)}
    done = subprocess.run(
        [sys.executable, str(EXAMPLES / name), *args], capture_output=True, text=True, timeout=180, env=env
    )
    assert done.returncode == 0, done.stderr[-3000:]
    return [json.loads(line) for line in done.stdout.splitlines() if line.strip()]


def _load_example(name: str) -> ModuleType:
    sys.path.insert(0, str(EXAMPLES))
    try:
        spec = importlib.util.spec_from_file_location(name, EXAMPLES / f"{name}.py")
        module = importlib.util.module_from_spec(spec)
        spec.loader.exec_module(module)
    finally:
        sys.path.remove(str(EXAMPLES))
    return module


def test_robot_controller_prints_base_frame_pose_stamped(server: tuple[str, str]) -> None:
    url, _ = server
    lines = _run_example(
        "robot_controller.py", "--url", url, "--frames", str(REAL), "--cycles", "2",
        "--max-tilt-deg", "180", "--min-reach", "0", "--max-reach", "10", "--table-z", "-10",
    )  # fmt: skip
    assert [line["cycle"] for line in lines] == [0, 1]
    controller = _load_example("robot_controller")
    transform = controller.default_extrinsics()
    for line in lines:
        assert line["status"] == "ok", line
        pose = line["grasp_pose"]
        assert pose["header"]["frame_id"] == "base_link"
        p = pose["pose"]["position"]
        q = pose["pose"]["orientation"]
        position = np.array([p["x"], p["y"], p["z"]])
        quat = np.array([q["x"], q["y"], q["z"], q["w"]])
        assert abs(np.linalg.norm(quat) - 1.0) < 1e-9
        # The camera-frame grasp point and approach, moved with T_base_camera, are the printed pose.
        np.testing.assert_allclose(position, transform[:3, :3] @ line["camera_position"] + transform[:3, 3], atol=1e-9)
        tool_z = quaternion_to_matrix(quat[None])[0][:, 2]
        np.testing.assert_allclose(tool_z, transform[:3, :3] @ line["camera_approach"], atol=1e-6)
        pre = line["pre_grasp_pose"]["pose"]["position"]
        np.testing.assert_allclose(np.array([pre["x"], pre["y"], pre["z"]]), position - 0.10 * tool_z, atol=1e-9)


def test_reachability_keeps_top_down_grasps_in_reach() -> None:
    controller = _load_example("robot_controller")
    down = np.array([[0.0, 0.0, 1.0], [0.0, 1.0, 0.0], [-1.0, 0.0, 0.0]])  # approach = -z (base)
    sideways = np.eye(3)  # approach = +x
    grasps = Grasps(
        [0.9, 0.8, 0.7, 0.6], [0.05] * 4, [[0.5, 0, 0.1], [0.5, 0, 0.1], [2.0, 0, 0.1], [0.5, 0, -0.2]],
        [down, sideways, down, down],
    )  # fmt: skip
    mask = controller.reachable_mask(grasps, min_reach=0.15, max_reach=0.85, table_z=0.0, max_tilt_deg=60)
    assert mask.tolist() == [True, False, False, False]


def test_camera_stream_prints_per_frame_latency_over_grpc(server: tuple[str, str]) -> None:
    _, target = server
    lines = _run_example(
        "camera_stream.py", "--target", target, "--frames", str(REAL), "--max-frames", "3", "--fps", "4"
    )
    summary = lines[-1]["summary"]
    results = lines[:-1]
    assert summary["sent"] == 3 and summary["failed"] == 0
    assert summary["results"] + summary["dropped"] == 3 and summary["results"] >= 1
    assert len(results) == summary["results"]
    for line in results:
        assert line["latency_ms"] > 0 and line["grasps"] >= 0 and line["server_ms"] > 0
    assert [int(r["request_id"]) for r in results] == sorted(int(r["request_id"]) for r in results)


@pytest.mark.parametrize("transport", ["rest", "grpc"])
def test_async_controller_detects_every_camera_each_cycle(server: tuple[str, str], transport: str) -> None:
    url, target = server
    where = ["--url", url] if transport == "rest" else ["--grpc", target]
    lines = _run_example("async_controller.py", *where, "--frames", str(REAL), "--cameras", "3", "--cycles", "2")
    cameras = sorted(p.name for p in REAL.iterdir() if p.is_dir())[:3]
    assert [line["cycle"] for line in lines] == [0, 1]
    for line in lines:
        reports = line["cameras"]
        assert [r["camera"] for r in reports] == cameras
        assert all(r["status"] == "ok" and r["grasps"] >= 1 and r["server_ms"] > 0 for r in reports), reports
        assert line["best_camera"] == max(reports, key=lambda r: r["best_score"])["camera"]
        assert line["wall_ms"] > 0
    # The same frames each cycle: the same grasps.
    assert [r["best_position"] for r in lines[0]["cameras"]] == [r["best_position"] for r in lines[1]["cameras"]]


@pytest.mark.parametrize("transport", ["rest", "grpc"])
def test_client_detect_cli_writes_json_and_overlay(server: tuple[str, str], tmp_path: Path, transport: str) -> None:
    url, target = server
    frame = REAL / "mustard"
    where = ["--url", url] if transport == "rest" else ["--grpc", target]
    out_json, out_png = tmp_path / "grasps.json", tmp_path / "overlay.png"
    cmd = [sys.executable, "-m", "e3grasp_client.cli", "detect", *where, "--rgb", str(frame / "color.png")]
    cmd += ["--depth", str(frame / "depth.png"), "--intrinsics", str(frame / "intrinsics.json"), "--top-k", "5"]
    cmd += ["--no-collision-check", "--output", str(out_json), "--overlay", str(out_png)]
    done = subprocess.run(cmd, capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stderr[-3000:]
    grasps = json.loads(out_json.read_text())["grasps"]
    assert 1 <= len(grasps) <= 5
    drawn = cv2.imread(str(out_png), cv2.IMREAD_COLOR)
    source = cv2.imread(str(frame / "color.png"), cv2.IMREAD_COLOR)
    assert drawn.shape == source.shape and np.any(drawn != source)


def test_client_detect_cli_names_the_bad_field(server: tuple[str, str], tmp_path: Path) -> None:
    url, _ = server
    frame = REAL / "mustard"
    bad_k = tmp_path / "k.json"
    bad_k.write_text(json.dumps({"fx": 600, "fy": 600, "cx": 320}))
    cmd = [sys.executable, "-m", "e3grasp_client.cli", "detect", "--url", url, "--rgb", str(frame / "color.png")]
    cmd += ["--depth", str(frame / "depth.png"), "--intrinsics", str(bad_k)]
    done = subprocess.run(cmd, capture_output=True, text=True, timeout=60)
    assert done.returncode == 2 and "intrinsics.cy" in done.stderr
