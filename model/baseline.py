"""Analytic antipodal grasp sampler on the observed point cloud: the no-learning baseline.

It has the detector's ``detect(rgb, depth, intrinsics, depth_scale, options)`` signature and returns
a :class:`model.types.DetectionResult`, so the evaluator scores it exactly like E3GNet. Steps:

1. back-project the depth image; surface normals from central differences of the point map
   (oriented towards the camera, dropped across depth jumps);
2. remove the dominant plane (RANSAC) when it holds a large share of the points: the table;
3. voxel-downsample the rest and pick seed points;
4. antipodal pairs: point pairs within the gripper stroke whose outward normals oppose each other
   along the line joining them (dex-net's two-contact criterion, tested at μ = ``max_friction``);
5. each pair becomes GraspNet-frame grasps: closing axis = the pair's line, jaw centre = its midpoint,
   approach from the camera's side (plus tilts about the closing axis), a few depths;
6. score = cos of the worse contact angle, rescaled to [0, 1]; the same box-gripper collision and
   empty check against the observed cloud as the detector's post-processing, width clip, grasp NMS.

The RGB image is not used. Single views rarely show both sides of an object, so pairs come mostly
from surfaces seen at grazing angles (cylinder flanks, box sides): that is the baseline's weakness.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass
from typing import Any

import numpy as np
from e3grasp_client.grasps import Grasps

from model.antipodal import estimate_normals  # shared with the detector's geometric ranking
from model.geometry import depth_to_points
from model.gripper import GripperGeometry
from model.postprocess import apply_workspace, collision_checked_nms, grasp_nms
from model.sensor_check import SensorDepth, recheck_leading
from model.types import CameraIntrinsics, DetectionResult, DetectOptions, InputError

__all__ = ["AntipodalBaseline", "BaselineConfig", "estimate_normals", "remove_dominant_plane"]


@dataclass(frozen=True)
class BaselineConfig:
    """Knobs of the antipodal sampler (metres, degrees).

    Attributes:
        normal_step: pixel offset of the central differences used for normals.
        max_depth_jump: relative depth change across the normal stencil above which a pixel is an edge.
        plane_threshold: RANSAC inlier distance of the table plane.
        plane_min_fraction: the plane is removed only if it holds at least this share of the points.
        plane_iterations: RANSAC hypotheses.
        seed_voxel: voxel size of the seed points.
        max_seeds: at most this many seeds (random subset).
        max_friction: pairs must be in force closure at this μ (angle ≤ arctan μ).
        min_width / clearance: contact distance range; the jaw opening is distance + 2 · clearance.
        tilts_deg: approach tilts about the closing axis, from the camera-facing approach.
        depths: fingertip depths tried for each pair (m past the grasp point).
        push_in: offsets (m) of the jaw line beyond the contacts' midpoint along the approach: the
            visible contacts lie in front of the object's middle, the best closing line behind them.
        max_pairs: best pairs kept before building grasps.
        seed: random seed (seeds subset, RANSAC).
    """

    normal_step: int = 2
    max_depth_jump: float = 0.03
    plane_threshold: float = 0.008
    plane_min_fraction: float = 0.2
    plane_iterations: int = 150
    seed_voxel: float = 0.006
    max_seeds: int = 600
    max_friction: float = 1.0
    min_width: float = 0.005
    clearance: float = 0.01
    tilts_deg: tuple[float, ...] = (0.0, -30.0, 30.0)
    depths: tuple[float, ...] = (0.02,)
    push_in: tuple[float, ...] = (0.02, 0.01, 0.0)
    max_pairs: int = 400
    seed: int = 0


def remove_dominant_plane(
    points: np.ndarray, threshold: float, min_fraction: float, iterations: int, rng: np.random.Generator
) -> np.ndarray:
    """Mask of the points that are *not* on (or behind) the dominant plane, by RANSAC.

    If the best plane holds less than ``min_fraction`` of the points, nothing is removed.
    """
    n = len(points)
    keep = np.ones(n, dtype=bool)
    if n < 3:
        return keep
    sample = points[rng.choice(n, size=min(n, 3000), replace=False)]
    best_count, best = 0, None
    for _ in range(iterations):
        a, b, c = sample[rng.choice(len(sample), 3, replace=False)]
        normal = np.cross(b - a, c - a)
        norm = np.linalg.norm(normal)
        if norm < 1e-9:
            continue
        normal /= norm
        count = int(np.count_nonzero(np.abs((sample - a) @ normal) < threshold))
        if count > best_count:
            best_count, best = count, (normal, a)
    if best is None or best_count < min_fraction * len(sample):
        return keep
    normal, a = best
    if normal @ a > 0:  # orient towards the camera (origin)
        normal = -normal
    # Objects stand on the camera's side of the table; anything within the band or behind it goes.
    return (points - a) @ normal > 1.25 * threshold


def _validated_frame(depth: np.ndarray, intrinsics: Any, depth_scale: float) -> tuple[np.ndarray, CameraIntrinsics]:
    k = CameraIntrinsics.from_any(intrinsics)
    d = np.asarray(depth)
    if d.ndim != 2:
        raise InputError("depth", f"must be a 2-D (H, W) array, got shape {d.shape}")
    scale = float(depth_scale)
    if not math.isfinite(scale) or scale <= 0:
        raise InputError("depth_scale", f"must be finite and > 0, got {depth_scale}")
    metric = d.astype(np.float64) * scale
    metric[~np.isfinite(metric) | (metric < 0)] = 0.0
    return metric, k


class AntipodalBaseline:
    """The analytic baseline, with the detector's ``detect`` signature.

    Example:
        >>> baseline = AntipodalBaseline()
        >>> baseline.model_id
        'antipodal-baseline'
    """

    model_id = "antipodal-baseline"

    def __init__(self, config: BaselineConfig = BaselineConfig(), gripper: GripperGeometry = GripperGeometry()):
        self.config = config
        self.gripper = gripper

    def detect(
        self,
        rgb: np.ndarray | None,  # noqa: ARG002 - geometry only; kept for the detector's signature
        depth: np.ndarray,
        intrinsics: Any,
        depth_scale: float = 0.001,
        options: DetectOptions | None = None,
    ) -> DetectionResult:
        """Sample, score and filter antipodal grasps in one frame.

        Args:
            rgb: ignored (the baseline is geometric).
            depth: (H, W) depth in sensor units, 0 = invalid.
            intrinsics: anything ``CameraIntrinsics.from_any`` accepts.
            depth_scale: metres per depth unit.
            options: width range, NMS thresholds, ``max_grasps``, ``collision_check``, the workspace box and
                ``workspace="auto"``, ``extrinsics`` (``grasps_base``); ``rank`` and the pixel masks are ignored.

        Returns:
            :class:`DetectionResult` with grasps sorted by descending score (camera frame).
        """
        start = time.perf_counter()
        options = options or DetectOptions()
        cfg = self.config
        rng = np.random.default_rng(cfg.seed)
        depth_m, k = _validated_frame(depth, intrinsics, depth_scale)
        point_map = depth_to_points(depth_m, k.fx, k.fy, k.cx, k.cy)
        valid = depth_m > 0
        normal_map = estimate_normals(point_map, valid, cfg.normal_step, cfg.max_depth_jump)
        cloud = point_map[valid]

        has_normal = np.all(np.isfinite(normal_map), axis=-1)
        points, normals = point_map[has_normal], normal_map[has_normal]
        if len(points):
            off_plane = remove_dominant_plane(
                points, cfg.plane_threshold, cfg.plane_min_fraction, cfg.plane_iterations, rng
            )
            points, normals = points[off_plane], normals[off_plane]
        seeds, seed_normals = _voxel_seeds(points, normals, cfg.seed_voxel, cfg.max_seeds, rng)
        sampled = time.perf_counter()

        max_gap = options.max_width - 2 * cfg.clearance
        pairs, quality = _antipodal_pairs(seeds, seed_normals, cfg.min_width, max_gap, cfg.max_friction)
        pairs, quality = pairs[: cfg.max_pairs], quality[: cfg.max_pairs]
        grasps = _pairs_to_grasps(seeds, pairs, quality, cfg, options)
        warnings: list[str] = []
        grasps = apply_workspace(grasps, depth_m, k, options, warnings)  # workspace_box, workspace="auto"
        if len(grasps) and options.collision_check:
            grasps = grasps[
                collision_checked_nms(cloud, grasps, self.gripper, options.nms_distance, options.nms_angle_deg)
            ]
        else:
            grasps = grasps[grasp_nms(grasps, options.nms_distance, options.nms_angle_deg)]
        grasps = grasps[grasps.scores >= options.min_score]
        if len(grasps) and options.collision_check:  # the detector's re-check of its leading grasps, too
            sensor = SensorDepth(depth_m, 1.0, k, np.finfo(np.float32).tiny, np.inf)
            grasps = recheck_leading(sensor, grasps, options.max_grasps, self.gripper)
        else:
            grasps = grasps[: options.max_grasps]
        grasps.frame_id = options.frame_id
        end = time.perf_counter()
        timings = {
            "sampling": 1e3 * (sampled - start),
            "grasps": 1e3 * (end - sampled),
            "total": 1e3 * (end - start),
        }
        grasps_base = (
            grasps.transformed(options.extrinsics, options.base_frame_id) if options.extrinsics is not None else None
        )
        return DetectionResult(
            grasps=grasps,
            options=options,
            model_id=self.model_id,
            timings_ms=timings,
            warnings=warnings,
            grasps_base=grasps_base,
        )


def _voxel_seeds(
    points: np.ndarray, normals: np.ndarray, voxel: float, max_seeds: int, rng: np.random.Generator
) -> tuple[np.ndarray, np.ndarray]:
    """One seed per occupied voxel (the point nearest the voxel's centroid), at most ``max_seeds``."""
    if len(points) == 0:
        return np.zeros((0, 3)), np.zeros((0, 3))
    cells = np.floor((points - points.min(axis=0)) / voxel).astype(np.int64)
    dims = cells.max(axis=0) + 1
    keys = (cells[:, 0] * dims[1] + cells[:, 1]) * dims[2] + cells[:, 2]
    _, first = np.unique(keys, return_index=True)
    if len(first) > max_seeds:
        first = rng.choice(first, size=max_seeds, replace=False)
    # A pixel's central-difference normal is already smoothed over its stencil: no averaging here.
    return points[first], normals[first]


def _antipodal_pairs(
    points: np.ndarray, normals: np.ndarray, min_gap: float, max_gap: float, max_friction: float
) -> tuple[np.ndarray, np.ndarray]:
    """Pairs (i, j) whose outward normals oppose along the line i→j; best (highest cosine) first.

    Returns:
        (M, 2) index pairs and (M,) the cosine of the worse of the two contact angles.
    """
    n = len(points)
    if n < 2:
        return np.zeros((0, 2), dtype=np.int64), np.zeros(0)
    i, j = np.triu_indices(n, k=1)
    line = points[j] - points[i]
    dist = np.linalg.norm(line, axis=1)
    near = (dist >= min_gap) & (dist <= max_gap)
    i, j, line, dist = i[near], j[near], line[near], dist[near]
    u = line / dist[:, None]
    # Outward normals of two jaw contacts point away from each other along the line.
    cos_i = -np.einsum("mk,mk->m", normals[i], u)
    cos_j = np.einsum("mk,mk->m", normals[j], u)
    worst = np.minimum(cos_i, cos_j)
    ok = worst >= math.cos(math.atan(max_friction))
    order = np.argsort(-worst[ok], kind="stable")
    pairs = np.stack([i[ok], j[ok]], axis=1)[order]
    return pairs, worst[ok][order]


def _pairs_to_grasps(
    points: np.ndarray, pairs: np.ndarray, cosines: np.ndarray, cfg: BaselineConfig, options: DetectOptions
) -> Grasps:
    """GraspNet-frame grasps for each pair × tilt × depth."""
    if len(pairs) == 0:
        return Grasps.empty(options.frame_id)
    p, q = points[pairs[:, 0]], points[pairs[:, 1]]
    centre = (p + q) / 2
    closing = (q - p) / np.linalg.norm(q - p, axis=1, keepdims=True)
    view = centre / np.linalg.norm(centre, axis=1, keepdims=True)  # camera -> point
    approach0 = view - np.einsum("mk,mk->m", view, closing)[:, None] * closing
    length = np.linalg.norm(approach0, axis=1, keepdims=True)
    usable = length[:, 0] > 1e-3  # closing axis not along the viewing ray
    approach0 = approach0 / np.maximum(length, 1e-9)
    side = np.cross(closing, approach0)
    width = np.clip(np.linalg.norm(q - p, axis=1) + 2 * cfg.clearance, options.min_width, options.max_width)
    cos_limit = math.cos(math.atan(cfg.max_friction))
    base_score = (cosines - cos_limit) / (1.0 - cos_limit)
    parts = []
    for tilt in cfg.tilts_deg:
        a = math.radians(tilt)
        approach = math.cos(a) * approach0 + math.sin(a) * side
        rotations = np.stack([approach, closing, np.cross(approach, closing)], axis=2)
        # Prefer approaching from the camera's side: small penalty per degree of tilt.
        score = np.clip(base_score * (1.0 - 0.002 * abs(tilt)), 0.0, 1.0)
        for depth in cfg.depths:
            for push in cfg.push_in:
                parts.append(
                    Grasps(
                        score[usable],
                        width[usable],
                        (centre + (push - depth) * approach)[usable],
                        rotations[usable],
                        depths=depth,
                        frame_id=options.frame_id,
                    )
                )
    return Grasps.concatenate(parts)
