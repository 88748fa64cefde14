"""Scale-out on one host: docker/compose.scale.yaml, N replicas of the image behind nginx (docker/lb).

Runs under ``make test-image`` (``E3GRASP_TEST_IMAGE`` and ``E3GRASP_LB_IMAGE`` set by scripts/image.sh),
skipped otherwise. Through the load balancer, with the real clients (REST and gRPC, half each) at
concurrency 16 on the bundled sample:

1. one replica, then two (``--scale e3grasp=2``, LB restarted to read the new address): throughput of
   each, and how the requests spread over the replicas (each replica's own ``/metrics``);
2. one replica killed (SIGKILL) mid-load: only the requests in flight on it fail, and the clients'
   retries (RetryPolicy) recover every one of them.

The numbers land in tests/artifacts/image_scale.json and as junit properties.
"""

from __future__ import annotations

import json
import os
import socket
import subprocess
import threading
import time
from collections.abc import Iterator
from dataclasses import dataclass, field
from typing import Any

import pytest

from tests.deploy.test_image import DOCKER, IMAGE, REPO, sample_frame

LB_IMAGE = os.environ.get("E3GRASP_LB_IMAGE", "")
COMPOSE = REPO / "docker" / "compose.scale.yaml"
ARTIFACT = REPO / "tests" / "artifacts" / "image_scale.json"
CONCURRENCY = 16
LOAD_S = float(os.environ.get("E3GRASP_SCALE_LOAD_S", "10"))
TOP_K = 10
DETECT_ROUTES = ('route="/v1/grasps"', 'route="Detect"')  # e3grasp_requests_total labels of a detect

pytestmark = pytest.mark.skipif(
    not (IMAGE and LB_IMAGE),
    reason="scale-out tests run under `make test-image` (E3GRASP_TEST_IMAGE, E3GRASP_LB_IMAGE)",
)

RESULTS: dict[str, Any] = {}


def record(key: str, value: Any, record_testsuite_property: Any) -> None:
    RESULTS[key] = value
    record_testsuite_property(key, value)
    ARTIFACT.parent.mkdir(parents=True, exist_ok=True)
    ARTIFACT.write_text(json.dumps(RESULTS, indent=2) + "\n")


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


@dataclass
class Stack:
    project: str
    env: dict[str, str]
    rest: str
    grpc: str

    def compose(self, *args: str, timeout: float = 300) -> str:
        cmd = ["docker-compose", "-f", str(COMPOSE), "-p", self.project, *args]
        proc = subprocess.run(cmd, capture_output=True, text=True, env=self.env, timeout=timeout)
        assert proc.returncode == 0, f"{' '.join(cmd)}:\n{proc.stdout}\n{proc.stderr}"
        return proc.stdout

    def replicas(self) -> dict[str, str]:
        """Running replica container id -> its address on the compose network."""
        ids = self.compose("ps", "-q", "e3grasp").split()
        out = {}
        for cid in ids:
            fmt = "{{.State.Running}} {{range .NetworkSettings.Networks}}{{.IPAddress}}{{end}}"
            running, _, ip = subprocess.run([DOCKER, "inspect", "-f", fmt, cid], capture_output=True, text=True,
                                            check=True).stdout.strip().partition(" ")  # fmt: skip
            if running == "true":
                out[cid] = ip
        return out

    def wait_ready(self, timeout_s: float = 240) -> None:
        from e3grasp_client import GraspClient, GraspGrpcClient

        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            try:
                with GraspClient(self.rest, timeout_s=5) as rest, GraspGrpcClient(self.grpc, timeout_s=5) as grpc:
                    if rest.is_ready() and grpc.is_ready():
                        return
            except Exception:  # the LB may not listen yet
                pass
            time.sleep(0.5)
        pytest.fail("load balancer not ready")


def detect_count(ip: str) -> float:
    """Detect requests a replica has answered, from its /metrics (REST + gRPC, every status)."""
    import httpx

    text = httpx.get(f"http://{ip}:8000/metrics", timeout=10).text
    total = 0.0
    for line in text.splitlines():
        if line.startswith("e3grasp_requests_total{") and any(r in line for r in DETECT_ROUTES):
            total += float(line.rsplit(" ", 1)[1])
    return total


class CountingRetry:
    """A RetryPolicy that counts the retries it grants (one per failed attempt that is retried)."""

    def __init__(self) -> None:
        from e3grasp_client import RetryPolicy

        self.policy = RetryPolicy(max_attempts=6, backoff_s=0.1, max_backoff_s=1.0)
        self.retries = 0
        self._lock = threading.Lock()

    def __getattr__(self, name: str) -> Any:
        return getattr(self.policy, name)

    def delay(self, attempt: int, retry_after_s: float | None) -> float:
        with self._lock:
            self.retries += 1
        return self.policy.delay(attempt, retry_after_s)


@dataclass
class LoadResult:
    ok: int = 0
    failed: list[str] = field(default_factory=list)
    latencies_ms: list[float] = field(default_factory=list)
    seconds: float = 0.0


def run_load(stack: Stack, seconds: float, retry: CountingRetry | None = None) -> LoadResult:
    """CONCURRENCY workers (even: REST, odd: gRPC), each sending the sample back to back for ``seconds``."""
    from e3grasp_client import GraspClient, GraspGrpcClient, RetryPolicy

    rgb, depth, k, scale = sample_frame()
    result = LoadResult()
    lock = threading.Lock()
    policy: Any = retry or RetryPolicy(max_attempts=1)
    started = time.monotonic()
    deadline = started + seconds

    def worker(i: int) -> None:
        client: Any = (GraspClient(stack.rest, timeout_s=60, retry=policy) if i % 2 == 0
                       else GraspGrpcClient(stack.grpc, timeout_s=60, retry=policy))  # fmt: skip
        with client:
            while time.monotonic() < deadline:
                t0 = time.perf_counter()
                try:
                    client.detect(rgb, depth, k, depth_scale=scale, top_k=TOP_K)
                except Exception as err:  # recorded; the test decides
                    with lock:
                        result.failed.append(f"{type(err).__name__}: {err}"[:200])
                    continue
                with lock:
                    result.ok += 1
                    result.latencies_ms.append((time.perf_counter() - t0) * 1000)

    threads = [threading.Thread(target=worker, args=(i,)) for i in range(CONCURRENCY)]
    for thread in threads:
        thread.start()
    for thread in threads:
        thread.join(seconds + 120)
    result.seconds = time.monotonic() - started
    return result


def summary(load: LoadResult, before: dict[str, float], after: dict[str, float]) -> dict[str, Any]:
    import numpy as np

    lat = np.asarray(load.latencies_ms) if load.latencies_ms else np.zeros(1)
    return {
        "ok": load.ok,
        "failed": len(load.failed),
        "seconds": round(load.seconds, 1),
        "throughput_rps": round(load.ok / load.seconds, 2),
        "p50_ms": round(float(np.percentile(lat, 50)), 1),
        "p99_ms": round(float(np.percentile(lat, 99)), 1),
        "per_replica": sorted(int(after[c] - before.get(c, 0)) for c in after),
    }


@pytest.fixture(scope="module")
def stack() -> Iterator[Stack]:
    http, grpc = free_port(), free_port()
    env = {**os.environ, "E3GRASP_IMAGE": IMAGE, "E3GRASP_LB_IMAGE": LB_IMAGE,
           "E3GRASP_LB_HTTP_PORT": str(http), "E3GRASP_LB_GRPC_PORT": str(grpc)}  # fmt: skip
    s = Stack(f"e3grasp-scale-{os.getpid()}", env, f"http://127.0.0.1:{http}", f"127.0.0.1:{grpc}")
    try:
        started = time.monotonic()
        s.compose("up", "-d", "--no-build", "--scale", "e3grasp=1")  # waits for the replica's HEALTHCHECK
        s.wait_ready()
        RESULTS["stack_up_s"] = round(time.monotonic() - started, 1)
        yield s
    finally:
        logs = subprocess.run(["docker-compose", "-f", str(COMPOSE), "-p", s.project, "logs", "--no-color"],
                              capture_output=True, text=True, env=env)  # fmt: skip
        (ARTIFACT.parent / "image_scale.log").write_text(logs.stdout[-200_000:])
        subprocess.run(["docker-compose", "-f", str(COMPOSE), "-p", s.project, "down", "-t", "5"],
                       capture_output=True, env=env, timeout=120)  # fmt: skip


def test_one_then_two_replicas_share_the_load(stack: Stack, record_testsuite_property: Any) -> None:
    replicas = stack.replicas()
    assert len(replicas) == 1
    before = {c: detect_count(ip) for c, ip in replicas.items()}
    one = run_load(stack, LOAD_S)
    one_summary = summary(one, before, {c: detect_count(ip) for c, ip in replicas.items()})
    record("one_replica", one_summary, record_testsuite_property)

    stack.compose("up", "-d", "--no-build", "--scale", "e3grasp=2")
    stack.compose("restart", "lb")  # nginx resolves the replicas' addresses at start-up
    stack.wait_ready()
    replicas = stack.replicas()
    assert len(replicas) == 2
    before = {c: detect_count(ip) for c, ip in replicas.items()}
    two = run_load(stack, LOAD_S)
    two_summary = summary(two, before, {c: detect_count(ip) for c, ip in replicas.items()})
    record("two_replicas", two_summary, record_testsuite_property)
    record("speedup_2_vs_1", round(two_summary["throughput_rps"] / one_summary["throughput_rps"], 2),
           record_testsuite_property)  # fmt: skip

    assert not one.failed and not two.failed, (one.failed + two.failed)[:5]
    served = two_summary["per_replica"]
    assert len(served) == 2 and min(served) >= 0.25 * sum(served), served  # both replicas take real work


def test_killing_a_replica_loses_only_its_in_flight_requests(stack: Stack, record_testsuite_property: Any) -> None:
    replicas = stack.replicas()
    assert len(replicas) == 2, "runs after the two-replica test"
    victim, victim_ip = sorted(replicas.items())[0]
    retry = CountingRetry()
    outcome: dict[str, Any] = {}

    def kill_later() -> None:
        time.sleep(LOAD_S / 3)
        import httpx

        metrics = httpx.get(f"http://{victim_ip}:8000/metrics", timeout=5).text
        outcome["inflight_on_victim"] = next(
            float(line.split()[-1]) for line in metrics.splitlines() if line.startswith("e3grasp_inflight")
        )
        subprocess.run([DOCKER, "kill", victim], check=True, capture_output=True)
        outcome["killed_at_s"] = round(LOAD_S / 3, 1)

    killer = threading.Thread(target=kill_later)
    killer.start()
    load = run_load(stack, LOAD_S, retry)
    killer.join()
    record(
        "replica_killed",
        {"ok": load.ok, "failed_after_retries": len(load.failed), "retries": retry.retries, **outcome,
         "replicas_left": len(stack.replicas())},
        record_testsuite_property,
    )  # fmt: skip
    assert not load.failed, load.failed[:5]  # every request answered in the end
    # the retries cover the requests in flight on the killed replica (plus connections that broke with it)
    assert retry.retries >= 1
    assert retry.retries <= outcome["inflight_on_victim"] + CONCURRENCY
