"""The CPU image, built and run for real: ``make test-image`` (scripts/image.sh) builds docker/Dockerfile
and runs this file with ``E3GRASP_TEST_IMAGE`` set; under plain ``make test`` it is skipped.

One container, started the way compose and the Kubernetes manifests run it (read-only root file
system plus a /tmp tmpfs, every capability dropped, no-new-privileges), with its ports published on
loopback only. Through the real client: cold start to ``/readyz``, the model id, a REST detect and a
gRPC stream of the bundled sample (the same grasps as the in-process detector), the HEALTHCHECK turning
``healthy``, a non-root server under tini as PID 1, and last ``docker stop`` during a burst of requests:
every request in flight is answered, the exit code is 0 and the stop takes less than the grace period.
Numbers land in tests/artifacts/image_checks.json and as junit properties.
"""

from __future__ import annotations

import hashlib
import json
import os
import subprocess
import threading
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest

REPO = Path(__file__).resolve().parents[2]
IMAGE = os.environ.get("E3GRASP_TEST_IMAGE", "")
DOCKER = os.environ.get("E3GRASP_DOCKER", "docker")
SAMPLE = REPO / "samples" / "scene_0000"
ARTIFACT = REPO / "tests" / "artifacts" / "image_checks.json"
SIZE_TARGET_BYTES = 1.2e9  # issue 17: CPU image <= 1.2 GB
STOP_GRACE_S = 40  # compose's stop_grace_period; the image drains for E3GRASP_DRAIN_TIMEOUT_S = 30
TOP_K = 10

pytestmark = pytest.mark.skipif(not IMAGE, reason="image tests run under `make test-image` (E3GRASP_TEST_IMAGE)")

RESULTS: dict[str, Any] = {}


def docker(*args: str, check: bool = True, timeout: float = 120) -> subprocess.CompletedProcess[str]:
    return subprocess.run([DOCKER, *args], capture_output=True, text=True, check=check, timeout=timeout)


def inspect(name: str, template: str) -> str:
    return docker("inspect", "-f", template, name).stdout.strip()


def record(key: str, value: Any, record_testsuite_property: Any) -> None:
    RESULTS[key] = value
    record_testsuite_property(key, value)
    ARTIFACT.parent.mkdir(parents=True, exist_ok=True)
    ARTIFACT.write_text(json.dumps(RESULTS, indent=2) + "\n")


def sample_frame() -> tuple[np.ndarray, np.ndarray, dict[str, float], float]:
    import cv2

    k = json.loads((SAMPLE / "intrinsics.json").read_text())
    rgb = cv2.cvtColor(cv2.imread(str(SAMPLE / "rgb.png"), cv2.IMREAD_COLOR), cv2.COLOR_BGR2RGB)
    depth = cv2.imread(str(SAMPLE / "depth.png"), cv2.IMREAD_UNCHANGED)
    return rgb, depth, {key: float(k[key]) for key in ("fx", "fy", "cx", "cy")}, float(k.get("depth_scale", 0.001))


# The in-process detector, run inside the container (the image's own code, weights and sample copy), so
# the comparison holds whatever state the host's tree is in.
REFERENCE = f"""
import hashlib, json, os, pathlib, torch, e3grasp
from model.cli_detect import read_depth, read_intrinsics, read_rgb
from model.detector import GraspDetector
from model.precision import apply_precision
from model.types import DetectOptions
torch.set_num_threads(1)
sample = pathlib.Path(e3grasp.__file__).parent / "samples" / "scene_0000"
k = read_intrinsics(sample / "intrinsics.json")
# the server's default precision, with the graphs the image exported at build time (E3GRASP_ONNX_DIR)
detector = apply_precision(GraspDetector.from_weights(), "auto", cache_dir=os.environ.get("E3GRASP_ONNX_DIR"))
result = detector.detect(read_rgb(sample / "rgb.png"), read_depth(sample / "depth.png"), k,
                         k.get("depth_scale", 0.001), DetectOptions(max_grasps={TOP_K}))
g = result.grasps
print(json.dumps({{"model_id": detector.model_id, "scores": g.scores.tolist(), "widths": g.widths.tolist(),
                  "translations": g.translations.tolist(),
                  "rgb_sha256": hashlib.sha256((sample / "rgb.png").read_bytes()).hexdigest()}}))
"""


@pytest.fixture(scope="module")
def container() -> Iterator[dict[str, Any]]:
    """The running container: name, REST URL, gRPC target and the seconds from `docker run` to /readyz."""
    import httpx

    name = f"e3grasp-test-{os.getpid()}"
    started = time.monotonic()
    docker(
        "run", "-d", "--name", name, "--read-only", "--tmpfs", "/tmp", "--cap-drop", "ALL",
        "--security-opt", "no-new-privileges", "--stop-timeout", str(STOP_GRACE_S),
        "-p", "127.0.0.1::8000", "-p", "127.0.0.1::50051", IMAGE, "--max-batch-size", "4",
    )  # fmt: skip
    try:
        http = docker("port", name, "8000/tcp").stdout.split()[0]
        grpc = docker("port", name, "50051/tcp").stdout.split()[0]
        url = f"http://{http}"
        ready_s = None
        while time.monotonic() - started < 300:
            try:
                if httpx.get(f"{url}/readyz", timeout=2).status_code == 200:
                    ready_s = time.monotonic() - started
                    break
            except httpx.HTTPError:
                pass
            if inspect(name, "{{.State.Running}}") != "true":
                break
            time.sleep(0.25)
        if ready_s is None:
            pytest.fail(f"container not ready:\n{docker('logs', name, check=False).stderr[-3000:]}")
        yield {"name": name, "url": url, "grpc": grpc, "ready_s": ready_s, "started": started}
    finally:
        logs = docker("logs", name, check=False)
        (ARTIFACT.parent / "image_container.log").write_text(logs.stdout + logs.stderr)
        docker("rm", "-f", name, check=False)


@pytest.fixture(scope="module")
def reference(container: dict) -> dict[str, Any]:
    """The bundled sample through the in-process detector (bundled weights), inside the container."""
    ref = json.loads(docker("exec", container["name"], "python", "-c", REFERENCE, timeout=300).stdout)
    assert ref["rgb_sha256"] == hashlib.sha256((SAMPLE / "rgb.png").read_bytes()).hexdigest()
    return ref


def assert_same_grasps(got: Any, want: dict[str, Any]) -> None:
    assert len(got) == len(want["scores"]) > 0
    for field in ("scores", "translations", "widths"):
        np.testing.assert_allclose(np.asarray(getattr(got, field)), np.asarray(want[field]), atol=1e-4, err_msg=field)


def test_image_size(record_testsuite_property: Any) -> None:
    size = int(inspect(IMAGE, "{{.Size}}"))
    record("image_size_bytes", size, record_testsuite_property)
    assert size <= SIZE_TARGET_BYTES, f"{size / 1e6:.0f} MB > {SIZE_TARGET_BYTES / 1e6:.0f} MB"


def test_ready_with_baked_in_weights_and_card(container: dict, reference: Any, record_testsuite_property: Any) -> None:
    from e3grasp_client import GraspClient

    record("cold_start_to_readyz_s", round(container["ready_s"], 1), record_testsuite_property)
    with GraspClient(container["url"]) as client:
        assert client.is_live() and client.is_ready()
        info = client.model_info()
    assert info["model_id"] == reference["model_id"]  # the bundled weights, not a random init
    assert info["card"], "model card missing from /v1/model"
    assert info["postprocess_kernels"] == "native", "the build stage did not compile model/native/kernels.c"
    files = docker(
        "exec", container["name"], "python", "-c",
        "from model.weights import DEFAULT_WEIGHTS as w; import pathlib; "
        "print(w.is_file(), (w.parent / 'model_card.json').is_file(), (w.parent / 'MODEL_CARD.md').is_file(), "
        "len(list(pathlib.Path('/opt/e3grasp/onnx').glob('*.onnx'))))",
    ).stdout.split()  # fmt: skip
    assert files[:3] == ["True", "True", "True"] and int(files[3]) >= 2, files


def test_rest_detect_matches_in_process(container: dict, reference: Any, record_testsuite_property: Any) -> None:
    from e3grasp_client import GraspClient

    rgb, depth, k, scale = sample_frame()
    with GraspClient(container["url"], timeout_s=60) as client:
        started = time.perf_counter()
        result = client.detect(rgb, depth, k, depth_scale=scale, top_k=TOP_K)
        latency_ms = (time.perf_counter() - started) * 1000
    assert_same_grasps(result.grasps, reference)
    record("rest_detect", {"grasps": len(result.grasps), "latency_ms": round(latency_ms, 1)}, record_testsuite_property)


def test_grpc_stream_matches_in_process(container: dict, reference: Any, record_testsuite_property: Any) -> None:
    from e3grasp_client import GraspGrpcClient

    rgb, depth, k, scale = sample_frame()

    def frames() -> Iterator[dict[str, Any]]:
        for i in range(3):
            yield {"rgb": rgb, "depth": depth, "intrinsics": k, "depth_scale": scale, "request_id": f"f{i}",
                   "options": {"top_k": TOP_K}}  # fmt: skip
            time.sleep(0.05)

    with GraspGrpcClient(container["grpc"], timeout_s=60) as client:
        results = list(client.stream(frames(), timeout_s=120))
    answered = [r for r in results if r.error is None]
    assert answered and results[-1].request_id == "f2"  # latest frame wins: the last is always processed
    for result in answered:
        assert_same_grasps(result.grasps, reference)
    record("grpc_stream", {"sent": 3, "answered": len(answered)}, record_testsuite_property)


def test_server_is_non_root_under_tini(container: dict) -> None:
    name = container["name"]
    assert inspect(name, "{{.Config.User}}") == "10001:10001"
    assert docker("exec", name, "id", "-u").stdout.strip() == "10001"
    assert docker("exec", name, "cat", "/proc/1/comm").stdout.strip() == "tini"
    server = docker("exec", name, "cat", "/proc/1/task/1/children").stdout.split()[0]  # tini's one child
    cmdline = docker("exec", name, "cat", f"/proc/{server}/cmdline").stdout.split("\0")
    assert "e3grasp" in cmdline[1] and cmdline[2] == "serve", cmdline  # [python, .../e3grasp, serve, ...]
    uid = docker("exec", name, "grep", "^Uid:", f"/proc/{server}/status").stdout.split()
    assert uid[1:3] == ["10001", "10001"], uid  # real and effective uid of the server process


def test_root_file_system_is_read_only(container: dict) -> None:
    name = container["name"]
    assert inspect(name, "{{.HostConfig.ReadonlyRootfs}}") == "true"
    write = docker("exec", name, "sh", "-c", "touch /opt/e3grasp/x", check=False)
    assert write.returncode != 0 and "Read-only file system" in write.stderr
    assert docker("exec", name, "sh", "-c", "touch /tmp/x && echo ok").stdout.strip() == "ok"


def test_healthcheck_turns_healthy(container: dict, record_testsuite_property: Any) -> None:
    name = container["name"]
    deadline = time.monotonic() + 150
    status = ""
    while time.monotonic() < deadline:
        status = inspect(name, "{{.State.Health.Status}}")
        if status in ("healthy", "unhealthy"):
            break
        time.sleep(1)
    log = json.loads(inspect(name, "{{json .State.Health.Log}}") or "[]")
    assert status == "healthy", log[-1:] if log else status
    record("healthy_after_s", round(time.monotonic() - container["started"], 1), record_testsuite_property)
    assert log[-1]["ExitCode"] == 0 and json.loads(log[-1]["Output"])["ready"] is True


def test_docker_stop_drains_in_flight_requests(container: dict, record_testsuite_property: Any) -> None:
    """SIGTERM (docker stop → tini → server) while 8 requests are in flight: all answered, exit 0."""
    import httpx
    from e3grasp_client import GraspClient, RetryPolicy

    rgb, depth, k, scale = sample_frame()
    outcomes: list[str] = []
    lock = threading.Lock()

    def one() -> None:
        with GraspClient(container["url"], timeout_s=60, retry=RetryPolicy(max_attempts=1)) as client:
            try:
                outcome = f"ok:{len(client.detect(rgb, depth, k, depth_scale=scale, top_k=TOP_K).grasps)}"
            except Exception as err:  # any failure is recorded, and fails the test below
                outcome = f"{type(err).__name__}: {err}"
        with lock:
            outcomes.append(outcome)

    threads = [threading.Thread(target=one) for _ in range(8)]
    for thread in threads:
        thread.start()
    inflight = 0.0
    deadline = time.monotonic() + 10
    while inflight < 1 and time.monotonic() < deadline:  # the burst has reached the server
        metrics = httpx.get(f"{container['url']}/metrics", timeout=5).text
        inflight = next(float(line.split()[-1]) for line in metrics.splitlines() if line.startswith("e3grasp_inflight"))
    stop_started = time.monotonic()
    docker("stop", "-t", str(STOP_GRACE_S), container["name"], timeout=STOP_GRACE_S + 30)
    stop_s = time.monotonic() - stop_started
    for thread in threads:
        thread.join(60)
    exit_code = int(inspect(container["name"], "{{.State.ExitCode}}"))
    record(
        "sigterm_drain",
        {"inflight_at_sigterm": inflight, "requests": len(threads),
         "answered": sum(o.startswith("ok:") for o in outcomes), "exit_code": exit_code, "stop_s": round(stop_s, 1),
         "grace_s": STOP_GRACE_S},
        record_testsuite_property,
    )  # fmt: skip
    assert inflight >= 1
    assert all(o.startswith("ok:") for o in outcomes) and len(outcomes) == len(threads), outcomes
    assert exit_code == 0 and stop_s < STOP_GRACE_S
