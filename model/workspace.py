"""Workspace filters of post-processing: a metric ROI box and ``workspace="auto"`` (the support surface).

A robot cell shows much more than the objects to pick: the robot's own fingers, bin walls, shelves, the
floor beyond the table. ``auto`` keeps only grasps on things standing on the dominant support surface:

1. RANSAC finds the plane holding most of the observed points within :data:`SUPPORT_BAND_M` (a table
   or a bin floor). With extrinsics the plane must face the base frame's +z within
   :data:`MAX_TILT_FROM_UP_DEG`, so a wall cannot win. It must hold :data:`MIN_SUPPORT_FRACTION` of the
   valid points, else there is no support plane and nothing is dropped (the caller warns).
2. Its extent is the largest connected region of inlier pixels (so coplanar patches elsewhere in the
   image do not stretch it), as a convex hull in the plane's own 2-D coordinates.
3. Things on it are the connected regions of pixels more than :data:`ABOVE_PLANE_M` above the plane,
   split where the depth jumps by more than :data:`DEPTH_JUMP_M` between neighbours (the occluded side's
   rim pixels are dropped, so occlusion edges separate surfaces). A thing that touches the image border
   is not standing on the surface within its extent: it leaves the view, as the robot's own fingers and
   arm, bin walls and shelves do. A thing smaller than :data:`MIN_THING_AREA_M2` (2 cm × 2 cm, the
   jaw's finger height squared, as the area its pixels cover at their depth) is sensor debris, such as
   the islands that hole-filling leaves along a silhouette, not something to pick.
4. A grasp is kept when its centre stands at least :data:`ABOVE_PLANE_M` above the plane (on the
   camera's side), its foot point on the plane lies inside the hull grown by :data:`EXTENT_MARGIN_M`, and
   its centre's pixel is on (within :data:`THING_DILATE_PX` of) a thing standing on the surface.

The thresholds are physical, not fitted to frames: structured-light and active-stereo depth of a table
at 0.4–1 m is flat to a few mm, so a 1 cm band holds the table and little else; a grasp centre sits
inside the object it closes on, at least ~1 cm above the table for anything a parallel jaw can pick;
the margin lets an object overhang the visible table edge by a few cm (its own footprint hides the
table under it); a 2 cm depth jump between neighbouring pixels is an occlusion edge, not a surface.
This is AnyGrasp's ``lims`` found from the frame instead of set by hand. Pure numpy and OpenCV.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np
from e3grasp_client.grasps import Grasps

from model.geometry import depth_to_points
from model.types import CameraIntrinsics

__all__ = [
    "ABOVE_PLANE_M",
    "EXTENT_MARGIN_M",
    "AutoWorkspace",
    "SupportPlane",
    "auto_workspace",
    "base_up_in_camera",
    "box_keep",
    "fit_support_plane",
]

SUPPORT_BAND_M = 0.01
MIN_SUPPORT_FRACTION = 0.15
MIN_SUPPORT_POINTS = 500
ABOVE_PLANE_M = 0.01
EXTENT_MARGIN_M = 0.03
MAX_TILT_FROM_UP_DEG = 30.0
DEPTH_JUMP_M = 0.02
THING_DILATE_PX = 3
MIN_THING_AREA_M2 = 0.02 * 0.02
BORDER_PX = 2
RANSAC_ITERATIONS = 200
RANSAC_SAMPLE = 3000


@dataclass(frozen=True)
class SupportPlane:
    """A support surface: the plane n·p + offset = 0 (n towards the camera) and its extent.

    Attributes:
        normal: (3,) unit normal, the camera on its + side.
        offset: plane offset (m); the camera's height above the plane.
        origin: (3,) a point of the plane (the inliers' centroid).
        basis: (2, 3) orthonormal in-plane axes.
        hull: (K, 2) convex hull of the inlier region in ``basis`` coordinates (m).
        inlier_fraction: share of the valid points in the extent region.
    """

    normal: np.ndarray
    offset: float
    origin: np.ndarray
    basis: np.ndarray
    hull: np.ndarray
    inlier_fraction: float

    def height(self, points: np.ndarray) -> np.ndarray:
        """(N,) signed height (m) of (N, 3) camera-frame points above the plane."""
        return np.asarray(points, dtype=np.float64) @ self.normal + self.offset

    def inside_extent(self, points: np.ndarray, margin: float = EXTENT_MARGIN_M) -> np.ndarray:
        """(N,) bool: the points' foot points on the plane lie within the hull grown by ``margin``."""
        coords = ((np.asarray(points, dtype=np.float64) - self.origin) @ self.basis.T).astype(np.float32)
        contour = self.hull.astype(np.float32).reshape(-1, 1, 2)
        return np.array([cv2.pointPolygonTest(contour, (float(x), float(y)), True) >= -margin for x, y in coords])

    def supports(self, points: np.ndarray) -> np.ndarray:
        """(N,) bool: the points stand on this surface (above it by ``ABOVE_PLANE_M``, within its extent)."""
        points = np.asarray(points, dtype=np.float64).reshape(-1, 3)
        keep = self.height(points) >= ABOVE_PLANE_M
        if keep.any():
            keep[keep] = self.inside_extent(points[keep])
        return keep


def base_up_in_camera(extrinsics: np.ndarray | None) -> np.ndarray | None:
    """The base frame's +z axis in camera coordinates, from a 4×4 camera-to-base transform (or None)."""
    if extrinsics is None:
        return None
    # p_base = R p_cam + t, so base z in camera coordinates is the third row of R.
    return np.asarray(extrinsics, dtype=np.float64)[2, :3].copy()


def _ransac_plane(
    points: np.ndarray, up: np.ndarray | None, rng: np.random.Generator
) -> tuple[np.ndarray, np.ndarray] | None:
    """(normal, point) of the plane with most points within the band; None if no hypothesis qualifies."""
    sample = points[rng.choice(len(points), size=min(len(points), RANSAC_SAMPLE), replace=False)]
    min_cos = math.cos(math.radians(MAX_TILT_FROM_UP_DEG))
    best_count, best = 0, None
    for _ in range(RANSAC_ITERATIONS):
        a, b, c = sample[rng.choice(len(sample), 3, replace=False)]
        normal = np.cross(b - a, c - a)
        length = np.linalg.norm(normal)
        if length < 1e-9:
            continue
        normal = normal / length
        if up is not None and abs(float(normal @ up)) < min_cos:
            continue
        count = int(np.count_nonzero(np.abs((sample - a) @ normal) < SUPPORT_BAND_M))
        if count > best_count:
            best_count, best = count, (normal, a)
    return best


def fit_support_plane(
    depth_m: np.ndarray, intrinsics: CameraIntrinsics, up: np.ndarray | None = None, seed: int = 0
) -> SupportPlane | None:
    """The dominant support surface of a depth image, or None when there is none.

    Args:
        depth_m: (H, W) metric depth, 0 or non-finite = invalid.
        intrinsics: intrinsics of ``depth_m``.
        up: the base frame's up axis in camera coordinates (:func:`base_up_in_camera`), if known.
        seed: RANSAC seed (results are deterministic).

    Returns:
        A :class:`SupportPlane`, or None when no plane holds ``MIN_SUPPORT_FRACTION`` of the valid points
        in one connected region.
    """
    depth = np.where(np.isfinite(depth_m) & (depth_m > 0), depth_m, 0.0).astype(np.float64)
    valid = depth > 0
    n_valid = int(np.count_nonzero(valid))
    if n_valid < MIN_SUPPORT_POINTS:
        return None
    k = intrinsics
    point_map = depth_to_points(depth, k.fx, k.fy, k.cx, k.cy)
    points = point_map[valid]
    hypothesis = _ransac_plane(points, up, np.random.default_rng(seed))
    if hypothesis is None:
        return None
    normal, a = hypothesis
    inlier_map = valid & (np.abs((point_map - a) @ normal) < SUPPORT_BAND_M)
    # The extent is one connected surface: the largest region of inlier pixels after a small opening.
    opened = cv2.morphologyEx(inlier_map.astype(np.uint8), cv2.MORPH_OPEN, np.ones((3, 3), np.uint8))
    count, labels, stats, _ = cv2.connectedComponentsWithStats(opened, connectivity=8)
    if count < 2:
        return None
    largest = 1 + int(np.argmax(stats[1:, cv2.CC_STAT_AREA]))
    region = point_map[labels == largest]
    if len(region) < max(MIN_SUPPORT_POINTS, MIN_SUPPORT_FRACTION * n_valid):
        return None
    origin = region.mean(axis=0)
    _, _, vt = np.linalg.svd(region - origin, full_matrices=False)
    refined = vt[2]
    offset = -float(refined @ origin)
    if offset < 0:  # the camera (the origin of the camera frame) is on the + side
        refined, offset = -refined, -offset
    basis = vt[:2]
    hull = cv2.convexHull(((region - origin) @ basis.T).astype(np.float32)).reshape(-1, 2)
    return SupportPlane(refined, offset, origin, basis, hull.astype(np.float64), len(region) / n_valid)


@dataclass(frozen=True)
class AutoWorkspace:
    """``workspace="auto"`` of one frame: the support surface and the things standing on it.

    Attributes:
        plane: the support surface.
        things: (H, W) bool, pixels of things standing on it (dilated by ``THING_DILATE_PX``).
        intrinsics: intrinsics of ``things``.
    """

    plane: SupportPlane
    things: np.ndarray
    intrinsics: CameraIntrinsics

    def keep(self, grasps: Grasps) -> np.ndarray:
        """(N,) bool: grasps on things standing on the support surface, within its extent."""
        keep = self.plane.supports(grasps.translations)
        if keep.any():
            k = self.intrinsics
            t = grasps.translations[keep]
            u = np.round(k.fx * t[:, 0] / t[:, 2] + k.cx).astype(np.int64)
            v = np.round(k.fy * t[:, 1] / t[:, 2] + k.cy).astype(np.int64)
            h, w = self.things.shape
            inside = (u >= 0) & (u < w) & (v >= 0) & (v < h)
            on_thing = np.zeros(len(t), dtype=bool)
            on_thing[inside] = self.things[v[inside], u[inside]]
            keep[keep] = on_thing
        return keep


def standing_things(depth_m: np.ndarray, intrinsics: CameraIntrinsics, plane: SupportPlane) -> np.ndarray:
    """(H, W) bool: pixels of the things standing on ``plane`` (see the module docstring, step 3).

    Args:
        depth_m: (H, W) metric depth, 0 = invalid.
        intrinsics: intrinsics of ``depth_m``.
        plane: the support surface.
    """
    depth = np.where(np.isfinite(depth_m) & (depth_m > 0), depth_m, 0.0).astype(np.float64)
    k = intrinsics
    point_map = depth_to_points(depth, k.fx, k.fy, k.cx, k.cy)
    above = (depth > 0) & (plane.height(point_map.reshape(-1, 3)).reshape(depth.shape) > ABOVE_PLANE_M)
    # Occlusion edges: where a 4-neighbour is nearer by more than the jump, this pixel is the occluded
    # surface's rim; dropping it (not the nearer one) cuts the two surfaces apart and keeps the nearer whole.
    edge = np.zeros_like(above)
    dv = np.diff(depth, axis=0)  # depth[v + 1] − depth[v]
    du = np.diff(depth, axis=1)
    edge[1:] |= dv > DEPTH_JUMP_M
    edge[:-1] |= -dv > DEPTH_JUMP_M
    edge[:, 1:] |= du > DEPTH_JUMP_M
    edge[:, :-1] |= -du > DEPTH_JUMP_M
    count, labels = cv2.connectedComponents((above & ~edge).astype(np.uint8), connectivity=4)
    border = np.zeros(depth.shape, dtype=bool)
    b = BORDER_PX
    border[:b], border[-b:], border[:, :b], border[:, -b:] = True, True, True, True
    leaving = np.unique(labels[border & (labels > 0)])
    # Each pixel covers (z / fx) · (z / fy) m² of a fronto-parallel surface at its depth.
    pixel_area = depth**2 / (k.fx * k.fy)
    area = np.bincount(labels.ravel(), weights=pixel_area.ravel(), minlength=count)
    small = np.flatnonzero(area < MIN_THING_AREA_M2)
    things = (labels > 0) & ~np.isin(labels, leaving) & ~np.isin(labels, small)
    size = 2 * THING_DILATE_PX + 1
    return cv2.dilate(things.astype(np.uint8), np.ones((size, size), np.uint8)).astype(bool)


def auto_workspace(
    depth_m: np.ndarray, intrinsics: CameraIntrinsics, up: np.ndarray | None = None, seed: int = 0
) -> AutoWorkspace | None:
    """``workspace="auto"`` of a depth image, or None when it has no support surface (keep everything).

    Args:
        depth_m: (H, W) metric depth, 0 or non-finite = invalid.
        intrinsics: intrinsics of ``depth_m``.
        up: the base frame's up axis in camera coordinates, if known.
        seed: RANSAC seed.
    """
    plane = fit_support_plane(depth_m, intrinsics, up, seed)
    if plane is None:
        return None
    return AutoWorkspace(plane, standing_things(depth_m, intrinsics, plane), intrinsics)


def box_keep(
    grasps: Grasps,
    box: tuple[float, float, float, float, float, float],
    camera_to_frame: np.ndarray | None = None,
) -> np.ndarray:
    """(N,) bool: grasp centres inside an axis-aligned box (x_min, y_min, z_min, x_max, y_max, z_max).

    Args:
        grasps: grasps in the camera frame.
        box: the box in metres, in the camera frame or, with ``camera_to_frame``, in that frame.
        camera_to_frame: optional 4×4 transform of camera points into the box's frame (the extrinsics).
    """
    t = grasps.translations
    if camera_to_frame is not None:
        m = np.asarray(camera_to_frame, dtype=np.float64)
        t = t @ m[:3, :3].T + m[:3, 3]
    lo, hi = np.asarray(box[:3]), np.asarray(box[3:])
    return np.all((t >= lo) & (t <= hi), axis=1)
