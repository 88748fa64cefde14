"""The GraspNet box gripper: collision and empty-grasp checks of grasps against a point cloud.

Geometry follows graspnetAPI's evaluator (``graspnetAPI/utils/eval_utils.py``, MIT/CC-BY-NC, read for
facts only, see ../shared/research/eval-anchors.md §2) in the GraspNet gripper frame: x = approach,
y = closing, z = x × y; a scene point p maps to p_g = Rᵀ(p − t). With w = width, d = depth:

==============  ===========================================  ==============================
region          x_g                                          y_g
==============  ===========================================  ==============================
left finger     (−palm_depth, d)                             (−w/2 − finger_width, −w/2)
right finger    (−palm_depth, d)                             (w/2, w/2 + finger_width)
palm            (−palm_depth − palm_thickness, −palm_depth)  (−w/2 − fw, w/2 + fw)
approach        (−palm_depth − palm_thickness − approach,    (−w/2 − fw, w/2 + fw)
                −palm_depth − palm_thickness]
closing region  (−palm_depth, d)                             [−w/2, w/2] (inclusive)
==============  ===========================================  ==============================

and |z_g| < height/2 for every region. A grasp *collides* when more than ``collision_tolerance``
points fall in a finger, the palm or the approach corridor, and is *empty* when fewer than
``empty_threshold`` points fall in the closing region.

The approach corridor (the wrist volume the gripper sweeps through on its way in) is not part of
graspnetAPI's evaluator; graspnet-baseline's model-free collision detector and HGGD add a 5 cm one
behind the palm. :data:`GRASPNET_EVAL_GRIPPER` switches it off to reproduce the evaluator exactly.

Speed: points are sorted once into columns along their two widest axes, so each grasp reads only
the points in the square around its bounding sphere (a few contiguous slices), tests the thin
|z_g| slab with one dot product and transforms the rest; vectorised numpy, no KD-tree dependency.
500 grasps × 30 k points: 50 ms on one core (benchmarks/bench_gripper.py).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from e3grasp_client.grasps import Grasps

__all__ = [
    "GRASPNET_EVAL_GRIPPER",
    "CollisionResult",
    "GripperGeometry",
    "grasp_collisions",
    "voxel_downsample",
]


@dataclass(frozen=True)
class GripperGeometry:
    """Box model of a parallel-jaw gripper, in metres (defaults: the GraspNet gripper).

    Attributes:
        height: finger thickness along gripper z (every box spans |z| < height / 2). The grasps'
            ``heights`` column is ignored, as graspnetAPI's evaluator ignores it.
        finger_width: finger thickness along the closing axis; also the palm's thickness in graspnetAPI.
        palm_depth: distance from the grasp point back along the approach axis to the palm's inner face.
        palm_thickness: palm thickness along the approach axis.
        approach_distance: length of the approach corridor behind the palm (0 disables it).
    """

    height: float = 0.02
    finger_width: float = 0.01
    palm_depth: float = 0.02
    palm_thickness: float = 0.01
    approach_distance: float = 0.05

    def __post_init__(self) -> None:
        for name in ("height", "finger_width", "palm_depth", "palm_thickness"):
            value = float(getattr(self, name))
            if not np.isfinite(value) or value <= 0:
                raise ValueError(f"GripperGeometry.{name} must be finite and > 0, got {value}")
        if not np.isfinite(self.approach_distance) or self.approach_distance < 0:
            raise ValueError(f"GripperGeometry.approach_distance must be >= 0, got {self.approach_distance}")


# graspnetAPI's evaluator gripper: no approach corridor.
GRASPNET_EVAL_GRIPPER = GripperGeometry(approach_distance=0.0)


@dataclass
class CollisionResult:
    """Per-grasp verdicts of :func:`grasp_collisions`.

    Attributes:
        colliding: (N,) bool, a finger, the palm or the approach corridor holds too many points.
        empty: (N,) bool, fewer than ``empty_threshold`` points between the fingers.
        points_between: (N,) int, number of points in the closing region.
        points_colliding: (N,) int, number of points inside the gripper's solid parts.
    """

    colliding: np.ndarray
    empty: np.ndarray
    points_between: np.ndarray
    points_colliding: np.ndarray

    @property
    def valid(self) -> np.ndarray:
        """(N,) bool, neither colliding nor empty."""
        return ~self.colliding & ~self.empty


def voxel_downsample(points: np.ndarray, voxel_size: float) -> np.ndarray:
    """Average the points in each occupied voxel (Open3D's ``voxel_down_sample`` semantics).

    Args:
        points: (P, 3) points.
        voxel_size: voxel edge length (m), > 0.

    Returns:
        (V, 3) float64 voxel centroids, V ≤ P, in no particular order.
    """
    pts = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    if not voxel_size > 0:
        raise ValueError(f"voxel_size must be > 0, got {voxel_size}")
    if len(pts) == 0:
        return pts.copy()
    cells = np.floor((pts - pts.min(axis=0)) / voxel_size).astype(np.int64)
    dims = cells.max(axis=0) + 1
    keys = (cells[:, 0] * dims[1] + cells[:, 1]) * dims[2] + cells[:, 2]  # one int64 per voxel
    _, inverse, counts = np.unique(keys, return_inverse=True, return_counts=True)
    sums = np.stack([np.bincount(inverse, weights=pts[:, k], minlength=len(counts)) for k in range(3)], axis=1)
    return sums / counts[:, None]


def _validated_points(points: np.ndarray) -> np.ndarray:
    pts = np.asarray(points, dtype=np.float64)
    if pts.ndim != 2 or pts.shape[1] != 3:
        raise ValueError(f"points must have shape (P, 3), got {pts.shape}")
    # Invalid depth pixels back-project to NaN/inf in some pipelines: they are no obstacle.
    return pts[np.all(np.isfinite(pts), axis=1)]


def _validated_grasps(grasps: Grasps) -> None:
    if not isinstance(grasps, Grasps):
        raise TypeError(f"grasps must be e3grasp_client.grasps.Grasps, got {type(grasps).__name__}")
    for name in ("widths", "depths"):
        values = getattr(grasps, name)
        if not np.all(np.isfinite(values)):
            raise ValueError(f"grasps.{name} must be finite")
        if np.any(values < 0) and name == "widths":
            raise ValueError("grasps.widths must be >= 0")
    if not (np.all(np.isfinite(grasps.translations)) and np.all(np.isfinite(grasps.rotations))):
        raise ValueError("grasps.translations and grasps.rotations must be finite")


def _crop_slices(
    points: np.ndarray, centres: np.ndarray, radius: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Sort points into columns along their two widest axes; return each grasp's candidate slices.

    Points are ordered by (column index along axis a, coordinate along axis b). The points within
    ±radius of a centre in both a and b then form one contiguous slice per column, found by
    ``searchsorted`` on a combined key, so no per-point work is done outside the square.

    Returns:
        (sorted points (P, 3), slice starts (N, K), slice stops (N, K)) with K columns per grasp.
    """
    spread = np.ptp(points, axis=0)
    axis_a, axis_b = (int(k) for k in np.argsort(-spread)[:2])
    cell = max(float(radius.max()) / 2, 1e-3)
    low = points.min(axis=0)
    column = np.floor((points[:, axis_a] - low[axis_a]) / cell).astype(np.int64)
    # Columns are separated by more than the whole b-range, so one sorted key holds both levels.
    stride = float(spread[axis_b] + 4 * radius.max() + 1.0)
    offset_b = points[:, axis_b] - low[axis_b] + 2 * radius.max()
    key = column * stride + offset_b
    order = np.argsort(key, kind="stable")
    key = key[order]
    first = np.floor((centres[:, axis_a] - radius - low[axis_a]) / cell).astype(np.int64)
    n_cols = int(np.ceil(2 * radius.max() / cell)) + 2
    cols = first[:, None] + np.arange(n_cols)[None]
    centre_b = (centres[:, axis_b] - low[axis_b] + 2 * radius.max())[:, None]
    lo_b = np.clip(centre_b - radius[:, None], 0.0, stride)
    hi_b = np.clip(centre_b + radius[:, None], 0.0, stride)
    starts = np.searchsorted(key, cols * stride + lo_b, side="left")
    stops = np.searchsorted(key, cols * stride + hi_b, side="right")
    return points[order], starts, stops


def grasp_collisions(
    points: np.ndarray,
    grasps: Grasps,
    geometry: GripperGeometry = GripperGeometry(),
    empty_threshold: int = 10,
    voxel_size: float | None = None,
    collision_tolerance: int = 0,
) -> CollisionResult:
    """Check every grasp's gripper boxes against a point cloud.

    Args:
        points: (P, 3) scene points in the grasps' frame (non-finite rows are ignored).
        grasps: N grasps; uses ``rotations``, ``translations``, ``widths`` and ``depths``.
        geometry: the gripper's box model (:data:`GRASPNET_EVAL_GRIPPER` for graspnetAPI's evaluator).
        empty_threshold: a grasp with fewer points than this between the fingers is empty
            (graspnetAPI: 10 points of its 8 mm-voxelised scene).
        voxel_size: if given, voxel-average the points first (m); fewer points, faster, and counts
            that do not depend on the sensor's point density.
        collision_tolerance: a grasp collides when more than this many points are inside the gripper
            (0 = any point, as graspnetAPI; a few points absorb sensor outliers on observed clouds).

    Returns:
        A :class:`CollisionResult` with one entry per grasp.

    Example:
        >>> import numpy as np
        >>> g = Grasps([1.0], [0.06], [[0.0, 0.0, 0.5]], [np.eye(3)], depths=[0.03])
        >>> r = grasp_collisions(np.zeros((0, 3)), g)
        >>> bool(r.colliding[0]), bool(r.empty[0])
        (False, True)
    """
    pts = _validated_points(points)
    _validated_grasps(grasps)
    if voxel_size is not None and len(pts):
        pts = voxel_downsample(pts, voxel_size)
    n = len(grasps)
    between = np.zeros(n, dtype=np.int64)
    colliding = np.zeros(n, dtype=np.int64)
    if n == 0 or len(pts) == 0:
        return CollisionResult(colliding > collision_tolerance, between < empty_threshold, between, colliding)

    half_h = geometry.height / 2
    fw = geometry.finger_width
    x_palm = -geometry.palm_depth
    x_back = x_palm - geometry.palm_thickness
    x_tail = x_back - geometry.approach_distance
    widths = grasps.widths
    depths = grasps.depths
    rotations = grasps.rotations
    translations = grasps.translations

    # Bounding sphere of each gripper volume, for the slab crop along the points' widest axis.
    x_front = np.maximum(depths, 0.0)
    centre_x = (x_front + x_tail) / 2
    radius = np.sqrt(((x_front - x_tail) / 2) ** 2 + (widths / 2 + fw) ** 2 + half_h**2) + 1e-9
    centres = translations + rotations[:, :, 0] * centre_x[:, None]
    slices = _crop_slices(pts, centres, radius)
    sorted_pts, starts, stops = slices

    for i in np.flatnonzero((stops > starts).any(axis=1)):
        rows = [sorted_pts[a:b] for a, b in zip(starts[i], stops[i], strict=True) if b > a]
        candidates = rows[0] if len(rows) == 1 else np.concatenate(rows)
        # Every box lies in the thin slab |z_g| < height / 2: test that first (one dot product).
        offsets = candidates - translations[i]
        in_slab = np.abs(offsets @ rotations[i][:, 2]) < half_h
        local = offsets[in_slab] @ rotations[i][:, :2]
        x, abs_y = local[:, 0], np.abs(local[:, 1])
        half_w = widths[i] / 2
        outer = abs_y < half_w + fw
        along_fingers = (x > x_palm) & (x < depths[i])
        fingers = outer & along_fingers & (abs_y > half_w)
        # Palm (x_back, x_palm) joined with the approach corridor (x_tail, x_back].
        behind = outer & (x > x_tail) & (x < x_palm)
        colliding[i] = np.count_nonzero(fingers | behind)
        between[i] = np.count_nonzero(along_fingers & (abs_y <= half_w))
    return CollisionResult(colliding > collision_tolerance, between < empty_threshold, between, colliding)
