"""Label-free judging of grasps on a real frame: the rules of DESIGN §6.1, in one place.

Each grasp (GraspNet gripper frame: x approach, y closing, z = x × y the finger height axis, translation
at the jaw line) is judged against the observed point cloud of its frame, first rule that fires wins:

==============  ==================================================================================
verdict         rule
==============  ==================================================================================
``collision``   more than 3 points inside a finger box (x in (−2 cm, depth), w/2 < |y| < w/2 + 1 cm)
                or the palm box (x in (−3 cm, −2 cm), |y| < w/2 + 1 cm), all within |z| ≤ 1 cm
``empty``       fewer than 10 points between the fingers (x in (−2 cm, depth), |y| ≤ w/2, |z| ≤ 1 cm)
``table``       over 80 % of those points within 1 cm of the dominant plane (RANSAC)
``off_object``  under half of them on an object
``good``        otherwise
==============  ==================================================================================

"On an object" is the frame's object mask where it ships one. Without one it is §6.1's fallback: a
point more than 1.5 cm above the dominant plane and inside the workspace mask, or, without a workspace
mask, inside the image hull of the plane's inliers.

Points are the frame's valid depth pixels at full resolution, as §6.1 says "points" (this reproduces the
issue-12 reference counts on the dev set: gqcnn model 2/10 top-1, 12 % top-10; baseline 4/10, 35 %;
nvlabs model 10/10, 95 %). ``JudgeConfig.voxel_size`` voxel-averages the cloud instead (a voxel is "on an
object" when most of its pixels are) for resolution-independent counts. Pure numpy + OpenCV (hull fill).
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np
from e3grasp_client.grasps import Grasps

from model.geometry import depth_to_points
from model.types import CameraIntrinsics

__all__ = [
    "VERDICTS",
    "JudgeConfig",
    "JudgeScene",
    "Plane",
    "build_scene",
    "fit_dominant_plane",
    "judge_grasps",
    "mask_from_object_points",
]

VERDICTS = ("good", "collision", "empty", "table", "off_object")


@dataclass(frozen=True)
class JudgeConfig:
    """The §6.1 thresholds (metres, point counts, fractions).

    Attributes:
        finger_height: gripper height along z; boxes span |z| ≤ finger_height / 2.
        finger_width: finger thickness along y.
        palm_depth: fingers start this far behind the grasp point (x = −palm_depth).
        palm_thickness: the palm spans x in (−palm_depth − palm_thickness, −palm_depth).
        max_colliding_points: a grasp collides with more than this many points inside a finger or the palm.
        min_points_between: a grasp is empty with fewer than this many points between the fingers.
        table_distance: a point within this distance of the dominant plane is on the table.
        max_table_fraction: a grasp is a table grasp when more than this share of its points are on the table.
        min_object_fraction: a grasp is off-object when less than this share of its points are on an object.
        object_height: fallback object rule: points more than this above the plane.
        voxel_size: voxel-average the cloud first (m); None judges every valid pixel.
        plane_threshold: RANSAC inlier distance of the dominant plane.
        plane_iterations: RANSAC hypotheses.
        plane_sample: RANSAC scores hypotheses on this many random points.
        seed: RANSAC seed (the judge is deterministic).
    """

    finger_height: float = 0.02
    finger_width: float = 0.01
    palm_depth: float = 0.02
    palm_thickness: float = 0.01
    max_colliding_points: int = 3
    min_points_between: int = 10
    table_distance: float = 0.01
    max_table_fraction: float = 0.8
    min_object_fraction: float = 0.5
    object_height: float = 0.015
    voxel_size: float | None = None
    plane_threshold: float = 0.01
    plane_iterations: int = 300
    plane_sample: int = 4000
    seed: int = 0


@dataclass(frozen=True)
class Plane:
    """A plane n·p + offset = 0 with the unit normal n facing the camera (the origin is on its + side)."""

    normal: np.ndarray
    offset: float

    def height(self, points: np.ndarray) -> np.ndarray:
        """Signed distance (m) of (P, 3) points, positive on the camera's side."""
        return points @ self.normal + self.offset


@dataclass
class JudgeScene:
    """The observed cloud a frame's grasps are judged against.

    Attributes:
        points: (P, 3) camera-frame points (voxel-averaged when the config says so).
        on_object: (P,) bool, the point lies on an object.
        plane: the dominant plane, or None when RANSAC found none.
        object_source: ``"object_mask"`` or ``"above_plane"`` (the §6.1 fallback).
    """

    points: np.ndarray
    on_object: np.ndarray
    plane: Plane | None
    object_source: str


def fit_dominant_plane(
    points: np.ndarray,
    threshold: float,
    iterations: int,
    sample: int,
    rng: np.random.Generator,
    min_inliers: int = 100,
) -> Plane | None:
    """RANSAC plane with the most inliers, refined by least squares on them; None if too small.

    Args:
        points: (P, 3) points.
        threshold: inlier distance (m).
        iterations: hypotheses (each from three random points).
        sample: hypotheses are scored on this many random points; the refit uses all inliers.
        rng: random generator (deterministic results for a fixed seed).
        min_inliers: fewer inliers than this among the scored points means no plane.

    Returns:
        The plane oriented towards the camera (origin), or None.
    """
    n = len(points)
    if n < 3:
        return None
    scored = points[rng.choice(n, size=min(n, sample), replace=False)]
    best_count, best = 0, None
    for _ in range(iterations):
        a, b, c = scored[rng.choice(len(scored), 3, replace=False)]
        normal = np.cross(b - a, c - a)
        length = np.linalg.norm(normal)
        if length < 1e-9:
            continue
        normal = normal / length
        count = int(np.count_nonzero(np.abs((scored - a) @ normal) < threshold))
        if count > best_count:
            best_count, best = count, (normal, a)
    if best is None or best_count < min(min_inliers, len(scored)):
        return None
    normal, a = best
    inliers = points[np.abs((points - a) @ normal) < threshold]
    centroid = inliers.mean(axis=0)
    # The refit normal is the direction of least spread of the inliers.
    _, _, vt = np.linalg.svd(inliers - centroid, full_matrices=False)
    refined = vt[2] if np.abs(np.abs(vt[2] @ normal) - 1) < 0.1 else normal
    offset = -float(refined @ centroid)
    if offset < 0:  # the camera (origin) must be on the + side
        refined, offset = -refined, -offset
    return Plane(refined.astype(np.float64), offset)


def mask_from_object_points(
    object_points: np.ndarray,
    depth_m: np.ndarray,
    intrinsics: CameraIntrinsics,
    depth_tolerance: float = 0.01,
    dilate_px: int = 3,
) -> np.ndarray:
    """Rasterise a segmented object cloud into an (H, W) object mask of the frame.

    Each object point marks its pixel with its depth; gaps between the projected points are closed by a
    min-filter of ``dilate_px`` pixels, and a pixel belongs to the object only where the observed depth
    agrees with the rasterised object depth within ``depth_tolerance`` (so the dilation cannot spill the
    mask onto the table behind an object's edge).

    Args:
        object_points: (N, 3) camera-frame object points (m).
        depth_m: (H, W) metric depth of the frame, 0 = invalid.
        intrinsics: the frame's intrinsics.
        depth_tolerance: observed vs object depth agreement (m).
        dilate_px: radius of the min-filter that closes gaps between projected points.

    Returns:
        (H, W) bool mask.
    """
    h, w = depth_m.shape
    pts = np.asarray(object_points, dtype=np.float64).reshape(-1, 3)
    pts = pts[np.isfinite(pts).all(axis=1) & (pts[:, 2] > 0)]
    k = intrinsics
    u = np.round(k.fx * pts[:, 0] / pts[:, 2] + k.cx).astype(np.int64)
    v = np.round(k.fy * pts[:, 1] / pts[:, 2] + k.cy).astype(np.int64)
    inside = (u >= 0) & (u < w) & (v >= 0) & (v < h)
    object_depth = np.full((h, w), np.inf, dtype=np.float32)
    np.minimum.at(object_depth, (v[inside], u[inside]), pts[inside, 2].astype(np.float32))
    if dilate_px > 0:
        kernel = np.ones((2 * dilate_px + 1, 2 * dilate_px + 1), np.uint8)
        finite = np.where(np.isfinite(object_depth), object_depth, np.float32(1e6))
        object_depth = cv2.erode(finite, kernel)  # grey erosion = min filter
    return (depth_m > 0) & (np.abs(depth_m - object_depth) < depth_tolerance)


def _hull_mask(pixels: np.ndarray, shape: tuple[int, int]) -> np.ndarray:
    """(H, W) bool mask of the convex hull of (N, 2) (u, v) pixel coordinates."""
    mask = np.zeros(shape, np.uint8)
    if len(pixels) >= 3:
        hull = cv2.convexHull(pixels.astype(np.int32).reshape(-1, 1, 2))
        cv2.fillConvexPoly(mask, hull, 1)
    return mask.astype(bool)


def _voxel_average(points: np.ndarray, flags: np.ndarray, voxel: float) -> tuple[np.ndarray, np.ndarray]:
    """Voxel centroids of (P, 3) points and, per voxel, whether most of its points carry ``flags``."""
    cells = np.floor((points - points.min(axis=0)) / voxel).astype(np.int64)
    dims = cells.max(axis=0) + 1
    keys = (cells[:, 0] * dims[1] + cells[:, 1]) * dims[2] + cells[:, 2]
    _, inverse, counts = np.unique(keys, return_inverse=True, return_counts=True)
    sums = np.stack([np.bincount(inverse, weights=points[:, i], minlength=len(counts)) for i in range(3)], axis=1)
    share = np.bincount(inverse, weights=flags.astype(np.float64), minlength=len(counts)) / counts
    return sums / counts[:, None], share > 0.5


def build_scene(
    depth_m: np.ndarray,
    intrinsics: CameraIntrinsics,
    object_mask: np.ndarray | None = None,
    workspace_mask: np.ndarray | None = None,
    config: JudgeConfig = JudgeConfig(),
) -> JudgeScene:
    """The judge's cloud of one frame: points, the dominant plane and each point's on-object flag.

    Args:
        depth_m: (H, W) metric depth, 0 or non-finite = invalid.
        intrinsics: the frame's intrinsics.
        object_mask: (H, W) bool object mask, if the frame ships one.
        workspace_mask: (H, W) bool workspace mask for the fallback object rule, if any.
        config: thresholds.

    Returns:
        A :class:`JudgeScene`.
    """
    depth = np.where(np.isfinite(depth_m) & (depth_m > 0), depth_m, 0.0).astype(np.float64)
    k = intrinsics
    point_map = depth_to_points(depth, k.fx, k.fy, k.cx, k.cy)
    valid = depth > 0
    vs, us = np.nonzero(valid)
    points = point_map[valid]
    rng = np.random.default_rng(config.seed)
    plane = fit_dominant_plane(points, config.plane_threshold, config.plane_iterations, config.plane_sample, rng)
    if object_mask is not None:
        on_object = np.asarray(object_mask, dtype=bool)[vs, us]
        source = "object_mask"
    else:
        source = "above_plane"
        if plane is None:
            on_object = np.zeros(len(points), dtype=bool)
        else:
            height = plane.height(points)
            if workspace_mask is not None:
                region = np.asarray(workspace_mask, dtype=bool)
            else:
                inlier = np.abs(height) < config.plane_threshold
                region = _hull_mask(np.stack([us[inlier], vs[inlier]], axis=1), depth.shape)
            on_object = (height > config.object_height) & region[vs, us]
    if config.voxel_size is not None and len(points):
        points, on_object = _voxel_average(points, on_object, config.voxel_size)
    return JudgeScene(points=points, on_object=on_object, plane=plane, object_source=source)


def judge_grasps(scene: JudgeScene, grasps: Grasps, config: JudgeConfig = JudgeConfig()) -> list[str]:
    """One §6.1 verdict per grasp (one of :data:`VERDICTS`), in the grasps' order.

    Args:
        scene: the frame's cloud from :func:`build_scene`.
        grasps: grasps in the same camera frame (``widths``, ``depths``, ``rotations``, ``translations``).
        config: thresholds.

    Example:
        >>> import numpy as np
        >>> scene = JudgeScene(np.zeros((0, 3)), np.zeros(0, bool), None, "object_mask")
        >>> judge_grasps(scene, Grasps([1.0], [0.05], [[0, 0, 0.5]], [np.eye(3)], depths=[0.02]))
        ['empty']
    """
    pts = scene.points
    height_above = scene.plane.height(pts) if scene.plane is not None else None
    half_h = config.finger_height / 2
    x_palm = -config.palm_depth
    x_back = x_palm - config.palm_thickness
    verdicts: list[str] = []
    for i in range(len(grasps)):
        rot, t = grasps.rotations[i], grasps.translations[i]
        half_w, depth = float(grasps.widths[i]) / 2, float(grasps.depths[i])
        # Cheap sphere crop around the gripper before the exact box tests.
        reach = np.sqrt(max(depth, 0.0, -x_back) ** 2 + (half_w + config.finger_width) ** 2 + half_h**2)
        near = np.flatnonzero(np.sum((pts - t) ** 2, axis=1) <= reach**2)
        local = (pts[near] - t) @ rot
        x, abs_y, abs_z = local[:, 0], np.abs(local[:, 1]), np.abs(local[:, 2])
        slab = abs_z <= half_h
        outer = abs_y < half_w + config.finger_width
        along = slab & (x > x_palm) & (x < depth)
        fingers = along & outer & (abs_y > half_w)
        palm = slab & outer & (x > x_back) & (x <= x_palm)
        between = along & (abs_y <= half_w)
        count = int(np.count_nonzero(between))
        if np.count_nonzero(fingers) > config.max_colliding_points or (
            np.count_nonzero(palm) > config.max_colliding_points
        ):
            verdicts.append("collision")
        elif count < config.min_points_between:
            verdicts.append("empty")
        elif height_above is not None and (
            np.count_nonzero(np.abs(height_above[near][between]) < config.table_distance)
            > config.max_table_fraction * count
        ):
            verdicts.append("table")
        elif np.count_nonzero(scene.on_object[near][between]) < config.min_object_fraction * count:
            verdicts.append("off_object")
        else:
            verdicts.append("good")
    return verdicts
