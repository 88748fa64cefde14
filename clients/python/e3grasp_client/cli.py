"""``e3grasp-client``: deployment checks from the command line.

``e3grasp-client probe URL|TARGET [--n N]`` checks liveness and readiness, reads the model id, sends N
frames and prints one JSON object with latency percentiles. Exit code 0 when the server is live, ready
and every frame succeeded (and p99 is within ``--max-p99-ms`` when given), 1 otherwise, 2 on usage errors.
``http://`` / ``https://`` targets use REST; anything else (``host:port``, ``grpc://host:port``) gRPC.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from e3grasp_client._errors import E3GraspError
from e3grasp_client._grpc import GraspGrpcClient
from e3grasp_client._rest import GraspClient
from e3grasp_client._retry import RetryPolicy


def synthetic_frame(height: int = 240, width: int = 320) -> tuple[np.ndarray, np.ndarray, dict[str, float], float]:
    """A table at 0.7 m with one box on it; (rgb, uint16 mm depth, intrinsics, depth_scale)."""
    depth = np.full((height, width), 700, np.uint16)
    rgb = np.full((height, width, 3), 100, np.uint8)
    box = (slice(height // 3, 2 * height // 3), slice(width // 3, 2 * width // 3))
    depth[box] = 620
    rgb[box] = (200, 60, 40)
    f = 0.9 * width
    return rgb, depth, {"fx": f, "fy": f, "cx": width / 2 - 0.5, "cy": height / 2 - 0.5}, 0.001


def load_frame(rgb_path: Path, depth_path: Path, intrinsics_path: Path) -> tuple[bytes, bytes, dict[str, Any], float]:
    """PNG/JPEG bytes as they are (the server decodes them) and intrinsics JSON (fx, fy, cx, cy, depth_scale)."""
    k = json.loads(intrinsics_path.read_text())
    return rgb_path.read_bytes(), depth_path.read_bytes(), k, float(k.get("depth_scale", 0.001))


def percentiles(values_ms: Sequence[float]) -> dict[str, float]:
    if not values_ms:
        return {}
    a = np.asarray(values_ms)
    stats = {f"p{q}": float(np.percentile(a, q)) for q in (50, 90, 99)}
    stats.update(mean=float(a.mean()), max=float(a.max()), min=float(a.min()))
    return {k: round(v, 3) for k, v in stats.items()}


def probe(args: argparse.Namespace) -> tuple[int, dict[str, Any]]:
    """Run the probe; returns (exit code, report)."""
    rest = args.target.startswith(("http://", "https://"))
    retry = RetryPolicy(max_attempts=1)
    # The server's own key (E3GRASP_API_KEY), so a container HEALTHCHECK works with auth on (REST only).
    key = os.environ.get("E3GRASP_API_KEY")
    client: GraspClient | GraspGrpcClient = (
        GraspClient(args.target, timeout_s=args.timeout_s, retry=retry, headers={"X-API-Key": key} if key else None)
        if rest
        else GraspGrpcClient(args.target, timeout_s=args.timeout_s, retry=retry)
    )
    report: dict[str, Any] = {"target": args.target, "transport": "rest" if rest else "grpc"}
    with client:
        report["live"] = client.is_live(args.timeout_s)
        report["ready"] = report["live"] and client.is_ready(args.timeout_s)
        if not report["ready"]:
            report["failure"] = "not live" if not report["live"] else "not ready"
            return 1, report
        try:
            report["model_id"] = client.model_info(args.timeout_s).get("model_id", "")
        except E3GraspError as err:
            report["failure"] = f"model info: {err}"
            return 1, report
        rgb: bytes | np.ndarray
        depth: bytes | np.ndarray
        if args.rgb:
            rgb, depth, k, scale = load_frame(args.rgb, args.depth, args.intrinsics)
        else:
            rgb, depth, k, scale = synthetic_frame()
        k = {key: k[key] for key in ("fx", "fy", "cx", "cy")}
        latencies: list[float] = []
        errors: dict[str, int] = {}
        grasps = 0
        for _ in range(args.n):
            started = time.perf_counter()
            try:
                result = client.detect(rgb, depth, k, depth_scale=scale, top_k=args.top_k)
            except E3GraspError as err:
                errors[type(err).__name__] = errors.get(type(err).__name__, 0) + 1
                continue
            latencies.append((time.perf_counter() - started) * 1000.0)
            grasps = len(result.grasps)
    report.update(n=args.n, ok=len(latencies), errors=errors, grasps_last=grasps, latency_ms=percentiles(latencies))
    if errors:
        report["failure"] = f"{sum(errors.values())} of {args.n} requests failed"
        return 1, report
    if args.max_p99_ms is not None and report["latency_ms"]["p99"] > args.max_p99_ms:
        report["failure"] = f"p99 {report['latency_ms']['p99']} ms > budget {args.max_p99_ms} ms"
        return 1, report
    return 0, report


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="e3grasp-client", description="e3grasp client tools")
    sub = parser.add_subparsers(dest="command", required=True)
    sub.add_parser("detect", help="grasps for one RGB-D frame from files as JSON, --overlay PNG (see detect -h)")
    p = sub.add_parser("probe", help="health + latency check of a server, as JSON, with an exit code")
    p.add_argument("target", help="http(s)://host:port for REST, host:port or grpc://host:port for gRPC")
    p.add_argument("--n", type=int, default=10, help="frames to send (default 10)")
    p.add_argument("--timeout-s", type=float, default=30.0, help="per-call timeout")
    p.add_argument("--top-k", type=int, default=10, help="grasps to ask for")
    p.add_argument("--max-p99-ms", type=float, default=None, help="fail when p99 latency exceeds this")
    p.add_argument("--rgb", type=Path, help="RGB PNG/JPEG file (default: a synthetic frame)")
    p.add_argument("--depth", type=Path, help="16-bit depth PNG (with --rgb)")
    p.add_argument("--intrinsics", type=Path, help="JSON with fx, fy, cx, cy[, depth_scale] (with --rgb)")
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    raw = list(sys.argv[1:] if argv is None else argv)
    if raw[:1] == ["detect"]:  # its own parser: files -> grasps JSON (+ --overlay PNG), see cli_detect
        from e3grasp_client.cli_detect import main as detect_main

        return detect_main(raw[1:])
    args = parser.parse_args(raw)
    if args.n < 1:
        parser.error("--n must be >= 1")
    if args.rgb and not (args.depth and args.intrinsics):
        parser.error("--rgb needs --depth and --intrinsics")
    code, report = probe(args)
    print(json.dumps(report))
    return code


if __name__ == "__main__":
    sys.exit(main())
