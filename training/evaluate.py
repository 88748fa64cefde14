"""``e3grasp eval``: GraspNet-1Billion AP of the detector or the analytic baseline on a dataset split.

Per view the method sees only the RGB-D frame and intrinsics; its grasps are scored by
:func:`training.eval.view_eval.evaluate_view` against the view's object models (posed with the
annotated poses) and graspnetAPI's table block. AP_μ is the mean Precision@k over k = 1 … 50, views
and scenes; AP is the mean over μ ∈ {0.2, 0.4, 0.6, 0.8, 1.0, 1.2} — graspnetAPI's code grid, which
published numbers use (the E3GNet and GraspNet papers' text says 0.2 … 1.0). Values are reported ×100,
as papers do.

Usage::

    e3grasp eval --data DIR --split seen --method model [--weights W] [--max-scenes N] [--views V] --json
    e3grasp eval --toy 2 --method baseline --json      # in-memory toy scenes, no dataset needed
    e3grasp eval --data DIR --split seen --method labels --json   # ground-truth labels: the ceiling
"""

from __future__ import annotations

import argparse
import inspect
import json
import sys
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any, Protocol

import numpy as np

from model.gripper import voxel_downsample
from model.types import DetectionResult, DetectOptions
from training.eval.primitives import table_block
from training.eval.view_eval import EvalConfig, SceneObject, ViewResult, contact_radius_for, evaluate_view

__all__ = ["EvalSummary", "GraspMethod", "LabelOracle", "evaluate_method", "main", "view_table_points"]

# Surface samples requested per object model (≈ 1 point per mm² on a 10 cm object).
MODEL_POINTS = 50000
# Methods may return many grasps: the evaluator does its own NMS and top-k, as graspnetAPI does.
EVAL_DETECT_OPTIONS = DetectOptions(max_grasps=1000, workspace="none")  # synthetic AP stays comparable


class GraspMethod(Protocol):
    """Anything with the detector's ``detect`` signature (GraspDetector, AntipodalBaseline)."""

    def detect(
        self,
        rgb: np.ndarray,
        depth: np.ndarray,
        intrinsics: Any,
        depth_scale: float = 0.001,
        options: DetectOptions | None = None,
    ) -> DetectionResult: ...


@dataclass
class EvalSummary:
    """Accumulated results over views."""

    mu_grid: tuple[float, ...]
    precisions: list[np.ndarray] = field(default_factory=list)
    counts: dict[str, int] = field(default_factory=dict)
    seconds_method: float = 0.0
    seconds_scoring: float = 0.0
    scenes: set[int] = field(default_factory=set)

    def add(self, scene_id: int, result: ViewResult, method_s: float, scoring_s: float) -> None:
        """Add one view's result."""
        self.precisions.append(result.precision)
        self.scenes.add(scene_id)
        self.seconds_method += method_s
        self.seconds_scoring += scoring_s
        extra = {
            "colliding": int(result.colliding.sum()),
            "empty": int(result.empty.sum()),
            "force_closure_1.2": int(np.count_nonzero(result.qualities > 0)),
        }
        for key, value in {**result.counts, **extra}.items():
            self.counts[key] = self.counts.get(key, 0) + int(value)

    def ap_per_mu(self) -> np.ndarray:
        """(len(mu_grid),) AP per μ as fractions (0 when no view was evaluated)."""
        if not self.precisions:
            return np.zeros(len(self.mu_grid))
        return np.stack(self.precisions).mean(axis=(0, 1))

    def to_dict(self) -> dict[str, Any]:
        """JSON report: AP, AP0.8, AP0.4 and per-μ AP in percent, counts, seconds."""
        per_mu = self.ap_per_mu()
        index = {round(mu, 3): k for k, mu in enumerate(self.mu_grid)}

        def pct(value: float) -> float:
            return round(100.0 * float(value), 3)

        return {
            "AP": pct(per_mu.mean()),
            "AP0.8": pct(per_mu[index[0.8]]) if 0.8 in index else None,
            "AP0.4": pct(per_mu[index[0.4]]) if 0.4 in index else None,
            "per_mu_AP": {f"{mu:g}": pct(v) for mu, v in zip(self.mu_grid, per_mu, strict=True)},
            "units": "percent (x100 of graspnetAPI's fractions)",
            "mu_grid_note": "graspnetAPI code grid 0.2..1.2; the paper text says 0.2..1.0",
            "scenes": len(self.scenes),
            "views": len(self.precisions),
            "counts": dict(self.counts),
            "seconds": {
                "method": round(self.seconds_method, 3),
                "scoring": round(self.seconds_scoring, 3),
                "per_view_method": round(self.seconds_method / max(len(self.precisions), 1), 4),
            },
        }


def view_table_points(view: Any, table: np.ndarray) -> np.ndarray | None:
    """The table block (table frame) in this view's camera frame, or None if the view has no table.

    Accepts, in order: ``view.table_pose`` (4×4 table → camera), ``view.camera_pose`` (4×4 camera →
    table frame, as GraspNet's cam0_wrt_table · camera pose: the block sits exactly where graspnetAPI
    puts it), or ``view.table_plane`` ((a, b, c, d), a·x + b·y + c·z + d = 0 in the camera frame; the
    block is then centred under the optical axis).
    """
    pose = getattr(view, "table_pose", None)
    if pose is None and getattr(view, "camera_pose", None) is not None:
        pose = np.linalg.inv(np.asarray(view.camera_pose, dtype=np.float64))
    if pose is None and getattr(view, "table_plane", None) is not None:
        pose = _plane_to_pose(np.asarray(view.table_plane, dtype=np.float64))
    if pose is None:
        return None
    pose = np.asarray(pose, dtype=np.float64)
    return table @ pose[:3, :3].T + pose[:3, 3]


def _plane_to_pose(plane: np.ndarray) -> np.ndarray:
    """A table → camera pose whose z axis is the plane normal (towards the camera), origin on the plane
    under the optical axis."""
    normal, d = plane[:3], float(plane[3])
    scale = np.linalg.norm(normal)
    normal, d = normal / scale, d / scale
    if d < 0:  # the camera (origin) must be on the normal's side: n·0 + d > 0
        normal, d = -normal, -d
    # Where the optical axis meets the plane (fallback: the foot of the perpendicular from the origin).
    origin = -d * normal if abs(normal[2]) < 1e-6 else np.array([0.0, 0.0, -d / normal[2]])
    x = np.cross([0.0, 1.0, 0.0], normal)
    if np.linalg.norm(x) < 1e-6:
        x = np.array([1.0, 0.0, 0.0])
    x /= np.linalg.norm(x)
    pose = np.eye(4)
    pose[:3, :3] = np.stack([x, np.cross(normal, x), normal], axis=1)
    pose[:3, 3] = origin
    return pose


class _ModelCache:
    """Object models (object frame), their 8 mm voxels and contact radius, loaded once per object id."""

    def __init__(self, layout: Any, voxel: float, contact_radius: float) -> None:
        self.layout = layout
        self.voxel = voxel
        self.contact_radius = contact_radius
        self._cache: dict[int, tuple[np.ndarray, np.ndarray, np.ndarray, float]] = {}

    def _model(self, object_id: int) -> tuple[np.ndarray, np.ndarray]:
        reader = self.layout.object_model
        # Readers that sample meshes take a point count: ask for a dense surface (force closure).
        if "num_points" in inspect.signature(reader).parameters:
            return reader(object_id, num_points=MODEL_POINTS)
        return reader(object_id)

    def scene_object(self, object_id: int, pose: np.ndarray) -> SceneObject:
        if object_id not in self._cache:
            points, normals = self._model(object_id)
            points = np.asarray(points, dtype=np.float64)
            self._cache[object_id] = (
                points,
                np.asarray(normals, dtype=np.float64),
                voxel_downsample(points, self.voxel),
                contact_radius_for(points, self.contact_radius),
            )
        points, normals, voxels, radius = self._cache[object_id]
        r, t = pose[:3, :3], pose[:3, 3]
        return SceneObject(object_id, points @ r.T + t, normals @ r.T, voxels @ r.T + t, radius)


def _pick_views(view_ids: Sequence[int], max_views: int | None) -> list[int]:
    """Up to ``max_views`` view ids spread evenly over the scene (all if None)."""
    ids = list(view_ids)
    if max_views is None or max_views >= len(ids):
        return ids
    picks = np.linspace(0, len(ids) - 1, max(max_views, 1)).round().astype(int)
    return [ids[i] for i in sorted(set(picks.tolist()))]


def evaluate_method(
    layout: Any,
    method: GraspMethod,
    scene_ids: Sequence[int],
    max_views: int | None = None,
    config: EvalConfig = EvalConfig(),
    options: DetectOptions = EVAL_DETECT_OPTIONS,
    progress: Callable[[str], None] | None = None,
) -> EvalSummary:
    """Run ``method`` on every chosen view and score it.

    Args:
        layout: a dataset reader (``view_ids``, ``load_view``, ``object_model``; see training/dataset.py).
        method: the detector or the baseline.
        scene_ids: scenes to evaluate.
        max_views: views per scene (evenly spread), all if None.
        config: recipe constants.
        options: detection options passed to the method.
        progress: optional callback receiving one line per view.

    Returns:
        The accumulated :class:`EvalSummary`.
    """
    summary = EvalSummary(mu_grid=tuple(config.mu_grid))
    models = _ModelCache(layout, config.model_voxel, config.contact_radius)
    table = table_block()
    for scene_id in scene_ids:
        for ann_id in _pick_views(layout.view_ids(scene_id), max_views):
            view = layout.load_view(scene_id, ann_id)
            start = time.perf_counter()
            if isinstance(method, LabelOracle):
                detected = method.detect_view(layout, scene_id, ann_id)
            else:
                detected = method.detect(view.rgb, view.depth, view.intrinsics, view.depth_scale, options)
            method_s = time.perf_counter() - start
            poses = np.asarray(view.object_poses, dtype=np.float64).reshape(-1, 4, 4)
            objects = [models.scene_object(int(i), p) for i, p in zip(view.object_ids, poses, strict=True)]
            result = evaluate_view(detected.grasps, objects, view_table_points(view, table), config)
            summary.add(scene_id, result, method_s, time.perf_counter() - start - method_s)
            if progress is not None:
                ap = 100 * result.precision.mean()
                progress(f"scene {scene_id} view {ann_id}: AP {ap:.1f} ({result.counts['evaluated']} grasps)")
    return summary


class LabelOracle:
    """The dataset's own ground-truth grasps as a "method": the ceiling, and a convention check.

    Scores are 1.1 − μ (GraspNet's label score). If labels and evaluator agree on the gripper
    convention (jaws close at t + depth · approach), nearly all evaluated label grasps succeed.
    """

    model_id = "ground-truth-labels"

    def __init__(self, max_friction: float = 1.2, max_per_object: int = 500) -> None:
        self.max_friction = max_friction
        self.max_per_object = max_per_object

    def detect_view(self, layout: Any, scene_id: int, ann_id: int) -> DetectionResult:
        """The view's label grasps (camera frame) as a detection result."""
        grasps = layout.load_grasps(
            scene_id, ann_id, max_per_object=self.max_per_object, max_friction=self.max_friction
        )
        return DetectionResult(grasps=grasps, options=EVAL_DETECT_OPTIONS, model_id=self.model_id)


def _load_method(name: str, weights: str | None, precision: str = "fp32", regions: int | None = None) -> Any:
    if name == "labels":
        return LabelOracle()
    if name == "baseline":
        from model.baseline import AntipodalBaseline

        return AntipodalBaseline()
    from model.detector import GraspDetector  # lazy: torch only for the model
    from model.precision import apply_precision

    return apply_precision(GraspDetector.from_weights(weights, regions=regions), precision)


def _load_layout(args: argparse.Namespace) -> tuple[Any, list[int]]:
    if args.toy:
        from training.eval.toy_scene import ToyLayout

        layout: Any = ToyLayout(n_scenes=args.toy, n_objects=5, n_views=args.views or 2, seed=args.seed)
        return layout, layout.scene_ids()
    from training.dataset import GraspNetLayout  # the dataset reader (GraspNet-1Billion layout)

    layout = GraspNetLayout(args.data, camera=args.camera)
    return layout, list(layout.scene_ids(args.split))


def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="e3grasp eval", description="GraspNet-style AP evaluation.")
    source = parser.add_mutually_exclusive_group(required=True)
    source.add_argument("--data", help="dataset root (GraspNet-1Billion layout)")
    source.add_argument("--toy", type=int, metavar="N", help="use N in-memory toy scenes instead (smoke run)")
    parser.add_argument("--split", default="seen", help="dataset split: seen | novel (| similar)")
    parser.add_argument("--camera", default="realsense", help="camera folder of the dataset")
    parser.add_argument(
        "--method",
        choices=("model", "baseline", "labels"),
        default="model",
        help="model (E3GNet), baseline (analytic antipodal) or labels (the dataset's ground truth: the ceiling)",
    )
    parser.add_argument("--weights", help="safetensors weights (default: the shipped weights)")
    parser.add_argument(
        "--precision",
        choices=("fp32", "bf16", "int8", "auto"),
        default="fp32",
        help="the model's dense-pass precision (model/precision.py); auto: the service's default on this host "
        "(bf16 with native bf16, else fp32 in onnxruntime)",
    )
    parser.add_argument("--regions", type=int, help="the model's region centres per frame (default: its own, 64)")
    parser.add_argument("--max-scenes", type=int, help="evaluate only the first N scenes of the split")
    parser.add_argument("--views", type=int, help="views per scene, evenly spread (default: all)")
    parser.add_argument("--seed", type=int, default=0, help="toy-scene seed")
    parser.add_argument("--json", action="store_true", help="print one JSON object")
    parser.add_argument("--quiet", action="store_true", help="no per-view progress on stderr")
    return parser


def main(argv: list[str] | None = None) -> int:
    """``e3grasp eval`` entry point; returns the exit code."""
    args = _parser().parse_args(argv)
    for name in ("max_scenes", "views", "toy", "regions"):
        value = getattr(args, name)
        if value is not None and value < 1:
            print(f"e3grasp eval: --{name.replace('_', '-')} must be >= 1, got {value}", file=sys.stderr)
            return 2
    start = time.perf_counter()
    try:
        layout, scene_ids = _load_layout(args)
    except (OSError, RuntimeError, ValueError) as exc:  # DatasetError is a RuntimeError
        print(f"e3grasp eval: cannot read the dataset: {exc}", file=sys.stderr)
        return 2
    if args.max_scenes is not None:
        scene_ids = scene_ids[: args.max_scenes]
    if not scene_ids:
        print(f"e3grasp eval: no scenes in split {args.split!r}", file=sys.stderr)
        return 2
    try:
        method = _load_method(args.method, args.weights, args.precision, args.regions)
    except (OSError, RuntimeError, ValueError) as exc:  # WeightsError and PrecisionError name the cause
        print(f"e3grasp eval: cannot load the {args.method}: {exc}", file=sys.stderr)
        return 2

    def progress(line: str) -> None:
        print(line, file=sys.stderr)

    summary = evaluate_method(layout, method, scene_ids, args.views, progress=None if args.quiet else progress)
    report = {
        "method": args.method,
        "model_id": getattr(method, "model_id", args.method),
        "data": "toy" if args.toy else args.data,
        "split": "toy" if args.toy else args.split,
        **summary.to_dict(),
    }
    report["seconds"]["total"] = round(time.perf_counter() - start, 3)
    if args.json:
        print(json.dumps(report))
    else:
        print(f"{report['method']} on {report['split']} ({report['scenes']} scenes, {report['views']} views)")
        print(f"  AP {report['AP']:.2f}  AP0.8 {report['AP0.8']:.2f}  AP0.4 {report['AP0.4']:.2f}")
        print("  per mu: " + "  ".join(f"{k}: {v:.2f}" for k, v in report["per_mu_AP"].items()))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
