"""``python -m benchmarks.real_frames``: how the top grasps look on the real sample frames (JSON).

For each frame in ../shared/data/real (third-party RealSense-like tabletop frames, one object each)
the top-k grasps are checked against the observed cloud — collision-free and non-empty with the
GraspNet box gripper — and for being on the object: the jaw line (where the fingers close) within
``--on-object-m`` of the frame's segmented object cloud (``object_points.npy``).
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from model.detector import GraspDetector
from model.gripper import GripperGeometry, grasp_collisions
from model.postprocess import COLLISION_VOXEL, EMPTY_THRESHOLD, observed_cloud
from model.types import CameraIntrinsics, DetectOptions

REAL = Path(__file__).resolve().parents[2] / "shared" / "data" / "real"


def frame_report(detector: GraspDetector, folder: Path, top_k: int, on_object_m: float) -> dict[str, Any]:
    """Detect on one real frame and grade its top-k grasps."""
    meta = json.loads((folder / "intrinsics.json").read_text())
    rgb = cv2.cvtColor(cv2.imread(str(folder / "color.png")), cv2.COLOR_BGR2RGB)
    depth = cv2.imread(str(folder / "depth.png"), cv2.IMREAD_UNCHANGED)
    k = CameraIntrinsics.from_any(meta)
    result = detector.detect(rgb, depth, k, meta["depth_scale"], DetectOptions(max_grasps=top_k))
    g = result.grasps
    cloud = observed_cloud(depth.astype(np.float32) * meta["depth_scale"], k, stride=2)
    check = grasp_collisions(cloud, g, GripperGeometry(), EMPTY_THRESHOLD, COLLISION_VOXEL)
    obj = np.load(folder / "object_points.npy", allow_pickle=False)
    jaw = g.translations + g.depths[:, None] * g.approaches
    dist = np.sqrt(((jaw[:, None, :] - obj[None, :, :]) ** 2).sum(-1)).min(1) if len(g) else np.zeros(0)
    good = ~check.colliding & ~check.empty & (dist <= on_object_m)
    return {
        "frame": folder.name,
        "grasps": len(g),
        "good_of_top": int(good.sum()),
        "colliding": int(check.colliding.sum()),
        "empty": int(check.empty.sum()),
        "off_object": int((dist > on_object_m).sum()),
        "best_score": float(g.scores[0]) if len(g) else None,
        "total_ms": round(result.timings_ms["total"], 1),
    }


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__)
    p.add_argument("--weights", default=None, help="weights file (default: the bundled weights)")
    p.add_argument("--top-k", type=int, default=10)
    p.add_argument("--on-object-m", type=float, default=0.02)
    args = p.parse_args(argv)
    detector = GraspDetector.from_weights(args.weights)
    frames = sorted(d for d in (REAL / "nvlabs_6dof_graspnet").iterdir() if d.is_dir())
    reports = [frame_report(detector, f, args.top_k, args.on_object_m) for f in frames]
    out = {
        "benchmark": "real_frames",
        "model_id": detector.model_id,
        "top_k": args.top_k,
        "frames": reports,
        "frames_with_8_of_10_good": sum(r["good_of_top"] >= 8 for r in reports),
        "min_good_of_top": min(r["good_of_top"] for r in reports),
    }
    print(json.dumps(out, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
