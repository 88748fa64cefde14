"""``e3grasp detect``: grasps for one RGB-D frame from files, written as JSON.

Example:
    e3grasp detect --rgb color.png --depth depth.png --intrinsics K.json --depth-scale 0.001 \\
        --top-k 10 --output grasps.json

``--method baseline`` runs the analytic antipodal sampler (``model/baseline.py``) instead of E3GNet, with
the same options and the same JSON document (its ``model_id`` is ``antipodal-baseline``).
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any

import cv2
import numpy as np
from e3grasp_client.rest_json import detection_json

from model.precision import PRECISIONS, PrecisionError
from model.types import CameraIntrinsics, DetectionResult, DetectOptions, InputError
from model.weights import WeightsError


def read_rgb(path: Path) -> np.ndarray:
    """Read a PNG/JPEG colour image as (H, W, 3) uint8 RGB."""
    image = cv2.imread(str(path), cv2.IMREAD_COLOR)
    if image is None:
        raise InputError("rgb", f"cannot read image file {path}")
    return cv2.cvtColor(image, cv2.COLOR_BGR2RGB)


def read_depth(path: Path) -> np.ndarray:
    """Read a 16-bit PNG or a ``.npy`` depth image (no pickle) as (H, W)."""
    if path.suffix == ".npy":
        try:
            return np.load(path, allow_pickle=False)
        except (OSError, ValueError) as exc:
            raise InputError("depth", f"cannot read {path}: {exc}") from None
    depth = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    if depth is None:
        raise InputError("depth", f"cannot read image file {path}")
    return depth


def read_intrinsics(path: Path) -> dict[str, Any]:
    """Read intrinsics JSON: fx, fy, cx, cy (or K), optionally depth_scale."""
    try:
        data = json.loads(path.read_text())
    except (OSError, json.JSONDecodeError) as exc:
        raise InputError("intrinsics", f"cannot read {path}: {exc}") from None
    if not isinstance(data, dict):
        raise InputError("intrinsics", f"{path} must hold a JSON object")
    return data


def result_to_json(result: DetectionResult) -> dict[str, Any]:
    """The JSON document ``detect`` writes: the REST response body (``rest_json.detection_json``)."""
    return detection_json(
        result.grasps,
        model_id=result.model_id,
        timings_ms=result.timings_ms,
        warnings=result.warnings,
        options=result.options.summary(),
        grasps_base=result.grasps_base,
    )


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="e3grasp detect", description="Detect 6-DoF grasps in one RGB-D frame.")
    p.add_argument("--rgb", type=Path, required=True, help="colour image (PNG/JPEG)")
    p.add_argument("--depth", type=Path, required=True, help="depth image (16-bit PNG or .npy)")
    p.add_argument("--intrinsics", type=Path, required=True, help="JSON with fx, fy, cx, cy (or K) [, depth_scale]")
    p.add_argument("--depth-scale", type=float, default=None, help="metres per depth unit (default: JSON or 0.001)")
    p.add_argument(
        "--method",
        choices=("model", "baseline"),
        default="model",
        help="model = E3GNet (default); baseline = the analytic antipodal sampler on the depth image",
    )
    p.add_argument("--weights", type=Path, default=None, help="weights file (default: bundled)")
    p.add_argument("--random-init", action="store_true", help="use an untrained seeded model (testing)")
    p.add_argument("--variant", default="s0", help="encoder variant with --random-init")
    p.add_argument("--input-size", default=None, help="network input WxH (default: the model's)")
    p.add_argument(
        "--regions", type=int, default=None, help="region centres per frame (default: the model's, 64; fewer is faster)"
    )
    p.add_argument("--device", default="cpu")
    p.add_argument(
        "--precision",
        choices=PRECISIONS,
        default="auto",
        help="dense-pass precision (model/precision.py): auto = bf16 on CPUs with native bf16 (AMX/AVX-512 "
        "BF16), else fp32; int8 via onnxruntime",
    )
    p.add_argument("--precision-cache", type=Path, default=None, help="int8: folder that caches the quantised graph")
    p.add_argument("--top-k", type=int, default=20)
    p.add_argument("--min-score", type=float, default=0.0)
    p.add_argument("--max-width", type=float, default=0.10)
    p.add_argument("--no-collision-check", action="store_true")
    p.add_argument(
        "--workspace",
        choices=("none", "auto"),
        default=None,
        help="auto: keep grasps on things standing on the dominant support surface (RANSAC), within its extent",
    )
    p.add_argument(
        "--workspace-box",
        type=float,
        nargs=6,
        default=None,
        metavar=("X_MIN", "Y_MIN", "Z_MIN", "X_MAX", "Y_MAX", "Z_MAX"),
        help="keep grasp centres inside this box (m), in the camera frame or with --workspace-box-frame base",
    )
    p.add_argument("--workspace-box-frame", choices=("camera", "base"), default="camera")
    p.add_argument(
        "--rank",
        choices=("model", "geometry"),
        default=None,
        help="geometry: rank by the network score combined with an antipodal contact score on the cloud",
    )
    p.add_argument("--extrinsics", type=Path, default=None, help="JSON 4x4 camera-to-base matrix")
    p.add_argument("--output", type=Path, default=None, help="write JSON here (default: stdout)")
    p.add_argument("--overlay", type=Path, default=None, help="also write a PNG with the grasps drawn")
    return p


def parse_size(text: str | None) -> tuple[int, int] | None:
    if text is None:
        return None
    try:
        w, h = (int(x) for x in text.lower().split("x"))
    except ValueError:
        raise SystemExit(f"--input-size must look like 640x360, got {text!r}") from None
    return w, h


def _build_detector(args: argparse.Namespace) -> Any:
    """The E3GNet detector or, with ``--method baseline``, the analytic baseline (same ``detect``)."""
    if args.method == "baseline":
        from model.baseline import AntipodalBaseline

        return AntipodalBaseline()
    from model.detector import GraspDetector
    from model.precision import apply_precision

    size = parse_size(args.input_size)
    if args.random_init:
        detector = GraspDetector.random_init(
            args.variant, device=args.device, input_size=size or (640, 360), regions=args.regions
        )
    else:
        detector = GraspDetector.from_weights(args.weights, device=args.device, input_size=size, regions=args.regions)
    return apply_precision(detector, args.precision, cache_dir=args.precision_cache)


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        detector = _build_detector(args)
        intrinsics = read_intrinsics(args.intrinsics)
        depth_scale = args.depth_scale if args.depth_scale is not None else float(intrinsics.get("depth_scale", 0.001))
        extrinsics = None
        if args.extrinsics is not None:
            extrinsics = np.asarray(json.loads(args.extrinsics.read_text()), dtype=np.float64)
        chosen = {k: v for k, v in (("workspace", args.workspace), ("rank", args.rank)) if v is not None}
        options = DetectOptions(
            max_grasps=args.top_k,
            min_score=args.min_score,
            max_width=args.max_width,
            collision_check=not args.no_collision_check,
            workspace_box=tuple(args.workspace_box) if args.workspace_box is not None else None,
            workspace_box_frame=args.workspace_box_frame,
            extrinsics=extrinsics,
            return_heatmap=args.overlay is not None and args.method == "model",
            **chosen,
        )
        rgb = read_rgb(args.rgb)
        result = detector.detect(rgb, read_depth(args.depth), intrinsics, depth_scale, options)
    except (InputError, WeightsError, PrecisionError) as exc:
        print(f"e3grasp detect: error: {exc}", file=sys.stderr)
        return 2
    document = json.dumps(result_to_json(result), indent=2)
    if args.output:
        args.output.write_text(document + "\n")
        print(f"{len(result.grasps)} grasps ({result.model_id}) -> {args.output}", file=sys.stderr)
    else:
        print(document)
    if args.overlay is not None:
        from model.overlay import draw_grasps

        image = draw_grasps(rgb, result.grasps, CameraIntrinsics.from_any(intrinsics), heatmap=result.heatmap)
        cv2.imwrite(str(args.overlay), cv2.cvtColor(image, cv2.COLOR_RGB2BGR))
    return 0
