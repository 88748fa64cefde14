"""``e3grasp-client detect``: send one RGB-D frame from files to the service; grasps as JSON, optional overlay PNG.

Example:
    e3grasp-client detect --url http://localhost:8000 --rgb color.png --depth depth.png \\
        --intrinsics intrinsics.json --top-k 10 --output grasps.json --overlay overlay.png

``--grpc host:port`` uses gRPC instead of REST. Images are sent as the PNG/JPEG bytes on disk (a
``.npy`` depth is read without pickle); the overlay is drawn here with ``e3grasp_client.overlay``,
so the client stays free of torch. Exit codes: 0 ok, 1 server/transport error, 2 bad input.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any

import numpy as np

from e3grasp_client._errors import E3GraspError, InvalidRequest
from e3grasp_client._frames import normalize_intrinsics
from e3grasp_client._result import DetectResult
from e3grasp_client.overlay import write_overlay
from e3grasp_client.rest_json import detection_json


def read_intrinsics(path: Path) -> dict[str, Any]:
    """fx, fy, cx, cy (or K) and optionally depth_scale from a JSON file."""
    try:
        data = json.loads(path.read_text())
    except (OSError, ValueError) as err:
        raise InvalidRequest(f"intrinsics: cannot read {path}: {err}", "intrinsics") from None
    if not isinstance(data, dict):
        raise InvalidRequest(f"intrinsics: {path} must hold a JSON object", "intrinsics")
    return {**data, **normalize_intrinsics(data)}  # fx, fy, cx, cy filled in from K when needed


def read_payload(path: Path, field: str) -> Any:
    """The file's bytes (PNG/JPEG), or an array for ``.npy`` (loaded without pickle)."""
    try:
        if path.suffix == ".npy":
            return np.load(path, allow_pickle=False)
        return path.read_bytes()
    except (OSError, ValueError) as err:
        raise InvalidRequest(f"{field}: cannot read {path}: {err}", field) from None


def result_json(result: DetectResult) -> dict[str, Any]:
    """The JSON document printed / written: the REST response body (``rest_json.detection_json``)."""
    return detection_json(
        result.grasps,
        model_id=result.model_id,
        timings_ms=result.timings,
        warnings=result.warnings,
        options=result.options,
        grasps_base=result.grasps_base,
        request_id=result.request_id,
        stamp=result.stamp,
    )


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="e3grasp-client detect", description=__doc__.split("\n\n")[0])
    where = p.add_mutually_exclusive_group()
    where.add_argument("--url", default="http://localhost:8000", help="REST base URL")
    where.add_argument("--grpc", default=None, metavar="HOST:PORT", help="use gRPC at this target instead")
    p.add_argument("--rgb", type=Path, required=True, help="colour image (PNG/JPEG)")
    p.add_argument("--depth", type=Path, required=True, help="depth image (16-bit PNG or .npy)")
    p.add_argument("--intrinsics", type=Path, required=True, help="JSON with fx, fy, cx, cy (or K) [, depth_scale]")
    p.add_argument("--depth-scale", type=float, default=None, help="metres per depth unit (default: JSON or 0.001)")
    p.add_argument("--top-k", type=int, default=20)
    p.add_argument("--min-score", type=float, default=0.0)
    p.add_argument("--min-width", type=float, default=None)
    p.add_argument("--max-width", type=float, default=None)
    p.add_argument("--no-collision-check", action="store_true")
    p.add_argument("--extrinsics", type=Path, default=None, help="JSON 4x4 camera-to-base matrix")
    p.add_argument("--timeout-s", type=float, default=30.0)
    p.add_argument("--output", type=Path, default=None, help="write JSON here (default: stdout)")
    p.add_argument("--overlay", type=Path, default=None, help="also write a PNG with the grasps drawn")
    return p


def main(argv: list[str] | None = None) -> int:
    """Run ``e3grasp-client detect``; returns the exit code."""
    args = build_parser().parse_args(argv)
    try:
        intrinsics = read_intrinsics(args.intrinsics)
        rgb, depth = read_payload(args.rgb, "rgb"), read_payload(args.depth, "depth")
        depth_scale = args.depth_scale if args.depth_scale is not None else float(intrinsics.get("depth_scale", 0.001))
        options: dict[str, Any] = {"top_k": args.top_k, "min_score": args.min_score}
        if args.min_width is not None:
            options["min_width"] = args.min_width
        if args.max_width is not None:
            options["max_width"] = args.max_width
        if args.no_collision_check:
            options["collision_check"] = False
        if args.extrinsics is not None:
            options["extrinsics"] = np.asarray(json.loads(args.extrinsics.read_text()), dtype=np.float64).tolist()
        k = {key: float(intrinsics[key]) for key in ("fx", "fy", "cx", "cy")}
        if args.grpc:
            from e3grasp_client._grpc import GraspGrpcClient

            with GraspGrpcClient(args.grpc, timeout_s=args.timeout_s) as client:
                result = client.detect(rgb, depth, k, depth_scale=depth_scale, **options)
        else:
            from e3grasp_client._rest import GraspClient

            with GraspClient(args.url, timeout_s=args.timeout_s) as client:
                result = client.detect(rgb, depth, k, depth_scale=depth_scale, **options)
        if args.overlay is not None:
            write_overlay(args.overlay, rgb, result.grasps, k, top_k=args.top_k)
    except (InvalidRequest, ValueError) as err:
        print(f"e3grasp-client detect: error: {err}", file=sys.stderr)
        return 2
    except E3GraspError as err:
        print(f"e3grasp-client detect: {type(err).__name__}: {err}", file=sys.stderr)
        return 1
    document = json.dumps(result_json(result), indent=2)
    if args.output:
        args.output.write_text(document + "\n")
        print(f"{len(result.grasps)} grasps ({result.model_id}) -> {args.output}", file=sys.stderr)
    else:
        print(document)
    return 0


if __name__ == "__main__":
    sys.exit(main())
