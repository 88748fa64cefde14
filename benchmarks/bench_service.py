"""``e3grasp bench serve --json``: what the service adds on top of the detector, per transport path.

For one 1280x720 RGB-D frame (4.6 MB raw) it measures, on loopback against a real ``e3grasp serve``
subprocess:

* ``in_process``: ``GraspDetector.detect`` called directly (the baseline);
* ``rest_raw``, ``rest_multipart``, ``rest_json`` (base64), ``grpc_unary``, ``grpc_stream`` (one frame in
  flight): p50/p99 latency seen by the client, and the overhead = client latency minus the server's
  own compute time for that request (``timings.inference``), i.e. transport + framing + decode + queue;
  ``vs_in_process_ms_p50`` is the plain difference of medians. These run against a server with
  batching off (max batch 1), so no batching delay is counted as transport overhead. Every call
  encodes the frame from numpy arrays, as a robot controller's call does.
* ``floor``: the same clients against no-op servers on the same stacks (``benchmarks.transport_floor``:
  FastAPI + uvicorn, grpc.aio; a fixed answer with as many grasps), i.e. what moving this frame costs
  before any service code runs; each path's ``above_floor_ms_p50`` is the part of its overhead that
  is ours (parsing, decoding, validation, the batcher hop, serialising the answer).
* ``throughput``: requests/s at concurrency 1, 4 and 16 (gRPC unary, one client per thread) with
  batching on (``--max-batch-size``, ``--max-delay-ms``) and off, plus the mean batch size from /metrics.

All paths are measured round-robin (one call of each per round) and batching off/on alternate, so
load from other processes drifting over the run hits every path alike; on a shared machine, still
read the numbers as ratios.

Targets (issue 5): REST raw and multipart overhead <= 5 ms p50, gRPC <= 3 ms p50, batching never
lowers throughput. Prints one JSON object.

``--link 100,1000`` measures compressed frames over rate-limited links instead (``benchmarks.bench_link``).
"""

from __future__ import annotations

import argparse
import json
import os
import queue
import socket
import subprocess
import sys
import tempfile
import threading
import time
from collections.abc import Callable, Iterator
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path
from typing import Any

import httpx
import numpy as np
from e3grasp_client import GraspClient, GraspGrpcClient, RetryPolicy
from e3grasp_client._grpc import build_payload
from e3grasp_client._result import DetectResult
from prometheus_client.parser import text_string_to_metric_families

from benchmarks.frames import tabletop_frame

REPO = Path(__file__).resolve().parents[1]
TOP_K = 50


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _stats(values: list[float]) -> dict[str, float]:
    a = np.asarray(values)
    return {"p50": round(float(np.percentile(a, 50)), 3), "p99": round(float(np.percentile(a, 99)), 3)}


class LoopbackProcess:
    """A server module (``python -m <argv...> --http-port P --grpc-port Q``) on free loopback ports."""

    def __init__(self, argv: list[str], env: dict[str, str] | None = None) -> None:
        self.http_port, self.grpc_port = _free_port(), _free_port()
        self.name = argv[0]
        cmd = [sys.executable, "-m", *argv, "--http-port", str(self.http_port), "--grpc-port", str(self.grpc_port)]
        self.log = tempfile.TemporaryFile(mode="w+")
        environment = {**os.environ, **env} if env else None
        self.proc = subprocess.Popen(cmd, cwd=REPO, stdout=self.log, stderr=subprocess.STDOUT, env=environment)
        self.url = f"http://127.0.0.1:{self.http_port}"
        self.target = f"127.0.0.1:{self.grpc_port}"

    def wait_ready(self, timeout_s: float = 600) -> None:
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            if self.proc.poll() is not None:
                self.log.seek(0)
                raise RuntimeError(f"{self.name} exited with {self.proc.returncode}: {self.log.read()[-2000:]}")
            try:
                if httpx.get(f"{self.url}/readyz", timeout=2).status_code == 200:
                    return
            except httpx.TransportError:
                pass
            time.sleep(0.2)
        raise RuntimeError(f"{self.name} did not become ready")

    def stop(self) -> None:
        self.proc.terminate()
        try:
            self.proc.wait(timeout=60)
        except subprocess.TimeoutExpired:
            self.proc.kill()
        self.log.close()


class ServeProcess(LoopbackProcess):
    """``e3grasp serve`` in a subprocess on free loopback ports."""

    def __init__(self, args: argparse.Namespace, max_batch_size: int, max_delay_ms: float) -> None:
        argv = ["e3grasp.cli", "serve", "--host", "127.0.0.1"]
        argv += ["--max-batch-size", str(max_batch_size), "--max-delay-ms", str(max_delay_ms)]
        argv += ["--num-threads", str(args.threads), "--device", args.device, "--log-level", "warning"]
        argv += ["--max-queue-size", "256", "--input-size", args.size, "--shared-memory"]
        argv += ["--precision", getattr(args, "precision", "auto")]
        argv += ["--weights", args.weights] if args.weights else ["--random-init", "--variant", args.variant]
        super().__init__(argv)

    def batch_counters(self) -> tuple[float, float]:
        """(frames, batches) so far, from the batch-size histogram."""
        text = httpx.get(f"{self.url}/metrics", timeout=5).text
        values = {s.name: s.value for f in text_string_to_metric_families(text) for s in f.samples}
        return values.get("e3grasp_batch_size_sum", 0.0), values.get("e3grasp_batch_size_count", 0.0)


def _timed(call: Callable[[], DetectResult | None]) -> tuple[float, float]:
    """(client latency, latency minus the server's compute for this request), in ms."""
    started = time.perf_counter()
    result = call()
    ms = (time.perf_counter() - started) * 1000.0
    return ms, ms - (result.timings.get("inference", 0.0) if result is not None else 0.0)


class PingPongStream:
    """One DetectStream where each frame is sent only after the previous answer came back; each call
    encodes its frame afresh (``make_request``), as a camera process does."""

    def __init__(self, client: GraspGrpcClient, make_request: Callable[[], Any]) -> None:
        self._outbox: queue.Queue = queue.Queue()
        self._make_request = make_request
        self._responses = client.stream(self._requests())

    def _requests(self) -> Iterator[Any]:
        while (item := self._outbox.get()) is not None:
            yield item

    def __call__(self) -> DetectResult:
        self._outbox.put(self._make_request())
        return next(self._responses)

    def close(self) -> None:
        self._outbox.put(None)
        for _ in self._responses:
            pass


def build_detector(args: argparse.Namespace) -> Any:
    import torch

    from model.detector import GraspDetector
    from model.precision import apply_precision

    torch.set_num_threads(args.threads)
    w, h = (int(x) for x in args.size.lower().split("x"))
    if args.weights:
        detector = GraspDetector.from_weights(args.weights, device=args.device, input_size=(w, h))
    else:
        detector = GraspDetector.random_init(args.variant, device=args.device, input_size=(w, h))
    # The precision the servers run (their default is auto), so in_process is the same network.
    return apply_precision(detector, getattr(args, "precision", "auto"))


class FloorProcess(LoopbackProcess):
    """``benchmarks.transport_floor`` (no-op REST and gRPC servers on the same stacks) in a subprocess."""

    def __init__(self) -> None:
        super().__init__(["benchmarks.transport_floor", "--grasps", str(TOP_K)])


def _transport_calls(url: str, target: str, frame: tuple, prefix: str, closers: list) -> dict[str, Callable]:
    """One detect call per transport path against ``url`` / ``target``; each call encodes the frame."""
    rgb, depth, k = frame
    no_retry = RetryPolicy(max_attempts=1)
    rest = {t: GraspClient(url, transport=t, timeout_s=300, retry=no_retry) for t in ("raw", "multipart", "json")}
    grpc_client = GraspGrpcClient(target, timeout_s=300, retry=no_retry)
    stream = PingPongStream(grpc_client, lambda: build_payload(rgb, depth, k, top_k=TOP_K))
    # Same-host shared memory: each call copies the frame into the client's region and sends a reference.
    rest_shm = GraspClient(url, timeout_s=300, retry=no_retry, shared_memory=True)
    grpc_shm = GraspGrpcClient(target, timeout_s=300, retry=no_retry, shared_memory=True)
    closers += [stream.close, grpc_client.close, *(c.close for c in rest.values()), rest_shm.close, grpc_shm.close]
    return {
        **{f"{prefix}rest_{t}": (lambda c=c: c.detect(rgb, depth, k, top_k=TOP_K)) for t, c in rest.items()},
        f"{prefix}grpc_unary": lambda: grpc_client.detect(rgb, depth, k, top_k=TOP_K),
        f"{prefix}grpc_stream": stream,
        f"{prefix}rest_shm": lambda: rest_shm.detect(rgb, depth, k, top_k=TOP_K),
        f"{prefix}grpc_shm": lambda: grpc_shm.detect(rgb, depth, k, top_k=TOP_K),
    }


def latency_paths(server: ServeProcess, floor: FloorProcess, frame: tuple, args: argparse.Namespace) -> dict:
    """In-process, every transport path and their no-op floors, measured round-robin (one call each per
    round) so that load from other processes on the machine hits all of them alike."""
    rgb, depth, k = frame
    detector = build_detector(args)
    closers: list[Callable[[], None]] = []

    # The baseline runs in one worker thread, as the service's batcher runs the detector: measured here,
    # the same detect call is ~3x slower from the main thread of a loaded 2-core box (63 vs 23 ms p50
    # at 160x96, interleaved), which would flatter every transport path.
    worker = ThreadPoolExecutor(max_workers=1)

    def local() -> None:
        worker.submit(detector.detect, rgb, depth, k).result()

    calls: dict[str, Callable[[], DetectResult | None]] = {
        "in_process": local,
        **_transport_calls(server.url, server.target, frame, "", closers),
        **_transport_calls(floor.url, floor.target, frame, "floor_", closers),
    }
    # The first ~10 calls in a fresh process are up to 50x slower (oneDNN primitive creation); the
    # server already did its warm-up, so the in-process baseline gets one too.
    worker.submit(detector.warmup, [1]).result()
    for _ in range(10):
        local()
    samples: dict[str, list[tuple[float, float]]] = {name: [] for name in calls}
    try:
        for round_ in range(args.warmup + args.runs):
            for name, call in calls.items():
                timing = _timed(call)
                if round_ >= args.warmup:
                    samples[name].append(timing)
    finally:
        worker.shutdown()
        for close in closers:
            close()
    base = _stats([lat for lat, _ in samples["in_process"]])
    report: dict[str, Any] = {
        "in_process": {"latency_ms_p50": base["p50"], "latency_ms_p99": base["p99"], "model_id": detector.model_id}
    }
    floors: dict[str, Any] = {}
    for name, values in samples.items():
        if name.startswith("floor_"):
            floors[name.removeprefix("floor_")] = _stats([v[0] for v in values])
    report["floor"] = {name: {"latency_ms_p50": s["p50"], "latency_ms_p99": s["p99"]} for name, s in floors.items()}
    for name, values in samples.items():
        if name == "in_process" or name.startswith("floor_"):
            continue
        lat, over = _stats([v[0] for v in values]), _stats([v[1] for v in values])
        report[name] = {
            "latency_ms_p50": lat["p50"],
            "latency_ms_p99": lat["p99"],
            "overhead_ms_p50": over["p50"],
            "overhead_ms_p99": over["p99"],
            "floor_ms_p50": floors[name]["p50"],
            "above_floor_ms_p50": round(over["p50"] - floors[name]["p50"], 3),
            "vs_in_process_ms_p50": round(lat["p50"] - base["p50"], 3),
        }
    return report


def _run_level(server: ServeProcess, request: Any, concurrency: int, total: int) -> dict[str, float]:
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
        "rps": total / elapsed,
        "latency_ms_p50": s["p50"],
        "latency_ms_p99": s["p99"],
        "mean_batch_size": (frames1 - frames0) / max(batches1 - batches0, 1),
    }


def throughput(servers: dict[str, ServeProcess], frame: tuple, args: argparse.Namespace) -> dict[str, Any]:
    """Requests/s per concurrency level; batching off and on alternate (``--repeats`` times) and the
    repeats are averaged, so slow drifts in machine load do not favour either."""
    rgb, depth, k = frame
    request = build_payload(rgb, depth, k, top_k=TOP_K)
    out: dict[str, Any] = {name: {} for name in servers}
    for concurrency in (int(c) for c in args.concurrency.split(",")):
        total = max(args.throughput_requests, 2 * concurrency)
        runs: dict[str, list[dict[str, float]]] = {name: [] for name in servers}
        for _ in range(args.repeats):
            for name, server in servers.items():
                runs[name].append(_run_level(server, request, concurrency, total))
        for name, values in runs.items():
            out[name][f"c{concurrency}"] = {
                "requests": total * args.repeats,
                **{key: round(float(np.mean([v[key] for v in values])), 3) for key in values[0]},
            }
    return out


def run(args: argparse.Namespace) -> dict[str, Any]:
    rgb, depth, k = tabletop_frame(1280, 720)
    frame = (rgb, depth, {"fx": k.fx, "fy": k.fy, "cx": k.cx, "cy": k.cy})
    report: dict[str, Any] = {
        "frame": {"width": 1280, "height": 720, "bytes": int(rgb.nbytes + depth.nbytes)},
        "network_input": args.size,
        "threads": args.threads,
        "device": args.device,
        "runs": args.runs,
        "batching": {"max_batch_size": args.max_batch_size, "max_delay_ms": args.max_delay_ms},
    }
    servers = {
        "batching_off": ServeProcess(args, max_batch_size=1, max_delay_ms=0),
        "batching_on": ServeProcess(args, max_batch_size=args.max_batch_size, max_delay_ms=args.max_delay_ms),
    }
    floor = FloorProcess()
    try:
        floor.wait_ready()
        for server in servers.values():
            server.wait_ready()
        # Latency paths use the batching-off server: no batching delay is counted as transport overhead.
        report.update(latency_paths(servers["batching_off"], floor, frame, args))
        report["throughput"] = throughput(servers, frame, args)
    finally:
        floor.stop()
        for server in servers.values():
            server.stop()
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
    p.add_argument(
        "--precision",
        choices=("auto", "fp32", "bf16"),
        default="auto",
        help="dense-pass precision of the servers and the in-process detector (auto: as `serve`)",
    )
    p.add_argument("--runs", type=int, default=30, help="timed requests per path")
    p.add_argument("--warmup", type=int, default=3)
    p.add_argument("--concurrency", default="1,4,16", help="throughput levels")
    p.add_argument("--throughput-requests", type=int, default=32, help="requests per level (>= 2 x level)")
    p.add_argument("--repeats", type=int, default=2, help="alternating off/on repeats per throughput level")
    p.add_argument("--max-batch-size", type=int, default=4, help="batching-on server")
    p.add_argument("--max-delay-ms", type=float, default=5.0, help="batching-on server")
    p.add_argument("--json", action="store_true", help="print JSON (the only output format)")
    p.add_argument(
        "--link",
        default=None,
        help="link rates in Mbit/s, e.g. 100,1000: measure only compressed frames over rate-limited loopback "
        "links (benchmarks/bench_link.py) instead of the transport paths",
    )
    p.add_argument("--link-runs", type=int, default=10, help="timed requests per link cell")
    p.add_argument("--link-warmup", type=int, default=2, help="untimed rounds before the link cells")
    args = p.parse_args(argv)
    if args.link:
        from benchmarks.bench_link import run_link  # imports this module: load it only when asked

        print(json.dumps(run_link(args), indent=2))
        return 0
    print(json.dumps(run(args), indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
