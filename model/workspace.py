"""Workspace filters of post-processing: a metric ROI box and ``workspace="auto"`` (the support surface).

A robot cell shows much more than the objects to pick: the robot's own fingers, bin walls, shelves, the
floor beyond the table. ``auto`` (the default of :class:`model.types.DetectOptions`) keeps only grasps on
things standing on the dominant support surface:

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
4. A grasp is kept when its centre's pixel is on (within :data:`THING_DILATE_PX` of) a thing standing on
   the surface, the centre stands at least :data:`ABOVE_PLANE_M` above the plane (on the camera's side)
   and its foot point on the plane lies inside the hull grown by :data:`EXTENT_MARGIN_M`.
5. Fail-safe: ``auto`` is a heuristic and must never leave a robot without an answer. With no support
   plane every grasp is kept (warning). When fewer than :data:`MIN_AUTO_GRASPS` (1) grasps survive on the
   surface after the collision check and NMS, :func:`model.postprocess.postprocess` appends the checked
   grasps from the rest of the view after them, each part in score order (warning naming why). This is
   what saves a pile or a bin wall with objects leaning on it that reaches the image edge: the border
   rule counts it as leaving the view.

The thresholds are physical, not fitted to frames: structured-light and active-stereo depth of a table
at 0.4–1 m is flat to a few mm, so a 1 cm band holds the table and little else; a grasp centre sits
inside the object it closes on, at least ~1 cm above the table for anything a parallel jaw can pick;
the margin lets an object overhang the visible table edge by a few cm (its own footprint hides the
table under it); a 2 cm depth jump between neighbouring pixels is an occlusion edge, not a surface.
This is AnyGrasp's ``lims`` found from the frame instead of set by hand. Pure numpy and OpenCV.

The border rule was kept, not relaxed. Keeping border things that stand mostly within the extent and are
no taller than a pickable object (≤ 0.3 m, ≤ half the camera's height), or that meet the surface along a
seam with no depth jump, was tried: in the gqcnn robot cell the robot's fingers at the image's lower edge
stand 14 cm above the board, entirely over its extent, and hole-filled depth joins them to the board
without a jump, so each of those rules keeps them (auto then kept ~300 of 512 candidates instead of
16–161). No physical criterion found separates them from a pile at the edge, so the fail-safe above
carries the safety instead.

Cost. The plane is fitted on a map at most :data:`PLANE_WIDTH_PX` wide: preemptive RANSAC scores all
hypotheses on a strided sample of the valid points, the extent's hull is taken from the outline of the
inlier region. Where the install has them, the compiled kernels of :mod:`model.native` run the per-pixel
and per-point steps (RANSAC, the band and above-plane maps, the label areas, the region's moments, and the
keep test of the grasp centres: pixel, height, hull) with the numpy code's float32/float64 expressions in
its order, so both decide bit for bit alike (tests compare them); OpenCV keeps the morphology, connected
components, contours and hull. On the service's 320×180 cloud of the tabletop benchmark frame that takes
``auto_workspace`` from 2.3–2.7 ms (numpy) to 1.1 ms (session 8, 2-core AMD EPYC), and the keep test of
512 candidates from 347 to 51 µs (session 9). The things are found on a map at most :data:`WORK_WIDTH_PX`
wide (the service's ~320-px collision cloud as it is); the extent test is a vectorised convex-polygon
test. Measured on the postprocess inputs of the 20 real frames cropped to 16:9 and upscaled to
1280×720 (the 320×180 cloud the detector passes), ``auto_workspace`` + ``keep``, the previous
implementation and this one interleaved A/B in one process, 2 CPU cores shared with a training job
(load average ~7–10), 120 calls each: p50 48.5 → 4.3 ms (ratio 0.088; p90 91 → 10 ms); on the native
640×480 frames (320×240 cloud) 61.1 → 6.9 ms (0.11). In the detector on those 1280×720 frames, ``none``
and ``auto`` interleaved: the postprocess stage goes 39.4 → 43.6 ms p50 (+4.2 ms; fewer candidates
reach the collision check). Decisions are unchanged: on the same inputs both implementations keep the
same candidates but one (of 512) on one frame. Under that load 4.3 ms is above the 3 ms goal of issues
12/13; it was not measured on an idle machine.

Decision: ``auto`` is the default. ``e3grasp bench real --variants model,model+auto --no-baseline``
(shipped weights, top-1 good / good share of the top 10, same before and after this rewrite):
gqcnn robot cell 2/10, 12 % (``none``) → 9/10, 45 % (``auto``); nvlabs tabletop 10/10, 95 % → 10/10,
97 %. On the same frames cropped to 16:9 at 1280×720 the object of 3 nvlabs frames reaches the crop's
edge and the filter alone keeps none of 512 candidates; the fail-safe returns the ``none`` answer with a
warning instead of an empty one. Synthetic AP (``training/evaluate.py``) stays on ``workspace="none"``.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass

import cv2
import numpy as np
from e3grasp_client.grasps import Grasps

from model import native
from model.types import CameraIntrinsics

__all__ = [
    "ABOVE_PLANE_M",
    "EXTENT_MARGIN_M",
    "MIN_AUTO_GRASPS",
    "AutoWorkspace",
    "SupportPlane",
    "auto_workspace",
    "base_up_in_camera",
    "box_keep",
    "fit_support_plane",
    "standing_things",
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
# Fewer grasps than this on the support surface: the rest of the view is appended after them (warning).
MIN_AUTO_GRASPS = 1
RANSAC_ITERATIONS = 200
RANSAC_SAMPLE = 2048
RANSAC_PRESCORE = 512
RANSAC_FINALISTS = 8
# Working resolution: the plane fit and the connected components run on every s-th pixel, s chosen so the
# map is at most this wide (the service already passes a ~320-px-wide cloud, so s = 1 there).
WORK_WIDTH_PX = 320
PLANE_WIDTH_PX = 160
BORDER_SAMPLES = 4096
REFINE_SAMPLE = 4096


def _orientation(hull: np.ndarray) -> float:
    """The sign (±1) of a (K, 2) polygon's signed area (+1 for fewer than 3 vertices)."""
    if len(hull) < 3:
        return 1.0
    area2 = float((hull[:, 0] * np.roll(hull[:, 1], -1) - np.roll(hull[:, 0], -1) * hull[:, 1]).sum())
    return math.copysign(1.0, area2)


def _inside_convex(coords: np.ndarray, hull: np.ndarray, margin: float, use_native: bool = True) -> np.ndarray:
    """(N,) bool: 2-D points within ``margin`` of a convex polygon (inside it, or closer than ``margin``).

    Equals ``cv2.pointPolygonTest(hull, p, True) >= -margin``. The compiled loop where this install has it;
    ``use_native=False`` runs the numpy reference, vectorised over points × edges.
    """
    p = np.asarray(coords, dtype=np.float64).reshape(-1, 2)
    v = np.asarray(hull, dtype=np.float64).reshape(-1, 2)
    if len(p) == 0 or len(v) == 0:
        return np.zeros(len(p), dtype=bool)
    orientation = _orientation(v)
    if use_native:
        # The same expressions per point, stopping at the first edge a point is outside of (~25x faster).
        found = native.inside_convex(p, v, orientation, margin)
        if found is not None:
            return found
    e = np.roll(v, -1, axis=0) - v  # (K, 2) edge k from v[k] to v[k + 1]
    inside = np.zeros(len(p), dtype=bool)
    if len(v) >= 3:
        # Inside a convex polygon: on the inner side of every edge (the side of its orientation).
        cross = np.subtract.outer(p[:, 1], v[:, 1]) * e[:, 0] - np.subtract.outer(p[:, 0], v[:, 0]) * e[:, 1]
        inside = np.all(cross * orientation >= 0, axis=1)
    out = np.flatnonzero(~inside)
    if len(out):
        rel = p[out, None, :] - v[None, :, :]  # (M, K, 2)
        t = np.clip((rel * e).sum(-1) / np.maximum((e**2).sum(1), 1e-18), 0.0, 1.0)
        inside[out] = ((rel - t[..., None] * e) ** 2).sum(-1).min(1) <= margin * margin
    return inside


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
        p = np.asarray(points, dtype=np.float64).reshape(-1, 3)
        n = self.normal
        # Written out (not a BLAS product, whose summation order the library picks): the compiled keep's sums.
        return p[:, 0] * n[0] + p[:, 1] * n[1] + p[:, 2] * n[2] + self.offset

    def inside_extent(self, points: np.ndarray, margin: float = EXTENT_MARGIN_M) -> np.ndarray:
        """(N,) bool: the points' foot points on the plane lie within the hull grown by ``margin``."""
        d = np.asarray(points, dtype=np.float64).reshape(-1, 3) - self.origin
        b = self.basis
        coords = np.stack([d[:, 0] * b[j, 0] + d[:, 1] * b[j, 1] + d[:, 2] * b[j, 2] for j in range(2)], axis=1)
        return _inside_convex(coords, self.hull, margin)

    @functools.cached_property
    def orientation(self) -> float:
        """The sign (±1) of the hull's signed area (+1 for fewer than 3 vertices)."""
        return _orientation(np.asarray(self.hull, dtype=np.float64).reshape(-1, 2))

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


@dataclass(frozen=True)
class _WorkMap:
    """A depth image at the working resolution with its pixel rays: point = depth · ray."""

    depth: np.ndarray  # (h, w) float32 m, 0 = invalid
    intrinsics: CameraIntrinsics
    ray_x: np.ndarray  # (w,) (u − cx) / fx
    ray_y: np.ndarray  # (h,) (v − cy) / fy

    @classmethod
    def of(cls, depth_m: np.ndarray, intrinsics: CameraIntrinsics, max_width: int = WORK_WIDTH_PX) -> _WorkMap:
        h, w = depth_m.shape
        s = max(1, math.ceil(w / max_width))
        k = intrinsics
        if s > 1:
            depth_m = depth_m[::s, ::s]
            # Pixel (i, j) of the subsampled image is pixel (s·i, s·j) of the original.
            k = CameraIntrinsics(k.fx / s, k.fy / s, k.cx / s, k.cy / s)
        depth = native.valid_depth(depth_m)
        if depth is None:
            depth = np.asarray(depth_m, dtype=np.float32)
            depth = np.where(np.isfinite(depth) & (depth > 0), depth, np.float32(0.0))
        ray_x = ((np.arange(depth.shape[1], dtype=np.float64) - k.cx) / k.fx).astype(np.float32)
        ray_y = ((np.arange(depth.shape[0], dtype=np.float64) - k.cy) / k.fy).astype(np.float32)
        return cls(depth, k, ray_x, ray_y)

    def points(self, flat_index: np.ndarray) -> np.ndarray:
        """(N, 3) float64 camera points of flat pixel indices."""
        w = self.depth.shape[1]
        v, u = np.divmod(flat_index, w)
        z = self.depth.ravel()[flat_index].astype(np.float64)
        return np.stack([self.ray_x[u] * z, self.ray_y[v] * z, z], axis=1)

    def height(self, normal: np.ndarray, offset: float) -> np.ndarray:
        """(h, w) float32 signed height above the plane n·p + offset = 0 (meaningless where depth is 0)."""
        n = np.asarray(normal, dtype=np.float32)
        ray_dot_n = self.ray_y[:, None] * n[1] + (self.ray_x[None, :] * n[0] + n[2])
        return self.depth * ray_dot_n + np.float32(offset)

    def band(self, normal: np.ndarray, offset: float, band: float) -> np.ndarray:
        """(h, w) uint8: valid pixels within ``band`` of the plane n·p + offset = 0."""
        mask = native.plane_band(self.depth, self.ray_x, self.ray_y, normal, offset, band)
        if mask is None:
            mask = ((self.depth > 0) & (np.abs(self.height(normal, offset)) < band)).astype(np.uint8)
        return mask


def _band_counts(points: np.ndarray, normals: np.ndarray, offsets: np.ndarray) -> np.ndarray:
    """(K,) points of float32 (P, 3) ``points`` within the band of each plane n·p = offset of (K, 3) ``normals``.

    Written out coordinate by coordinate (not a matrix product, whose summation order the BLAS picks), so
    the compiled twin in :mod:`model.native` computes the same float32 values.
    """
    d = points[:, 0, None] * normals[:, 0] + points[:, 1, None] * normals[:, 1] + points[:, 2, None] * normals[:, 2]
    return np.count_nonzero(np.abs(d - offsets) < np.float32(SUPPORT_BAND_M), axis=0)


def _ransac_plane(
    points: np.ndarray, up: np.ndarray | None, rng: np.random.Generator
) -> tuple[np.ndarray, np.ndarray] | None:
    """(normal, point) of the plane with most points within the band; None if no hypothesis qualifies.

    Preemptive RANSAC: all ``RANSAC_ITERATIONS`` hypotheses are scored at once on ``RANSAC_PRESCORE``
    points, the ``RANSAC_FINALISTS`` best again on up to ``RANSAC_SAMPLE`` points. The reference of
    ``native.plane_ransac``, which computes the same float32 expressions in the same order.
    """
    if len(points) > RANSAC_SAMPLE:
        points = points[np.linspace(0, len(points) - 1, RANSAC_SAMPLE).astype(np.int64)]
    sample = points.astype(np.float32)
    triplets = sample[rng.integers(0, len(sample), size=(RANSAC_ITERATIONS, 3))]
    a, b, c = triplets[:, 0], triplets[:, 1], triplets[:, 2]
    ab, ac = b - a, c - a
    normals = np.stack(
        [
            ab[:, 1] * ac[:, 2] - ab[:, 2] * ac[:, 1],
            ab[:, 2] * ac[:, 0] - ab[:, 0] * ac[:, 2],
            ab[:, 0] * ac[:, 1] - ab[:, 1] * ac[:, 0],
        ],
        axis=1,
    )
    length = np.sqrt(normals[:, 0] * normals[:, 0] + normals[:, 1] * normals[:, 1] + normals[:, 2] * normals[:, 2])
    ok = length > np.float32(1e-9)
    normals = normals / np.maximum(length, np.float32(1e-30))[:, None]
    if up is not None:
        u = np.asarray(up, dtype=np.float32)
        tilt = np.abs(normals[:, 0] * u[0] + normals[:, 1] * u[1] + normals[:, 2] * u[2])
        ok &= tilt >= np.float32(math.cos(math.radians(MAX_TILT_FROM_UP_DEG)))
    if not ok.any():
        return None
    normals, a = normals[ok], a[ok]
    offsets = a[:, 0] * normals[:, 0] + a[:, 1] * normals[:, 1] + a[:, 2] * normals[:, 2]
    counts = _band_counts(sample[:: max(1, len(sample) // RANSAC_PRESCORE)], normals, offsets)
    finalists = np.argsort(-counts, kind="stable")[:RANSAC_FINALISTS]
    counts = _band_counts(sample, normals[finalists], offsets[finalists])
    best = int(finalists[int(np.argmax(counts))])
    if counts.max() == 0:
        return None
    return normals[best].astype(np.float64), a[best].astype(np.float64)


@functools.lru_cache(maxsize=8)
def _triplets(seed: int, n_sample: int) -> np.ndarray:
    """The RANSAC triplets a fresh generator of ``seed`` draws first (read-only; the same every frame)."""
    triplets = np.random.default_rng(seed).integers(0, n_sample, size=(RANSAC_ITERATIONS, 3))
    triplets.setflags(write=False)
    return triplets


def _plane_hypothesis(work: _WorkMap, n_valid: int, up: np.ndarray | None, seed: int
                      ) -> tuple[np.ndarray, np.ndarray] | None:  # fmt: skip
    """:func:`_ransac_plane` of the work map's valid pixels (at most ``RANSAC_SAMPLE``, evenly spread).

    The compiled kernel gathers the sample and scores the hypotheses in one call; its fallback is the numpy
    reference, with the same random triplets (drawn here from the same generator).
    """
    n_sample = min(n_valid, RANSAC_SAMPLE)
    min_cos = math.cos(math.radians(MAX_TILT_FROM_UP_DEG))
    found = native.plane_ransac(
        work.depth, work.ray_x, work.ray_y, n_sample, _triplets(seed, n_sample),
        up, min_cos, SUPPORT_BAND_M, max(1, n_sample // RANSAC_PRESCORE), RANSAC_FINALISTS,
    )  # fmt: skip
    if found is not False:
        return found
    valid_index = np.flatnonzero(work.depth > 0)
    if len(valid_index) > RANSAC_SAMPLE:
        valid_index = valid_index[np.linspace(0, len(valid_index) - 1, RANSAC_SAMPLE).astype(np.int64)]
    return _ransac_plane(work.points(valid_index), up, np.random.default_rng(seed))


def _fit(work: _WorkMap, up: np.ndarray | None, seed: int) -> SupportPlane | None:
    depth = work.depth
    valid = depth > 0
    n_valid = int(np.count_nonzero(valid))
    if n_valid < MIN_SUPPORT_POINTS:
        return None
    hypothesis = _plane_hypothesis(work, n_valid, up, seed)
    if hypothesis is None:
        return None
    normal, a = hypothesis
    inlier_map = work.band(normal, -float(normal @ a), SUPPORT_BAND_M)
    # The extent is one connected surface: the largest region of inlier pixels after a small opening.
    opened = cv2.morphologyEx(inlier_map, cv2.MORPH_OPEN, np.ones((3, 3), np.uint8))
    count, labels, stats, _ = cv2.connectedComponentsWithStats(opened, connectivity=8)
    if count < 2:
        return None
    largest = 1 + int(np.argmax(stats[1:, cv2.CC_STAT_AREA]))
    n_region = int(stats[largest, cv2.CC_STAT_AREA])
    if n_region < max(MIN_SUPPORT_POINTS, MIN_SUPPORT_FRACTION * n_valid):
        return None
    n_sample = min(n_region, REFINE_SAMPLE)
    moments = native.region_moments(labels, largest, depth, work.ray_x, work.ray_y, n_region, n_sample)
    region_mask, origin, scatter = moments if moments is not None else _region_moments(work, labels, largest, n_sample)
    _, vectors = np.linalg.eigh(scatter)  # ascending eigenvalues: the normal is the first
    refined = vectors[:, 0]
    offset = -float(refined @ origin)
    if offset < 0:  # the camera (the origin of the camera frame) is on the + side
        refined, offset = -refined, -offset
    basis = np.stack([vectors[:, 2], vectors[:, 1]])
    # The hull of a pixel region is the hull of its outer contour (the plane's image is a projective map).
    contours, _ = cv2.findContours(region_mask, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_NONE)
    w = depth.shape[1]
    outline = np.concatenate([cnt.reshape(-1, 2) for cnt in contours])
    outline_points = work.points(outline[:, 1].astype(np.int64) * w + outline[:, 0])
    coords = ((outline_points - origin) @ basis.T).astype(np.float32)
    hull = cv2.convexHull(coords).reshape(-1, 2).astype(np.float64)
    return SupportPlane(refined, offset, origin, basis, hull, n_region / n_valid)


def _region_moments(work: _WorkMap, labels: np.ndarray, label: int, n_sample: int
                    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:  # fmt: skip
    """(uint8 mask of ``label``, mean, 3×3 scatter) of ``n_sample`` of its points, evenly spread.

    The reference of ``native.region_moments``: sums along the points' axis run in order, as its loops do.
    """
    region_mask = labels == label
    region_index = np.flatnonzero(region_mask)
    if len(region_index) > n_sample:
        region_index = region_index[np.linspace(0, len(region_index) - 1, n_sample).astype(np.int64)]
    region = work.points(region_index)
    origin = region.mean(axis=0)
    centred = region - origin
    scatter = np.add.reduce(centred[:, :, None] * centred[:, None, :], axis=0)
    return region_mask.astype(np.uint8), origin, scatter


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
    return _fit(_WorkMap.of(depth_m, intrinsics, PLANE_WIDTH_PX), up, seed)


def _standing(work: _WorkMap, plane: SupportPlane) -> np.ndarray:
    depth = work.depth
    k = work.intrinsics
    candidates = native.above_plane(
        depth, work.ray_x, work.ray_y, plane.normal, plane.offset, ABOVE_PLANE_M, DEPTH_JUMP_M
    )
    if candidates is None:
        height = work.height(plane.normal, plane.offset)
        above = (depth > 0) & (height > ABOVE_PLANE_M)
        # Occlusion edges: where a 4-neighbour is nearer by more than the jump (an invalid one counts as
        # nearer), this pixel is the occluded surface's rim; dropping it (not the nearer one) cuts the two
        # surfaces apart and keeps the nearer whole. The nearest of the pixel and its 4-neighbours is a
        # cross-shaped erosion.
        nearest = cv2.erode(depth, cv2.getStructuringElement(cv2.MORPH_CROSS, (3, 3)))
        candidates = (above & ~(depth - nearest > DEPTH_JUMP_M)).astype(np.uint8)
    count, labels = cv2.connectedComponents(candidates, connectivity=4)
    if count < 2:
        return np.zeros(depth.shape, dtype=bool)
    # Each pixel covers (z / fx) · (z / fy) m² of a fronto-parallel surface at its depth.
    pixel_scale = np.float32(k.fx * k.fy)
    things = native.standing_labels(labels, depth, count, pixel_scale, MIN_THING_AREA_M2, BORDER_PX)
    if things is None:
        # Only labelled pixels count (label 0 is no thing); each label's sum runs over its pixels in raster order.
        labelled = np.flatnonzero(labels)
        z = np.take(depth.ravel(), labelled)
        area = np.bincount(np.take(labels.ravel(), labelled), weights=z * z / pixel_scale, minlength=count)
        standing = area >= MIN_THING_AREA_M2
        standing[0] = False
        b = BORDER_PX
        rim = np.concatenate([labels[:b].ravel(), labels[-b:].ravel(), labels[:, :b].ravel(), labels[:, -b:].ravel()])
        standing[rim] = False  # a thing that leaves the image does not stand on the surface within its extent
        things = np.take(standing, labels).astype(np.uint8)  # standing[labels], without fancy indexing's overhead
    size = 2 * THING_DILATE_PX + 1
    return cv2.dilate(things, np.ones((size, size), np.uint8)).astype(bool)


def standing_things(depth_m: np.ndarray, intrinsics: CameraIntrinsics, plane: SupportPlane) -> np.ndarray:
    """(h, w) bool: pixels of the things standing on ``plane`` (see the module docstring, step 3).

    Args:
        depth_m: (H, W) metric depth, 0 = invalid.
        intrinsics: intrinsics of ``depth_m``.
        plane: the support surface.

    Returns:
        The mask at the working resolution (every s-th pixel, at most ``WORK_WIDTH_PX`` wide).
    """
    return _standing(_WorkMap.of(depth_m, intrinsics), plane)


@dataclass(frozen=True)
class AutoWorkspace:
    """``workspace="auto"`` of one frame: the support surface and the things standing on it.

    Attributes:
        plane: the support surface.
        things: (h, w) bool, pixels of things standing on it (dilated by ``THING_DILATE_PX``).
        intrinsics: intrinsics of ``things``.
    """

    plane: SupportPlane
    things: np.ndarray
    intrinsics: CameraIntrinsics

    def keep(self, grasps: Grasps, use_native: bool = True) -> np.ndarray:
        """(N,) bool: grasps on things standing on the support surface, within its extent.

        One compiled pass where this install has it (the numpy steps' expressions per grasp, ~5x faster);
        ``use_native=False`` runs the numpy reference.
        """
        t = np.asarray(grasps.translations, dtype=np.float64).reshape(-1, 3)
        k = self.intrinsics
        if use_native:
            p = self.plane
            found = native.workspace_keep(
                t, (k.fx, k.fy, k.cx, k.cy), self.things, (p.normal, p.offset, p.origin, p.basis, p.hull),
                ABOVE_PLANE_M, p.orientation, EXTENT_MARGIN_M,
            )  # fmt: skip
            if found is not None:
                return found
        h, w = self.things.shape
        with np.errstate(divide="ignore", invalid="ignore"):
            u = np.round(k.fx * t[:, 0] / t[:, 2] + k.cx)
            v = np.round(k.fy * t[:, 1] / t[:, 2] + k.cy)
        keep = (t[:, 2] > 0) & (u >= 0) & (u < w) & (v >= 0) & (v < h)
        index = np.flatnonzero(keep)
        keep[index] = self.things[v[index].astype(np.int64), u[index].astype(np.int64)]
        if keep.any():
            keep[keep] = self.plane.supports(t[keep])
        return keep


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
    plane = _fit(_WorkMap.of(depth_m, intrinsics, PLANE_WIDTH_PX), up, seed)
    if plane is None:
        return None
    work = _WorkMap.of(depth_m, intrinsics)
    return AutoWorkspace(plane, _standing(work, plane), work.intrinsics)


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
