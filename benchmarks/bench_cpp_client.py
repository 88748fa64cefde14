"""``python -m benchmarks.bench_cpp_client``: the C++ client (clients/cpp) beside the Python client.

For one 1280x720 RGB-D frame (4.6 MB raw, ``benchmarks.frames.tabletop_frame``) on loopback, in one
run and against the same servers:

* ``round_trip_ms``: p50 / p90 of a unary ``detect`` and of a one-frame-in-flight stream round trip,
  for the C++ client (``e3grasp_bench``, built by ``make cpp``) and the Python ``GraspGrpcClient``.
  Two servers are measured: ``serve`` (a real ``e3grasp serve``, batching off) and ``floor`` (the no-op
  grpc.aio server of ``benchmarks.transport_floor``, which answers a fixed 50-grasp response), where the
  client's own cost is not hidden by the network's compute.
  The clients take turns in blocks (``--rounds`` x ``--iterations`` calls each), so load drifting over
  the run hits both alike; read the numbers as ratios on a shared machine.
* ``build_us_p50``: building the request bytes alone. C++: ``zero_copy`` (what ``detect()`` does),
  ``copy_into_slices`` (``ClientOptions::zero_copy = false``) and ``protobuf_copy`` (pixels set on the
  message, then serialised, as generated stubs do). Python: ``encode_request(build_payload(...))``, the
  client's own path (one copy, into the join), and ``SerializeToString`` of a full message.

Prints one JSON object.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np
from e3grasp_client import GraspGrpcClient, RetryPolicy
from e3grasp_client._grpc import build_payload
from e3grasp_client.wire import encode_request

from benchmarks.bench_service import FloorProcess, PingPongStream, ServeProcess
from benchmarks.frames import tabletop_frame

REPO = Path(__file__).resolve().parents[1]
TOP_K = 50


def _stats(values: list[float]) -> dict[str, float]:
    a = np.asarray(values)
    return {"p50": round(float(np.percentile(a, 50)), 3), "p90": round(float(np.percentile(a, 90)), 3), "n": len(a)}


def _timed_ms(call: Any) -> float:
    started = time.perf_counter()
    call()
    return (time.perf_counter() - started) * 1000.0


def python_block(target: str, frame: tuple, iterations: int, warmup: int) -> dict[str, list[float]]:
    rgb, depth, k = frame
    client = GraspGrpcClient(target, timeout_s=300, retry=RetryPolicy(max_attempts=1))
    stream = PingPongStream(client, lambda: build_payload(rgb, depth, k, top_k=TOP_K))
    try:
        out: dict[str, list[float]] = {"unary": [], "stream": []}
        for i in range(warmup + iterations):
            ms = _timed_ms(lambda: client.detect(rgb, depth, k, top_k=TOP_K))
            if i >= warmup:
                out["unary"].append(ms)
        for i in range(warmup + iterations):
            ms = _timed_ms(stream)
            if i >= warmup:
                out["stream"].append(ms)
        return out
    finally:
        stream.close()
        client.close()


def cpp_block(exe: Path, target: str | None, raw: dict[str, Path], k: Any, iterations: int, warmup: int) -> dict:
    cmd = [str(exe), "--width", "1280", "--height", "720", "--iterations", str(iterations), "--warmup", str(warmup)]
    cmd += ["--rgb-raw", str(raw["rgb"]), "--depth-raw", str(raw["depth"]), "--top-k", str(TOP_K)]
    cmd += ["--intrinsics", f"{k.fx},{k.fy},{k.cx},{k.cy}"]
    if target:
        cmd += ["--target", target]
    done = subprocess.run(cmd, capture_output=True, text=True, timeout=600, check=False)
    if done.returncode != 0:
        raise RuntimeError(f"e3grasp_bench failed ({done.returncode}): {done.stderr[-2000:]}")
    return json.loads(done.stdout)


def python_build_us(frame: tuple, runs: int) -> dict[str, float]:
    rgb, depth, k = frame
    own, full = [], []
    for _ in range(runs):
        started = time.perf_counter()
        encode_request(build_payload(rgb, depth, k, top_k=TOP_K))
        own.append((time.perf_counter() - started) * 1e6)
        started = time.perf_counter()
        build_payload(rgb, depth, k, top_k=TOP_K).to_message().SerializeToString()
        full.append((time.perf_counter() - started) * 1e6)
    return {"encode_request": round(float(np.median(own)), 2), "protobuf_message": round(float(np.median(full)), 2)}


def run(args: argparse.Namespace) -> dict[str, Any]:
    exe = Path(args.build_dir) / "e3grasp_bench"
    if not exe.exists():
        raise SystemExit(f"{exe} not found: run `make cpp` first")
    rgb, depth, k = tabletop_frame(1280, 720)
    frame = (rgb, depth, {"fx": k.fx, "fy": k.fy, "cx": k.cx, "cy": k.cy})
    servers = {"serve": ServeProcess(args, max_batch_size=1, max_delay_ms=0.0), "floor": FloorProcess()}
    with tempfile.TemporaryDirectory() as tmp:
        raw = {"rgb": Path(tmp) / "rgb.bin", "depth": Path(tmp) / "depth.bin"}
        raw["rgb"].write_bytes(np.ascontiguousarray(rgb).tobytes())
        raw["depth"].write_bytes(np.ascontiguousarray(depth, dtype="<u2").tobytes())
        try:
            for server in servers.values():
                server.wait_ready()
            times: dict[str, dict[str, dict[str, list[float]]]] = {
                name: {"cpp": {"unary": [], "stream": []}, "python": {"unary": [], "stream": []}} for name in servers
            }
            for _ in range(args.rounds):
                for name, server in servers.items():
                    cpp = cpp_block(exe, server.target, raw, k, args.iterations, args.warmup)
                    py = python_block(server.target, frame, args.iterations, args.warmup)
                    for path in ("unary", "stream"):
                        times[name]["cpp"][path] += cpp["round_trip_ms"][path]
                        times[name]["python"][path] += py[path]
            build = cpp_block(exe, None, raw, k, max(args.iterations, 50), args.warmup)
        finally:
            for server in servers.values():
                server.stop()
    round_trip = {
        name: {client: {path: _stats(values) for path, values in paths.items()} for client, paths in clients.items()}
        for name, clients in times.items()
    }
    for clients in round_trip.values():
        clients["cpp_minus_python_p50_ms"] = {  # type: ignore[assignment]
            path: round(clients["cpp"][path]["p50"] - clients["python"][path]["p50"], 3) for path in ("unary", "stream")
        }
    weights = args.weights or f"random-init {args.variant}"
    return {
        "frame": [1280, 720],
        "request_bytes": build["request_bytes"],
        "server": {"size": args.size, "threads": args.threads, "weights": weights},
        "round_trip_ms": round_trip,
        "build_us_p50": {"cpp": build["build_us_p50"], "python": python_build_us(frame, 30)},
        "rounds": args.rounds,
        "iterations_per_block": args.iterations,
    }


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m benchmarks.bench_cpp_client", description=__doc__.split("\n\n")[0])
    p.add_argument("--build-dir", default=str(REPO / "clients" / "cpp" / "build"), help="where `make cpp` built")
    p.add_argument("--rounds", type=int, default=3, help="blocks per client and server, alternating")
    p.add_argument("--iterations", type=int, default=20, help="timed calls per block and path")
    p.add_argument("--warmup", type=int, default=2)
    p.add_argument("--variant", default="s0", help="random-init variant when no --weights")
    p.add_argument("--weights", default=None, help="weights file (default: random-init)")
    p.add_argument("--size", default="640x360", help="network input WxH")
    p.add_argument("--device", default="cpu", choices=("cpu", "cuda"))
    p.add_argument("--threads", type=int, default=2, help="torch threads of the server")
    print(json.dumps(run(p.parse_args(argv)), indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
