"""``python -m benchmarks.bench_tracking --json``: what grasp tracking (issue 16) adds per stream frame.

Two measurements, printed as one JSON object:

* ``in_process``: :meth:`service.tracking.StreamTracking.apply` (what the servicer runs for a tracked
  frame: matching, filtering, ranking, and with extrinsics the base → camera mapping) on a stream of
  ``--grasps`` noisy, shuffled, half-flipped detections of a fixed scene, p50/p99 in ms over ``--frames``
  frames after warm-up; with and without extrinsics.
* ``served`` (skipped with ``--no-server``): a real ``e3grasp serve`` (bundled weights) on loopback,
  batching off; one DetectStream tracked and one untracked, frames sent in lock-step (the next one leaves when the
  previous answer is back) and alternated between the two streams, so load drift hits both alike.
  Reported: client latency p50 of each, their difference, and the server's own ``timings.track`` p50.

Target (issue 16): tracking adds <= 1 ms p50 per frame. Timings live here, never in tests.
"""

from __future__ import annotations

import argparse
import json
import time
from typing import Any

import numpy as np
from e3grasp_client import GraspGrpcClient
from e3grasp_client._grpc import build_payload
from e3grasp_client.grasps import Grasps
from scipy.spatial.transform import Rotation

from benchmarks.bench_service import LoopbackProcess, PingPongStream
from benchmarks.frames import tabletop_frame
from model.types import DetectionResult, DetectOptions
from service.core import DetectOutcome
from service.tracking import StreamTracking, TrackerRegistry


def _stats(values: list[float]) -> dict[str, float]:
    a = np.asarray(values)
    return {"p50": round(float(np.percentile(a, 50)), 3), "p99": round(float(np.percentile(a, 99)), 3)}


def _detections(rng: np.random.Generator, n: int, frames: int) -> list[Grasps]:
    """``frames`` noisy detections (2 mm, 2°, random finger order, shuffled) of n grasps 4 cm apart."""
    side = int(np.ceil(np.sqrt(n)))
    grid = np.stack(np.meshgrid(np.arange(side), np.arange(side), indexing="ij"), -1).reshape(-1, 2)[:n] * 0.04
    positions = np.column_stack([grid, np.full(n, 0.6)])
    rotations = Rotation.random(n, random_state=0)
    scores = rng.uniform(0.2, 0.9, n)
    out = []
    for _ in range(frames):
        noisy = (rotations * Rotation.from_rotvec(rng.normal(0, 0.035, (n, 3)))).as_matrix()
        noisy[rng.random(n) < 0.5] *= np.array([1.0, -1.0, -1.0])
        order = rng.permutation(n)
        t = positions + rng.normal(0, 0.002, (n, 3))
        out.append(Grasps(scores[order], 0.05, t[order], noisy[order]))
    return out


def in_process(n_grasps: int, frames: int, warmup: int = 20) -> dict[str, Any]:
    """p50/p99 of StreamTracking.apply per frame, camera frame and base frame (extrinsics)."""
    rng = np.random.default_rng(0)
    detections = _detections(rng, n_grasps, frames + warmup)
    extrinsics = np.eye(4)
    extrinsics[:3, :3] = [[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]]
    extrinsics[:3, 3] = [0.4, 0.0, 0.5]
    report: dict[str, Any] = {}
    for name, use_extrinsics in (("camera_frame", False), ("base_frame", True)):
        tracking = StreamTracking(TrackerRegistry())
        options = DetectOptions(extrinsics=extrinsics if use_extrinsics else None, base_frame_id="base")
        times = []
        for i, grasps in enumerate(detections):
            base = grasps.transformed(extrinsics, "base") if use_extrinsics else None
            result = DetectionResult(grasps=grasps, options=options, model_id="bench", grasps_base=base)
            outcome = DetectOutcome(result, f"f{i}", "camera", 0.0, 0.001)
            started = time.perf_counter()
            tracking.apply(outcome)
            if i >= warmup:
                times.append((time.perf_counter() - started) * 1000.0)
        tracked = outcome.result.grasps
        report[name] = {**_stats(times), "confirmed_share": round(float((tracked.track_ids > 0).mean()), 3)}
        tracking.close()
    return report


def served(args: argparse.Namespace) -> dict[str, Any]:
    """Tracked vs untracked DetectStream on a real server, alternating frames."""
    argv = ["e3grasp.cli", "serve", "--host", "127.0.0.1"]
    argv += ["--random-init", "--input-size", args.size] if args.random_init else []
    argv += [
        "--max-batch-size",
        "1",
        "--max-delay-ms",
        "0",
        "--num-threads",
        str(args.threads),
        "--log-level",
        "warning",
    ]
    server = LoopbackProcess(argv)
    try:
        server.wait_ready()
        rgb, depth, k = tabletop_frame(*(int(v) for v in args.frame_size.split("x")))
        intrinsics = {"fx": k.fx, "fy": k.fy, "cx": k.cx, "cy": k.cy}
        with GraspGrpcClient(server.target, timeout_s=60) as client:
            streams = {
                name: PingPongStream(
                    client, lambda track=track: build_payload(rgb, depth, intrinsics, top_k=args.grasps, track=track)
                )
                for name, track in (("untracked", False), ("tracked", True))
            }
            latency: dict[str, list[float]] = {name: [] for name in streams}
            server_track: list[float] = []
            grasps: list[int] = []
            for i in range(args.rounds + 5):
                for name, stream in streams.items():
                    started = time.perf_counter()
                    result = stream()
                    ms = (time.perf_counter() - started) * 1000.0
                    if i >= 5:  # warm-up rounds
                        latency[name].append(ms)
                        if name == "tracked":
                            server_track.append(result.timings["track"])
                            grasps.append(len(result.grasps))
            for stream in streams.values():
                stream.close()
    finally:
        server.stop()
    report: dict[str, Any] = {name: _stats(values) for name, values in latency.items()}
    report["tracked_minus_untracked_ms_p50"] = round(report["tracked"]["p50"] - report["untracked"]["p50"], 3)
    report["server_track_ms"] = _stats(server_track)
    report["grasps_per_frame"] = int(np.median(grasps)) if grasps else 0
    return report


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--grasps", type=int, default=50, help="grasps per frame (max_grasps)")
    p.add_argument("--frames", type=int, default=300, help="in-process frames measured")
    p.add_argument("--rounds", type=int, default=40, help="served frames per stream measured")
    p.add_argument("--random-init", action="store_true", help="serve an untrained net (default: bundled weights)")
    p.add_argument("--size", default="320x180", help="network input WxH with --random-init")
    p.add_argument("--frame-size", default="640x360", help="streamed frame WxH")
    p.add_argument("--threads", type=int, default=2)
    p.add_argument("--no-server", action="store_true", help="in-process numbers only")
    p.add_argument("--json", action="store_true", help="(the output is always JSON)")
    args = p.parse_args(argv)
    report: dict[str, Any] = {"grasps": args.grasps, "in_process": in_process(args.grasps, args.frames)}
    if not args.no_server:
        report["served"] = served(args)
    worst = max(v["p50"] for v in report["in_process"].values())
    report["track_ms_p50_le_1"] = worst <= 1.0 and (args.no_server or report["served"]["server_track_ms"]["p50"] <= 1.0)
    print(json.dumps(report, indent=2))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
