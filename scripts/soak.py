"""Soak / load run against a real ``e3grasp serve`` on loopback; prints one JSON report.

Starts the service (random-init tiny network at 160x96 unless told otherwise), sends ``--requests``
detect calls at ``--concurrency`` through the real clients, alternating REST (raw body) and gRPC
(unary), and reports requests sent / succeeded / rejected (503, RESOURCE_EXHAUSTED: the server said
"not now") / failed (anything else, by kind), p50 / p90 / p99 latency, and the server's RSS before and
after. ``tests/deploy/test_reliability.py`` imports these helpers for its CI-sized runs.

    .venv/bin/python scripts/soak.py --requests 3000 --concurrency 32          # the long run
    .venv/bin/python scripts/soak.py --url http://host:8000 --target host:50051  # an already running server
"""

from __future__ import annotations

import argparse
import json
import signal
import socket
import subprocess
import sys
import threading
import time
from collections import Counter
from collections.abc import Sequence
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path
from typing import IO, Any

import httpx
import numpy as np

REPO = Path(__file__).resolve().parents[1]
if str(REPO) not in sys.path:  # run as a script from anywhere
    sys.path.insert(0, str(REPO))

from e3grasp_client import (  # noqa: E402 - after the path fix above
    GraspClient,
    GraspGrpcClient,
    Overloaded,
    RetryPolicy,
)

NO_RETRY = RetryPolicy(max_attempts=1)
START_TIMEOUT_S = 240.0


def free_port() -> int:
    """A currently free loopback TCP port."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def rss_mb(pid: int) -> float:
    """Resident set size of a process in MiB (Linux /proc)."""
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1]) / 1024.0
    raise RuntimeError(f"no VmRSS for pid {pid}")


@dataclass
class ServerProcess:
    """A running ``e3grasp serve`` child process on loopback ports."""

    proc: subprocess.Popen
    http_port: int
    grpc_port: int
    log: IO[str]

    @property
    def url(self) -> str:
        return f"http://127.0.0.1:{self.http_port}"

    @property
    def target(self) -> str:
        return f"127.0.0.1:{self.grpc_port}"

    def log_tail(self, chars: int = 4000) -> str:
        self.log.flush()
        return Path(self.log.name).read_text()[-chars:]

    def wait_ready(self, timeout_s: float = START_TIMEOUT_S) -> ServerProcess:
        """Block until ``/readyz`` answers 200; raises with the server log if it exits or times out."""
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            if self.proc.poll() is not None:
                raise RuntimeError(f"e3grasp serve exited with {self.proc.returncode}:\n{self.log_tail()}")
            try:
                if httpx.get(f"{self.url}/readyz", timeout=2.0).status_code == 200:
                    return self
            except httpx.TransportError:
                pass
            time.sleep(0.2)
        raise RuntimeError(f"e3grasp serve not ready after {timeout_s} s:\n{self.log_tail()}")

    def rss_mb(self) -> float:
        return rss_mb(self.proc.pid)

    def metric(self, name: str) -> float:
        """Sum of every sample of one metric on ``/metrics`` (all label sets)."""
        from prometheus_client.parser import text_string_to_metric_families

        text = httpx.get(f"{self.url}/metrics", timeout=5.0).text
        return sum(s.value for fam in text_string_to_metric_families(text) for s in fam.samples if s.name == name)

    def terminate(self, timeout_s: float = 60.0) -> int:
        """SIGTERM, wait for the drain; SIGKILL only if it overruns. Returns the exit code."""
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGTERM)
            try:
                self.proc.wait(timeout=timeout_s)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait()
        self.log.close()
        return self.proc.returncode


def launch_server(log_path: Path, *flags: str, size: str = "160x96", variant: str = "tiny") -> ServerProcess:
    """Start ``e3grasp serve --random-init`` on free loopback ports (returns without waiting for ready)."""
    http_port, grpc_port = free_port(), free_port()
    cmd = [sys.executable, "-m", "e3grasp.cli", "serve", "--random-init", "--variant", variant, "--input-size", size]
    cmd += ["--host", "127.0.0.1", "--http-port", str(http_port), "--grpc-port", str(grpc_port)]
    cmd += ["--num-threads", "1", *flags]
    log = log_path.open("w")
    proc = subprocess.Popen(cmd, cwd=REPO, stdout=log, stderr=subprocess.STDOUT)
    return ServerProcess(proc, http_port, grpc_port, log)


def load_frame(width: int = 160, height: int = 96, seed: int = 0) -> tuple[np.ndarray, np.ndarray, dict[str, float]]:
    """A small tabletop frame: table at 0.7 m with two boxes; (rgb uint8, depth uint16 mm, intrinsics)."""
    rng = np.random.default_rng(seed)
    depth = np.full((height, width), 700, np.uint16)
    rgb = rng.integers(60, 120, (height, width, 3), dtype=np.uint8)
    depth[height // 4 : height // 2, width // 4 : width // 2] = 630
    rgb[height // 4 : height // 2, width // 4 : width // 2] = (200, 40, 40)
    depth[height // 2 : 3 * height // 4, width // 2 : 3 * width // 4] = 650
    f = 0.9 * width
    return rgb, depth, {"fx": f, "fy": f, "cx": width / 2 - 0.5, "cy": height / 2 - 0.5}


Frame = tuple[np.ndarray, np.ndarray, dict[str, float]]


def raw_rest_request(frame: Frame | None = None) -> tuple[bytes, dict[str, str]]:
    """(body, headers) of a raw ``POST /v1/grasps`` (JSON header + raw RGB + raw uint16 depth), built by hand."""
    rgb, depth, k = frame or load_frame()
    meta = {"intrinsics": k, "depth_scale": 0.001, "height": rgb.shape[0], "width": rgb.shape[1],
            "rgb_encoding": "raw", "depth_encoding": "raw", "depth_dtype": "uint16"}  # fmt: skip
    header = json.dumps(meta).encode()
    headers = {"Content-Type": "application/octet-stream", "X-Header-Length": str(len(header))}
    return header + rgb.tobytes() + depth.astype("<u2").tobytes(), headers


@dataclass
class LoadReport:
    """What one load run saw, client side."""

    sent: int = 0
    succeeded: int = 0
    rejected: int = 0
    failed: int = 0
    failures: Counter = field(default_factory=Counter)
    by_transport: dict[str, Counter] = field(default_factory=dict)
    latencies_ms: list[float] = field(default_factory=list)
    events: list[tuple[float, str, str]] = field(default_factory=list)  # (monotonic start, transport, outcome)
    wall_s: float = 0.0

    def percentile(self, q: float) -> float:
        if not self.latencies_ms:
            return float("nan")
        ordered = sorted(self.latencies_ms)
        return ordered[min(len(ordered) - 1, int(round(q / 100 * (len(ordered) - 1))))]

    def as_dict(self) -> dict[str, Any]:
        return {
            "sent": self.sent,
            "succeeded": self.succeeded,
            "rejected": self.rejected,
            "failed": self.failed,
            "failures": dict(self.failures),
            "by_transport": {k: dict(v) for k, v in self.by_transport.items()},
            "latency_ms_p50": round(self.percentile(50), 1),
            "latency_ms_p90": round(self.percentile(90), 1),
            "latency_ms_p99": round(self.percentile(99), 1),
            "latency_ms_max": round(max(self.latencies_ms, default=float("nan")), 1),
            "wall_s": round(self.wall_s, 2),
            "throughput_rps": round(self.succeeded / self.wall_s, 1) if self.wall_s else 0.0,
        }


def run_load(
    url: str,
    target: str,
    requests: int,
    concurrency: int,
    *,
    transports: Sequence[str] = ("rest", "grpc"),
    timeout_s: float = 30.0,
    frame: tuple[np.ndarray, np.ndarray, dict[str, float]] | None = None,
    api_key: str | None = None,
) -> LoadReport:
    """Send ``requests`` detect calls with ``concurrency`` worker threads, round-robin over ``transports``.

    Each worker owns one REST and one gRPC client (no retries, so every rejection is counted). Only
    ``Overloaded`` counts as a rejection; every other error is a failure, keyed by its class name.
    """
    rgb, depth, k = frame or load_frame()
    report = LoadReport(by_transport={t: Counter() for t in transports})
    lock = threading.Lock()
    counter = iter(range(requests))
    headers = {"X-API-Key": api_key} if api_key else None

    def worker() -> None:
        rest = GraspClient(url, timeout_s=timeout_s, retry=NO_RETRY, headers=headers)
        grpc_client = GraspGrpcClient(target, timeout_s=timeout_s, retry=NO_RETRY)
        try:
            while True:
                with lock:
                    i = next(counter, None)
                if i is None:
                    return
                transport = transports[i % len(transports)]
                client = rest if transport == "rest" else grpc_client
                started = time.monotonic()
                outcome = "ok"
                try:
                    client.detect(rgb, depth, k, depth_scale=0.001, request_id=str(i), top_k=10)
                except Overloaded:
                    outcome = "rejected"
                except Exception as err:  # noqa: BLE001 - every other error kind is counted, not raised
                    outcome = f"failed:{type(err).__name__}"
                elapsed_ms = (time.monotonic() - started) * 1000.0
                with lock:
                    report.events.append((started, transport, outcome))
                    report.sent += 1
                    report.by_transport[transport][outcome.split(":")[0]] += 1
                    if outcome == "ok":
                        report.succeeded += 1
                        report.latencies_ms.append(elapsed_ms)
                    elif outcome == "rejected":
                        report.rejected += 1
                    else:
                        report.failed += 1
                        report.failures[f"{transport}:{outcome.split(':', 1)[1]}"] += 1
        finally:
            rest.close()
            grpc_client.close()

    started = time.perf_counter()
    with ThreadPoolExecutor(concurrency) as pool:
        for f in [pool.submit(worker) for _ in range(concurrency)]:
            f.result()
    report.wall_s = time.perf_counter() - started
    return report


def main(argv: Sequence[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--requests", type=int, default=3000)
    p.add_argument("--concurrency", type=int, default=32)
    p.add_argument("--warmup-requests", type=int, default=64, help="sent before the RSS 'before' reading")
    p.add_argument("--url", default=None, help="use a running server's REST URL (no server is started)")
    p.add_argument("--target", default=None, help="its gRPC host:port (with --url)")
    p.add_argument("--size", default="160x96", help="network input size of the started server")
    p.add_argument("--variant", default="tiny")
    p.add_argument("--backend", default=None, help="pass --backend to the started server (torch/onnx)")
    p.add_argument("--server-flag", action="append", default=[], help="extra flag for the started server")
    p.add_argument("--log", default="/tmp/e3grasp-soak-server.log")
    args = p.parse_args(list(argv) if argv is not None else None)

    server = None
    flags = ["--max-batch-size", "8", "--max-delay-ms", "5", "--max-queue-size", "64", *args.server_flag]
    if args.backend:
        flags += ["--backend", args.backend]
    if args.url:
        url, target = args.url, args.target or "127.0.0.1:50051"
    else:
        server = launch_server(Path(args.log), *flags, size=args.size, variant=args.variant).wait_ready()
        url, target = server.url, server.target
    try:
        width, height = (int(v) for v in args.size.split("x"))
        frame = load_frame(width, height)
        run_load(url, target, args.warmup_requests, min(args.concurrency, 8), frame=frame)
        rss_before = server.rss_mb() if server else None
        report = run_load(url, target, args.requests, args.concurrency, frame=frame)
        rss_after = server.rss_mb() if server else None
        out: dict[str, Any] = {"benchmark": "soak", "concurrency": args.concurrency, **report.as_dict()}
        if server is not None:
            out["server_rss_mb_before"] = round(rss_before, 1)
            out["server_rss_mb_after"] = round(rss_after, 1)
            out["server_rss_growth_mb"] = round(rss_after - rss_before, 1)
            out["server_batches"] = server.metric("e3grasp_batch_size_count")
            out["server_frames_computed"] = server.metric("e3grasp_batch_size_sum")
        if server is not None:
            out["server_exit_code"] = server.terminate()
        print(json.dumps(out, indent=2))  # noqa: T201 - the script's output
        return 0 if report.failed == 0 else 1
    finally:
        if server is not None and server.proc.poll() is None:
            server.terminate()


if __name__ == "__main__":
    sys.exit(main())
