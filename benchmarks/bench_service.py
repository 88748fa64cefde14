"""``e3grasp bench serve --json``: what the service adds on top of the detector, per transport path.

For one 1280x720 RGB-D frame (4.6 MB raw) it measures, on loopback against a real ``e3grasp serve``
subprocess:

* ``in_process``: ``GraspDetector.detect`` called directly (the baseline);
* ``rest_raw``, ``rest_multipart``, ``rest_json`` (base64), ``grpc_unary``, ``grpc_stream`` (one frame in
  flight): p50/p99 latency seen by the client, and the overhead = client latency minus the server's
  own compute time for that request (``timings.inference``), i.e. transport + framing + decode + queue;
  ``vs_in_process_ms_p50`` is the plain difference of medians. These run against a server with
  batching off (max batch 1), so no batching delay is counted as transport overhead.
* ``throughput``: requests/s at concurrency 1, 4 and 16 (gRPC unary, one client per thread) with
  batching on (``--max-batch-size``, ``--max-delay-ms``) and off, plus the mean batch size from /metrics.

Targets (issue 5): REST raw and multipart overhead <= 5 ms p50, gRPC <= 3 ms p50, batching never
lowers throughput. Prints one JSON object.
"""

from __future__ import annotations

import argparse
import json
import queue
import socket
import subprocess
import sys
import tempfile
import threading
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import httpx
import numpy as np
from e3grasp_client import GraspClient, GraspGrpcClient, RetryPolicy
from e3grasp_client._grpc import build_request
from e3grasp_client._result import DetectResult
from prometheus_client.parser import text_string_to_metric_families

from benchmarks.frames import tabletop_frame

REPO = Path(__file__).resolve().parents[1]


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _stats(values: list[float]) -> dict[str, float]:
    a = np.asarray(values)
    return {"p50": round(float(np.percentile(a, 50)), 3), "p99": round(float(np.percentile(a, 99)), 3)}


class ServeProcess:
    """``e3grasp serve`` in a subprocess on free loopback ports."""

    def __init__(self, args: argparse.Namespace, max_batch_size: int, max_delay_ms: float) -> None:
        self.http_port, self.grpc_port = _free_port(), _free_port()
        cmd = [sys.executable, "-m", "e3grasp.cli", "serve", "--host", "127.0.0.1"]
        cmd += ["--http-port", str(self.http_port), "--grpc-port", str(self.grpc_port)]
        cmd += ["--max-batch-size", str(max_batch_size), "--max-delay-ms", str(max_delay_ms)]
        cmd += ["--num-threads", str(args.threads), "--device", args.device, "--log-level", "warning"]
        cmd += ["--max-queue-size", "256", "--input-size", args.size]
        cmd += ["--weights", args.weights] if args.weights else ["--random-init", "--variant", args.variant]
        self.log = tempfile.TemporaryFile(mode="w+")
        self.proc = subprocess.Popen(cmd, cwd=REPO, stdout=self.log, stderr=subprocess.STDOUT)
        self.url = f"http://127.0.0.1:{self.http_port}"
        self.target = f"127.0.0.1:{self.grpc_port}"

    def wait_ready(self, timeout_s: float = 600) -> None:
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            if self.proc.poll() is not None:
                self.log.seek(0)
                raise RuntimeError(f"e3grasp serve exited with {self.proc.returncode}: {self.log.read()[-2000:]}")
            try:
                if httpx.get(f"{self.url}/readyz", timeout=2).status_code == 200:
                    return
            except httpx.TransportError:
                pass
            time.sleep(0.2)
        raise RuntimeError("e3grasp serve did not become ready")

    def batch_counters(self) -> tuple[float, float]:
        """(frames, batches) so far, from the batch-size histogram."""
        text = httpx.get(f"{self.url}/metrics", timeout=5).text
        values = {s.name: s.value for f in text_string_to_metric_families(text) for s in f.samples}
        return values.get("e3grasp_batch_size_sum", 0.0), values.get("e3grasp_batch_size_count", 0.0)

    def stop(self) -> None:
        self.proc.terminate()
        try:
            self.proc.wait(timeout=60)
        except subprocess.TimeoutExpired:
            self.proc.kill()
        self.log.close()


def _measure(call: Callable[[], DetectResult], runs: int, warmup: int) -> tuple[list[float], list[float]]:
    """Client latencies and per-request overheads (latency minus server compute), in ms."""
    for _ in range(warmup):
        call()
    latencies, overheads = [], []
    for _ in range(runs):
        started = time.perf_counter()
        result = call()
        ms = (time.perf_counter() - started) * 1000.0
        latencies.append(ms)
        overheads.append(ms - result.timings.get("inference", 0.0))
    return latencies, overheads


class PingPongStream:
    """One DetectStream where each frame is sent only after the previous answer came back."""

    def __init__(self, client: GraspGrpcClient, request: Any) -> None:
        self._outbox: queue.Queue = queue.Queue()
        self._request = request
        self._responses = client.stream(self._requests())

    def _requests(self) -> Iterator[Any]:
        while (item := self._outbox.get()) is not None:
            yield item

    def __call__(self) -> DetectResult:
        self._outbox.put(self._request)
        return next(self._responses)

    def close(self) -> None:
        self._outbox.put(None)
        for _ in self._responses:
            pass


def transport_paths(server: ServeProcess, frame: tuple, args: argparse.Namespace, baseline_p50: float) -> dict:
    rgb, depth, k = frame
    kwargs = {"top_k": 50}
    out: dict[str, Any] = {}
    no_retry = RetryPolicy(max_attempts=1)
    for transport in ("raw", "multipart", "json"):
        with GraspClient(server.url, transport=transport, timeout_s=120, retry=no_retry) as client:
            lat, over = _measure(lambda c=client: c.detect(rgb, depth, k, **kwargs), args.runs, args.warmup)
        out[f"rest_{transport}"] = (lat, over)
    with GraspGrpcClient(server.target, timeout_s=120, retry=no_retry) as client:
        request = build_request(rgb, depth, k, **kwargs)
        out["grpc_unary"] = _measure(lambda: client.detect_request(request), args.runs, args.warmup)
        stream = PingPongStream(client, request)
        out["grpc_stream"] = _measure(stream, args.runs, args.warmup)
        stream.close()
    report = {}
    for name, (lat, over) in out.items():
        s, o = _stats(lat), _stats(over)
        report[name] = {
            "latency_ms_p50": s["p50"],
            "latency_ms_p99": s["p99"],
            "overhead_ms_p50": o["p50"],
            "overhead_ms_p99": o["p99"],
            "vs_in_process_ms_p50": round(s["p50"] - baseline_p50, 3),
        }
    return report


def _run_level(server: ServeProcess, request: Any, concurrency: int, total: int) -> dict[str, Any]:
    """``total`` requests from ``concurrency`` threads (one channel each); rps, latency, mean batch size."""
    clients = [GraspGrpcClient(server.target, timeout_s=300) for _ in range(concurrency)]
    for c in clients:  # connect and warm each channel
        c.detect_request(request)
    tickets = iter(range(total))
    lock = threading.Lock()
    latencies: list[float] = []

    def worker(client: GraspGrpcClient) -> None:
        while True:
            with lock:
                if next(tickets, None) is None:
                    return
            t0 = time.perf_counter()
            client.detect_request(request)
            with lock:
                latencies.append((time.perf_counter() - t0) * 1000.0)

    frames0, batches0 = server.batch_counters()
    threads = [threading.Thread(target=worker, args=(c,)) for c in clients]
    started = time.perf_counter()
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    elapsed = time.perf_counter() - started
    frames1, batches1 = server.batch_counters()
    for c in clients:
        c.close()
    s = _stats(latencies)
    return {
        "requests": total,
        "rps": round(total / elapsed, 3),
        "latency_ms_p50": s["p50"],
        "latency_ms_p99": s["p99"],
        "mean_batch_size": round((frames1 - frames0) / max(batches1 - batches0, 1), 3),
    }


def throughput(server: ServeProcess, frame: tuple, levels: list[int], per_level: int) -> dict[str, Any]:
    rgb, depth, k = frame
    request = build_request(rgb, depth, k, top_k=50)
    return {f"c{c}": _run_level(server, request, c, max(per_level, 2 * c)) for c in levels}


def in_process(args: argparse.Namespace, frame: tuple) -> dict[str, float]:
    import torch

    from model.detector import GraspDetector

    torch.set_num_threads(args.threads)
    w, h = (int(x) for x in args.size.lower().split("x"))
    detector = (
        GraspDetector.from_weights(args.weights, device=args.device, input_size=(w, h))
        if args.weights
        else GraspDetector.random_init(args.variant, device=args.device, input_size=(w, h))
    )
    rgb, depth, k = frame
    for _ in range(args.warmup):
        detector.detect(rgb, depth, k)
    times = []
    for _ in range(args.runs):
        t0 = time.perf_counter()
        detector.detect(rgb, depth, k)
        times.append((time.perf_counter() - t0) * 1000.0)
    s = _stats(times)
    return {"latency_ms_p50": s["p50"], "latency_ms_p99": s["p99"], "model_id": detector.model_id}


def run(args: argparse.Namespace) -> dict[str, Any]:
    rgb, depth, k = tabletop_frame(1280, 720)
    frame = (rgb, depth, {"fx": k.fx, "fy": k.fy, "cx": k.cx, "cy": k.cy})
    report: dict[str, Any] = {
        "frame": {"width": 1280, "height": 720, "bytes": int(rgb.nbytes + depth.nbytes)},
        "network_input": args.size,
        "threads": args.threads,
        "device": args.device,
        "runs": args.runs,
    }
    # The baseline runs alone first: no server warm-up may share the cores with it.
    report["in_process"] = in_process(args, frame)
    off = ServeProcess(args, max_batch_size=1, max_delay_ms=0)
    try:
        off.wait_ready()
        report.update(transport_paths(off, frame, args, report["in_process"]["latency_ms_p50"]))
        levels = [int(c) for c in args.concurrency.split(",")]
        report["throughput"] = {"batching_off": throughput(off, frame, levels, args.throughput_requests)}
    finally:
        off.stop()
    on = ServeProcess(args, max_batch_size=args.max_batch_size, max_delay_ms=args.max_delay_ms)
    try:
        on.wait_ready()
        report["throughput"]["batching_on"] = throughput(on, frame, levels, args.throughput_requests)
    finally:
        on.stop()
    report["batching"] = {"max_batch_size": args.max_batch_size, "max_delay_ms": args.max_delay_ms}
    tp = report["throughput"]
    report["targets"] = {
        "rest_raw_overhead_ms_p50_le_5": report["rest_raw"]["overhead_ms_p50"] <= 5.0,
        "rest_multipart_overhead_ms_p50_le_5": report["rest_multipart"]["overhead_ms_p50"] <= 5.0,
        "grpc_unary_overhead_ms_p50_le_3": report["grpc_unary"]["overhead_ms_p50"] <= 3.0,
        "grpc_stream_overhead_ms_p50_le_3": report["grpc_stream"]["overhead_ms_p50"] <= 3.0,
        "batching_never_lowers_throughput": all(
            tp["batching_on"][c]["rps"] >= 0.95 * tp["batching_off"][c]["rps"] for c in tp["batching_off"]
        ),
    }
    return report


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="e3grasp bench serve", description=__doc__.split("\n\n")[0])
    p.add_argument("--variant", default="s0", help="random-init variant when no --weights")
    p.add_argument("--weights", default=None, help="weights file (default: random-init)")
    p.add_argument("--size", default="640x360", help="network input WxH")
    p.add_argument("--device", default="cpu", choices=("cpu", "cuda"))
    p.add_argument("--threads", type=int, default=2, help="torch threads (server and in-process)")
    p.add_argument("--runs", type=int, default=30, help="timed requests per path")
    p.add_argument("--warmup", type=int, default=3)
    p.add_argument("--concurrency", default="1,4,16", help="throughput levels")
    p.add_argument("--throughput-requests", type=int, default=32, help="requests per level (>= 2 x level)")
    p.add_argument("--max-batch-size", type=int, default=4, help="batching-on server")
    p.add_argument("--max-delay-ms", type=float, default=5.0, help="batching-on server")
    p.add_argument("--json", action="store_true", help="print JSON (the only output format)")
    args = p.parse_args(argv)
    print(json.dumps(run(args), indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
