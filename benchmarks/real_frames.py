"""``e3grasp bench real``: how good the top grasps are on the real frames, model beside the baseline (JSON).

Every set under ``../shared/data/real`` (found from its ``manifest.json``, or from folders holding an
``intrinsics.json``) is run through the detector and, side by side in the same run, through the analytic
antipodal baseline (``model/baseline.py``). Each of the top-k grasps is judged by DESIGN §6.1
(:mod:`benchmarks.real_judge`): collision, empty, table, off-object, else good. "On an object" uses the
frame's object mask where it ships one (gqcnn ``objmask.png``); elsewhere (nvlabs) §6.1's fallback, points
more than 1.5 cm above the dominant plane inside the image hull of its inliers, which is how the held-back
frames are judged. ``--objects points`` instead rasterises the segmented object cloud nvlabs ships
(``object_points.npy``) into a depth-consistent mask (:func:`benchmarks.real_judge.mask_from_object_points`).

Reported per frame and per set and in total: top-1 good (what a robot executes) and the good share of the
top k (missing grasps count as not good). The data folder resolves against the repository's parent
(``../shared`` beside the clone), or ``--data``. The frames are third-party; nothing of them is copied.

Methods: ``model`` is the network with ``workspace="none"`` and ``rank="model"`` (``--workspace`` /
``--rank`` change that base); ``model+auto``, ``model+geometry`` and ``model+auto+geometry`` add
``workspace="auto"`` and/or ``rank="geometry"``. ``--variants`` picks them (default ``model,model+auto``:
the raw network and the shipped default; ``all`` = all four). ``baseline`` is the analytic baseline with
its plain options (``workspace="none"``), the reference of issue 12.

Example:
    e3grasp bench real --set gqcnn_single_object --weights runs/new.safetensors --output real.json
    e3grasp bench real --variants all
"""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from benchmarks.real_judge import (
    VERDICTS,
    JudgeConfig,
    JudgeScene,
    build_scene,
    judge_grasps,
    mask_from_object_points,
)
from model.types import CameraIntrinsics, DetectionResult, DetectOptions

REPO_ROOT = Path(__file__).resolve().parents[1]
REAL = REPO_ROOT.parent / "shared" / "data" / "real"

# A method maps one loaded frame to a detection result (the model with some options, or the baseline).
Method = Callable[["RealFrame"], DetectionResult]


@dataclass
class RealFrame:
    """One real RGB-D frame with what the judge needs.

    Attributes:
        set_name: the set (top-level folder), e.g. ``gqcnn_single_object``.
        name: the frame's folder name.
        rgb: (H, W, 3) uint8 RGB.
        depth: (H, W) raw depth in sensor units.
        depth_scale: metres per depth unit.
        intrinsics: the frame's intrinsics.
        object_mask: (H, W) bool object mask (shipped, or rasterised from the object cloud), or None.
        object_mask_source: ``"objmask"``, ``"object_points"`` or ``"none"``.
    """

    set_name: str
    name: str
    rgb: np.ndarray
    depth: np.ndarray
    depth_scale: float
    intrinsics: CameraIntrinsics
    object_mask: np.ndarray | None
    object_mask_source: str

    @property
    def depth_m(self) -> np.ndarray:
        """(H, W) float64 metres, 0 = invalid."""
        d = self.depth.astype(np.float64) * self.depth_scale
        d[~np.isfinite(d) | (d < 0)] = 0.0
        return d


def discover_samples(root: Path) -> list[dict[str, Any]]:
    """Every sample under ``root``: the manifest's entries, plus frame folders the manifest omits.

    Returns:
        Dicts with at least ``id`` (``<set>/<frame>``) and ``folder``; manifest fields kept.
    """
    samples: dict[str, dict[str, Any]] = {}
    manifest = root / "manifest.json"
    if manifest.is_file():
        for entry in json.loads(manifest.read_text()).get("samples", []):
            sample_id = str(entry["id"])
            folder = root / Path(entry.get("intrinsics", f"{sample_id}/intrinsics.json")).parent
            samples[sample_id] = {**entry, "folder": folder}
    for intrinsics in sorted(root.glob("*/*/intrinsics.json")):
        sample_id = f"{intrinsics.parent.parent.name}/{intrinsics.parent.name}"
        samples.setdefault(sample_id, {"id": sample_id, "folder": intrinsics.parent})
    return [samples[k] for k in sorted(samples)]


def load_frame(sample: dict[str, Any], root: Path, object_points: bool = False) -> RealFrame:
    """Read one sample's colour, depth, intrinsics and object mask.

    Args:
        sample: an entry of :func:`discover_samples`.
        root: the real-data folder (manifest paths are relative to it).
        object_points: rasterise a shipped ``object_points.npy`` into the object mask when the frame has
            no mask image (otherwise the judge uses §6.1's above-the-plane fallback).
    """
    folder = Path(sample["folder"])
    meta = json.loads((folder / "intrinsics.json").read_text())

    def path(key: str, default: str) -> Path:
        if key in sample:
            return root / sample[key]
        return folder / meta.get(f"{key}_file", default)

    bgr = cv2.imread(str(path("color", "color.png")), cv2.IMREAD_COLOR)
    depth_path = path("depth", "depth.png")
    depth = np.load(depth_path) if depth_path.suffix == ".npy" else cv2.imread(str(depth_path), cv2.IMREAD_UNCHANGED)
    if bgr is None or depth is None:
        raise FileNotFoundError(f"cannot read the colour or depth image of {folder}")
    scale = float(sample.get("depth_scale", meta.get("depth_scale", 0.001)))
    k = CameraIntrinsics.from_any(meta)
    set_name, name = str(sample["id"]).split("/", 1)
    frame = RealFrame(set_name, name, cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB), depth, scale, k, None, "none")
    mask_path = root / sample["object_mask"] if "object_mask" in sample else folder / "objmask.png"
    points_path = root / sample["object_points"] if "object_points" in sample else folder / "object_points.npy"
    if mask_path.is_file():
        frame.object_mask = cv2.imread(str(mask_path), cv2.IMREAD_GRAYSCALE) > 127
        frame.object_mask_source = "objmask"
    elif object_points and points_path.is_file():
        frame.object_mask = mask_from_object_points(np.load(points_path, allow_pickle=False), frame.depth_m, k)
        frame.object_mask_source = "object_points"
    return frame


def score_method(scene: JudgeScene, result: DetectionResult, top_k: int, judge: JudgeConfig) -> dict[str, Any]:
    """Judge the top-k grasps of one result."""
    grasps = result.grasps[:top_k]
    verdicts = judge_grasps(scene, grasps, judge)
    return {
        "grasps": len(grasps),
        "top1": verdicts[0] if verdicts else "none",
        "top1_good": bool(verdicts) and verdicts[0] == "good",
        "good_of_top_k": verdicts.count("good"),
        "verdicts": verdicts,
        "best_score": float(grasps.scores[0]) if len(grasps) else None,
        "warnings": list(result.warnings),
    }


def summarise(records: Sequence[dict[str, Any]], method: str, top_k: int) -> dict[str, Any]:
    """Totals of one method over some frames: top-1 good count and the good share of the top k."""
    n = len(records)
    rows = [r["methods"][method] for r in records]
    counts = {v: sum(row["verdicts"].count(v) for row in rows) for v in VERDICTS}
    counts["missing"] = sum(top_k - row["grasps"] for row in rows)
    good = sum(row["good_of_top_k"] for row in rows)
    return {
        "frames": n,
        "top1_good": sum(row["top1_good"] for row in rows),
        "top_k_good": good,
        "top_k_share": round(good / (top_k * n), 4) if n else None,
        "verdicts": counts,
    }


def run_benchmark(
    methods: dict[str, Method],
    root: Path = REAL,
    sets: Sequence[str] | None = None,
    top_k: int = 10,
    judge: JudgeConfig = JudgeConfig(),
    object_points: bool = False,
) -> dict[str, Any]:
    """Run every method on every frame of the chosen sets and judge the top-k grasps.

    Args:
        methods: name → callable(frame) → DetectionResult.
        root: the real-data folder.
        sets: set names to keep (None = all).
        top_k: grasps judged per frame.
        judge: §6.1 thresholds.
        object_points: objects of mask-less frames from their ``object_points.npy`` (see :func:`load_frame`).

    Returns:
        The JSON-ready report (``frames``, ``sets``, ``total``).
    """
    samples = discover_samples(root)
    if sets:
        samples = [s for s in samples if str(s["id"]).split("/", 1)[0] in set(sets)]
    if not samples:
        raise FileNotFoundError(f"no real frames under {root} for sets {list(sets or [])}")
    records: list[dict[str, Any]] = []
    for sample in samples:
        frame = load_frame(sample, root, object_points)
        scene = build_scene(frame.depth_m, frame.intrinsics, frame.object_mask, config=judge)
        record: dict[str, Any] = {
            "set": frame.set_name,
            "frame": frame.name,
            "object_from": frame.object_mask_source,
            "plane_found": scene.plane is not None,
            "methods": {},
        }
        for name, method in methods.items():
            record["methods"][name] = score_method(scene, method(frame), top_k, judge)
        records.append(record)
    set_names = sorted({r["set"] for r in records})
    return {
        "frames": records,
        "sets": {
            s: {m: summarise([r for r in records if r["set"] == s], m, top_k) for m in methods} for s in set_names
        },
        "total": {m: summarise(records, m, top_k) for m in methods},
    }


def model_method(detector: Any, options: DetectOptions, rgb: str = "as-is") -> Method:
    """A method running the detector with fixed options.

    ``rgb="flat"`` replaces the colour image by flat grey (128) and ``"grey"`` by its luminance: the
    colour ablation of the model card (how much of the result the colour channels carry).
    """

    def run(frame: RealFrame) -> DetectionResult:
        image = frame.rgb
        if rgb == "flat":
            image = np.full_like(frame.rgb, 128)
        elif rgb == "grey":
            luma = cv2.cvtColor(frame.rgb, cv2.COLOR_RGB2GRAY)
            image = np.repeat(luma[..., None], 3, axis=2)
        return detector.detect(image, frame.depth, frame.intrinsics, frame.depth_scale, options)

    return run


def frame_report(detector: Any, folder: Path, top_k: int, on_object_m: float) -> dict[str, Any]:
    """The older nvlabs-only check (kept for ``tests/model/test_shipped_weights.py``): collision-free and
    non-empty with the detector's box gripper, and the jaw line within ``on_object_m`` of the object cloud.
    """
    from model.gripper import GripperGeometry, grasp_collisions
    from model.postprocess import COLLISION_VOXEL, EMPTY_THRESHOLD, observed_cloud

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


VARIANT_TOKENS = {"auto": {"workspace": "auto"}, "geometry": {"rank": "geometry"}}
ALL_VARIANTS = ("model", "model+auto", "model+geometry", "model+auto+geometry")


def variant_options(name: str, base: DetectOptions) -> DetectOptions:
    """Options of a variant name such as ``model+auto+geometry`` (tokens after ``model``)."""
    tokens = name.split("+")
    if tokens[0] != "model" or any(t not in VARIANT_TOKENS for t in tokens[1:]):
        raise SystemExit(f"unknown variant {name!r}: use model[+auto][+geometry] or all")
    changes: dict[str, Any] = {}
    for token in tokens[1:]:
        changes.update(VARIANT_TOKENS[token])
    return base.with_updates(**changes)


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="e3grasp bench real", description=__doc__.split("\n\n")[0])
    p.add_argument("--weights", default=None, help="weights file (default: the bundled weights)")
    p.add_argument("--data", type=Path, default=REAL, help=f"real-data folder (default: {REAL})")
    p.add_argument("--set", action="append", dest="sets", default=None, help="only this set (repeatable)")
    p.add_argument("--top-k", type=int, default=10, help="grasps judged per frame (default 10)")
    p.add_argument("--workspace", choices=("none", "auto"), default=None, help="detector workspace option")
    p.add_argument("--rank", choices=("model", "geometry"), default=None, help="detector ranking option")
    p.add_argument(
        "--variants",
        default="model,model+auto",
        help="comma-separated model variants to run side by side (model, model+auto, model+geometry, "
        "model+auto+geometry) or 'all' (default: model,model+auto); each applies on top of --workspace/--rank",
    )
    p.add_argument(
        "--objects",
        choices=("mask", "points"),
        default="mask",
        help="objects of frames without a mask image: 'mask' = the §6.1 above-the-plane fallback (default), "
        "'points' = rasterise the frame's object_points.npy",
    )
    p.add_argument(
        "--rgb",
        choices=("as-is", "grey", "flat"),
        default="as-is",
        help="colour ablation for the model variants: the frame's colour, its luminance, or flat grey",
    )
    p.add_argument(
        "--precision",
        choices=("fp32", "bf16", "int8", "auto"),
        default="fp32",
        help="the model's dense-pass precision (model/precision.py); auto: the service's default on this host "
        "(bf16 with native bf16, else fp32 in onnxruntime)",
    )
    p.add_argument("--no-baseline", action="store_true", help="skip the analytic baseline")
    p.add_argument("--per-frame", action="store_true", help="keep every grasp's verdict in the frame records")
    p.add_argument("--output", type=Path, default=None, help="also write the JSON here")
    return p


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    from model.detector import GraspDetector
    from model.precision import apply_precision

    detector = apply_precision(GraspDetector.from_weights(args.weights), args.precision)
    plain = DetectOptions(max_grasps=args.top_k, workspace="none", rank="model")
    base = plain.with_updates(workspace=args.workspace or "none", rank=args.rank or "model")
    names = list(ALL_VARIANTS) if args.variants == "all" else args.variants.split(",")
    chosen = {n: variant_options(n, base) for n in names}
    methods: dict[str, Method] = {n: model_method(detector, o, args.rgb) for n, o in chosen.items()}
    if not args.no_baseline:
        from model.baseline import AntipodalBaseline

        chosen["baseline"] = plain
        methods["baseline"] = model_method(AntipodalBaseline(), plain)
    report = run_benchmark(methods, args.data, args.sets, args.top_k, object_points=args.objects == "points")
    if not args.per_frame:
        for record in report["frames"]:
            for row in record["methods"].values():
                row.pop("verdicts")
    out = {
        "benchmark": "real_frames",
        "model_id": detector.model_id,
        "weights": args.weights or "bundled",
        "rgb": args.rgb,
        "top_k": args.top_k,
        "options": {n: {k: o.summary()[k] for k in ("max_grasps", "workspace", "rank")} for n, o in chosen.items()},
        "rules": "DESIGN.md 6.1 (benchmarks/real_judge.py)",
        "objects": "object masks; else above the plane" if args.objects == "mask" else "masks or object_points",
        **report,
    }
    document = json.dumps(out, indent=2)
    if args.output is not None:
        args.output.write_text(document + "\n")
    print(document)
    return 0


if __name__ == "__main__":
    sys.exit(main())
