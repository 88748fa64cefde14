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

Speed: :func:`grasp_collisions` checks all grasps at once. The cloud is sorted once into 2 cm columns
along its two widest axes (by the third coordinate inside a column); each grasp's gripper box touches a
few columns and, inside each, a short interval of the sorted coordinate, found by ``searchsorted``.
Columns no grasp touches are dropped before voxelising. The (grasp, point) pairs are then tested in one
batched numpy pass. 200 grasps against a 57 k-point cloud: about 2x faster than the per-grasp loop it
replaced (``grasp_collisions_loop`` in ``benchmarks/reference_postprocess.py``, kept as the reference;
identical verdicts and counts, ``tests/model/test_postprocess_vectorised.py``). Where NMS follows the
check, :func:`ranked_collisions_nms` runs both in one compiled pass over the grasps best first and counts
only those no kept better grasp suppresses (the same grasps kept; about half the boxes counted).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
from e3grasp_client.grasps import Grasps

from model import native

__all__ = [
    "GRASPNET_EVAL_GRIPPER",
    "CollisionResult",
    "GripperGeometry",
    "grasp_collisions",
    "ranked_collisions_nms",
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
        (V, 3) float64 voxel centroids, V ≤ P, ordered by voxel key (x-major).
    """
    pts = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    if not voxel_size > 0:
        raise ValueError(f"voxel_size must be > 0, got {voxel_size}")
    if len(pts) == 0:
        return pts.copy()
    columns = np.ascontiguousarray(pts.T)
    return _voxel_centroids(columns, voxel_size, columns.min(axis=1)).T


def _voxel_centroids(columns: np.ndarray, voxel_size: float, origin: np.ndarray) -> np.ndarray:
    """Voxel centroids of (3, P) coordinate rows on the grid anchored at ``origin``; (3, V), by voxel key.

    Every subset of the points that holds whole voxels gives exactly those voxels' centroids (same sums
    in the same order), which lets :func:`grasp_collisions` crop a cloud before voxelising it.
    """
    # Coordinates are >= origin (the points' minimum), so truncation is floor: one pass fewer.
    cells = ((columns - origin[:, None]) / voxel_size).astype(np.int64)
    dims = cells.max(axis=1) + 1
    return _means_by_key(columns, (cells[0] * dims[1] + cells[1]) * dims[2] + cells[2])


def _means_by_key(columns: np.ndarray, keys: np.ndarray) -> np.ndarray:
    """(3, V) means of the columns of (3, P) ``columns`` that share a key, in ascending key order.

    Each mean is the sum of its points in their order in ``columns`` (``np.bincount``), divided by the
    count, whatever the keys' order: only which points share a key decides the values.
    """
    # A stable argsort instead of np.unique: clouds from depth images come in long sorted runs, which
    # timsort merges faster than np.unique's quicksort; same voxels, same order, same sums.
    order = np.argsort(keys, kind="stable")
    sorted_keys = np.take(keys, order)
    group = np.empty(len(keys), dtype=np.int64)
    group[0] = 0
    np.cumsum(sorted_keys[1:] != sorted_keys[:-1], out=group[1:])
    inverse = np.empty_like(group)
    inverse[order] = group
    counts = np.bincount(group)
    sums = np.stack([np.bincount(inverse, weights=columns[k], minlength=len(counts)) for k in range(3)])
    return sums / counts


def _validated_points(points: np.ndarray) -> np.ndarray:
    pts = np.asarray(points, dtype=np.float64)
    if pts.ndim != 2 or pts.shape[1] != 3:
        raise ValueError(f"points must have shape (P, 3), got {pts.shape}")
    finite = np.isfinite(pts)
    if finite.all():  # the common case: no row copy
        return pts
    # Invalid depth pixels back-project to NaN/inf in some pipelines: they are no obstacle.
    return pts[finite.all(axis=1)]


def _finite_columns(points: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(3, P) coordinate rows of the finite points (:func:`_validated_points`), their minimum and maximum.

    The common case needs no finiteness pass: min and max propagate NaN and show ±inf, so finite
    extremes mean every point is finite.
    """
    pts = np.asarray(points, dtype=np.float64)
    if pts.ndim == 2 and pts.shape[1] == 3 and len(pts):
        columns = np.ascontiguousarray(pts.T)
        low, high = columns.min(axis=1), columns.max(axis=1)
        if np.isfinite(low).all() and np.isfinite(high).all():
            return columns, low, high
    columns = np.ascontiguousarray(_validated_points(pts).T)
    if columns.shape[1] == 0:
        return columns, np.zeros(3), np.zeros(3)
    return columns, columns.min(axis=1), columns.max(axis=1)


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


# The batched check sorts the cloud into columns of this many voxels (or of _COLUMN metres without voxels)
# along two axes; each grasp reads one slice per column its box touches.
_COLUMN_SHIFT = 2
_COLUMN_VOXELS = 1 << _COLUMN_SHIFT
_COLUMN = 0.02
_GROW = 1e-6


@dataclass
class _Boxes:
    """The gripper volume of every grasp as one oriented box.

    Attributes:
        centres: (N, 3) box centres (world).
        rotations: (N, 3, 3) grasp rotations; column k is local axis k in world coordinates.
        half: (N, 3) local half-extents along x (approach), y (closing), z.
        extents: (N, 3) half-extents of the box's world-axis-aligned bounding box.
    """

    centres: np.ndarray
    rotations: np.ndarray
    half: np.ndarray
    extents: np.ndarray


def _gripper_boxes(grasps: Grasps, geometry: GripperGeometry) -> _Boxes:
    """x in (x_tail, max(depth, 0)), |y| < w/2 + finger_width, |z| < height/2 in each gripper frame."""
    x_tail = -geometry.palm_depth - geometry.palm_thickness - geometry.approach_distance
    rotations = np.asarray(grasps.rotations, dtype=np.float64)
    x_front = np.maximum(np.asarray(grasps.depths, dtype=np.float64), 0.0)
    widths = np.asarray(grasps.widths, dtype=np.float64)
    half = np.stack(
        [(x_front - x_tail) / 2, widths / 2 + geometry.finger_width, np.full(len(widths), geometry.height / 2)], 1
    )
    centres = np.asarray(grasps.translations, dtype=np.float64) + rotations[:, :, 0] * ((x_front + x_tail) / 2)[:, None]
    # Grown by 1 µm: a superset of every box (the exact test follows), wide enough that float rounding
    # can move no point, and no voxel centroid computed from a kept column, out of the columns it reads.
    half = half + _GROW
    extents = np.einsum("nij,nj->ni", np.abs(rotations), half) + _GROW
    return _Boxes(centres, rotations, half, extents)


def _column_slices(
    boxes: _Boxes, origin: np.ndarray, cell: float, axes: tuple[int, int, int]
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """The (a, c) columns each box touches and a conservative interval along b inside each of them.

    Columns are squares of side ``cell`` in the (a, c) plane anchored at ``origin``. Inside a column a
    box point satisfies |u_k · (p − centre)| ≤ half_k for each local axis u_k; with a and c free inside
    the square, that bounds b to an interval (the three slabs' intersection with the column's line,
    widened by the square's half-size times |u_ka| + |u_kc|).

    Returns:
        (column index along a (N, Ka), along c (N, Kc), b low (N, Ka, Kc), b high, touched (N, Ka, Kc)).
    """
    a, b, c = axes
    cen, ext = boxes.centres, boxes.extents
    first_a = np.floor((cen[:, a] - ext[:, a] - origin[a]) / cell).astype(np.int64)
    last_a = np.floor((cen[:, a] + ext[:, a] - origin[a]) / cell).astype(np.int64)
    first_c = np.floor((cen[:, c] - ext[:, c] - origin[c]) / cell).astype(np.int64)
    last_c = np.floor((cen[:, c] + ext[:, c] - origin[c]) / cell).astype(np.int64)
    col_a = first_a[:, None] + np.arange(int((last_a - first_a).max()) + 1)
    col_c = first_c[:, None] + np.arange(int((last_c - first_c).max()) + 1)
    touched = (col_a <= last_a[:, None])[:, :, None] & (col_c <= last_c[:, None])[:, None, :]
    da = origin[a] + (col_a + 0.5) * cell - cen[:, a, None]  # column centre − box centre
    dc = origin[c] + (col_c + 0.5) * cell - cen[:, c, None]
    rot = boxes.rotations.transpose(2, 0, 1)  # (3 local axes k, N, 3 world axes)
    u_a, u_b, u_c = rot[:, :, a, None, None], rot[:, :, b, None, None], rot[:, :, c, None, None]
    # A column's line parallel to slab k (u_kb ≈ 0) gets a huge interval, or one outside the AABB.
    inv = 1.0 / np.where(np.abs(u_b) < 1e-12, 1e-12, u_b)
    bound = (boxes.half.T[:, :, None, None] + (np.abs(u_a) + np.abs(u_c)) * (cell / 2) + _GROW) * np.abs(inv)
    mid = -(u_a * da[None, :, :, None] + u_c * dc[None, :, None, :]) * inv  # (3, N, Ka, Kc)
    lo = np.maximum(np.maximum(mid[0] - bound[0], mid[1] - bound[1]), mid[2] - bound[2])
    hi = np.minimum(np.minimum(mid[0] + bound[0], mid[1] + bound[1]), mid[2] + bound[2])
    lo = np.maximum(lo, -ext[:, b, None, None]) + cen[:, b, None, None]
    hi = np.minimum(hi, ext[:, b, None, None]) + cen[:, b, None, None]
    touched &= lo <= hi
    return col_a, col_c, lo, hi, touched


def _touched_entries(
    col_a: np.ndarray, col_c: np.ndarray, touched: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """(flat index into ``touched``, grasp, column along a, column along c) of each touched entry, grasp-major.

    Flat indices and ``np.take`` instead of ``np.nonzero`` and tuple indexing: the same entries in the
    same (C) order, several times cheaper.
    """
    _, ka, kc = touched.shape
    flat = np.flatnonzero(touched)
    grasp, rest = np.divmod(flat, ka * kc)
    offset_a, offset_c = np.divmod(rest, kc)
    return flat, grasp, np.take(col_a, grasp * ka + offset_a), np.take(col_c, grasp * kc + offset_c)


def _touched_columns(col_a: np.ndarray, col_c: np.ndarray, touched: np.ndarray, shape: tuple[int, int]) -> np.ndarray:
    """(shape) bool map of the columns any box touches."""
    marks = np.zeros(shape, dtype=bool)
    _, _, ia, ic = _touched_entries(col_a, col_c, touched)
    inside = (ia >= 0) & (ia < shape[0]) & (ic >= 0) & (ic < shape[1])
    marks.ravel()[np.compress(inside, ia * shape[1] + ic)] = True
    return marks


def _cropped_centroids(
    columns: np.ndarray,
    voxel_size: float,
    origin: np.ndarray,
    spread: np.ndarray,
    axes: tuple[int, int, int],
    slices: tuple[np.ndarray, ...],
) -> np.ndarray | None:
    """(3, V) centroids of the voxels in the columns some box touches, grouped column by column.

    Columns are whole voxels: a point's column is its voxel cell // ``_COLUMN_VOXELS``. The cells are the
    expression :func:`_voxel_centroids` evaluates, on the same floats, and the kept points keep the
    cloud's order, so each centroid is bitwise the one the whole cloud's grid gives (whole voxels, same
    sums in the same order); only the voxels' order differs: by column, then along the sorted axis, which
    is nearly the order the column sort of :func:`grasp_collisions` wants. None when no box touches any
    point's column.
    """
    a, s, b = axes  # columns over a and b, sorted along s
    col_a, col_c, _, _, touched = slices
    # The largest cell is the maximum's: (x − origin) / voxel_size is monotone in x, so no pass over the cells.
    dims = (spread / voxel_size).astype(np.int64) + 1
    n_a, n_b = int(dims[a] - 1) // _COLUMN_VOXELS + 1, int(dims[b] - 1) // _COLUMN_VOXELS + 1
    # Cells and column numbers in int32 where they fit (the same integers, half the memory traffic).
    small = np.int32 if max(int(dims.max()), n_a * n_b) < 2**31 else np.int64
    # Coordinates are >= origin (the points' minimum), so truncation is floor.
    cell_a = ((columns[a] - origin[a]) / voxel_size).astype(small)
    cell_b = ((columns[b] - origin[b]) / voxel_size).astype(small)
    column = (cell_a >> _COLUMN_SHIFT) * small(n_b) + (cell_b >> _COLUMN_SHIFT)  # cells >= 0: shift is // 4
    marks = _touched_columns(col_a, col_c, touched, (n_a, n_b))
    # np.take, not fancy indexing, for the gathers over the cloud: the same elements, 2-3x faster here.
    kept = np.flatnonzero(np.take(marks.ravel(), column))
    if len(kept) == 0:
        return None
    cropped = np.take(columns, kept, axis=1)
    cell_s = ((cropped[s] - origin[s]) / voxel_size).astype(np.int64)
    mask = _COLUMN_VOXELS - 1
    inner = ((np.take(cell_a, kept) & mask) << _COLUMN_SHIFT) + (np.take(cell_b, kept) & mask)
    keys = (np.take(column, kept).astype(np.int64) * dims[s] + cell_s) * (_COLUMN_VOXELS * _COLUMN_VOXELS) + inner
    return _means_by_key(cropped, keys)


def _checked_inputs(
    points: np.ndarray, grasps: Grasps, voxel_size: float | None
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The collision checks' input validation: the cloud's finite coordinate rows and their bounds."""
    columns, origin, top = _finite_columns(points)
    _validated_grasps(grasps)
    if voxel_size is not None and not voxel_size > 0:
        raise ValueError(f"voxel_size must be > 0, got {voxel_size}")
    return columns, origin, top


def _native_grasps(grasps: Grasps, geometry: GripperGeometry) -> tuple[Any, ...]:
    """The grasps and the box model as the compiled collision loops take them."""
    box = (geometry.height, geometry.finger_width, geometry.palm_depth, geometry.palm_thickness,
           geometry.approach_distance)  # fmt: skip
    return grasps.rotations, grasps.translations, grasps.widths, grasps.depths, box


def grasp_collisions(
    points: np.ndarray,
    grasps: Grasps,
    geometry: GripperGeometry = GripperGeometry(),
    empty_threshold: int = 10,
    voxel_size: float | None = None,
    collision_tolerance: int = 0,
    use_native: bool = True,
) -> CollisionResult:
    """Check every grasp's gripper boxes against a point cloud, all grasps at once.

    The cloud is sorted once into columns along its two widest axes (then by the third coordinate); each
    grasp reads one slice per column its gripper box touches, bounded by the box's extent inside that
    column (:func:`_column_slices`). With ``voxel_size``, the columns no box touches are dropped before
    voxelising (whole voxels, so the kept voxels' centroids are unchanged). All (grasp, point) pairs are
    then transformed into their gripper frames in one batched numpy pass. Verdicts and counts equal
    the per-grasp reference's (``benchmarks/reference_postprocess.py``).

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
        use_native: run the compiled loop (:mod:`model.native`) where this install has it: the same
            counts, about 10x faster. False forces the numpy passes below (the reference).

    Returns:
        A :class:`CollisionResult` with one entry per grasp.

    Example:
        >>> import numpy as np
        >>> g = Grasps([1.0], [0.06], [[0.0, 0.0, 0.5]], [np.eye(3)], depths=[0.03])
        >>> r = grasp_collisions(np.zeros((0, 3)), g)
        >>> bool(r.colliding[0]), bool(r.empty[0])
        (False, True)
    """
    columns, origin, top = _checked_inputs(points, grasps, voxel_size)
    n = len(grasps)
    zeros = np.zeros(n, dtype=np.int64)
    if n == 0 or columns.shape[1] == 0:
        return CollisionResult(zeros > collision_tolerance, zeros < empty_threshold, zeros, zeros.copy())

    spread = top - origin
    if use_native:
        counts = native.grasp_collision_counts(
            columns,
            origin,
            spread,
            voxel_size,
            *_native_grasps(grasps, geometry),
        )
        if counts is not None:
            between, colliding = counts
            return CollisionResult(colliding > collision_tolerance, between < empty_threshold, between, colliding)
    boxes = _gripper_boxes(grasps, geometry)
    a, b, c = (int(k) for k in np.argsort(-spread))
    axes = (a, c, b)  # columns over the two widest axes, sorted along the narrowest inside a column
    if voxel_size is not None:
        cell = _COLUMN_VOXELS * voxel_size
        slices = _column_slices(boxes, origin, cell, axes)
        centroids = _cropped_centroids(columns, voxel_size, origin, spread, axes, slices)
        if centroids is None:
            return CollisionResult(zeros > collision_tolerance, zeros < empty_threshold, zeros, zeros.copy())
        columns = centroids
    else:
        cell = _COLUMN
        slices = _column_slices(boxes, origin, cell, axes)
    index_a = ((columns[a] - origin[a]) / cell).astype(np.int64)  # >= 0: truncation is floor
    index_c = ((columns[b] - origin[b]) / cell).astype(np.int64)
    col_a, col_c, lo, hi, touched = slices
    # One sorted key: column (a, c) then the coordinate along the third axis; columns lie `stride` apart.
    n_c = int(max(index_c.max(), col_c.max())) + 2
    stride = float(spread[c] + 1.0)
    key = (index_a * n_c + index_c) * stride + (columns[c] - origin[c])
    order = np.argsort(key, kind="stable")
    key = np.take(key, order)
    sorted_pts = np.ascontiguousarray(np.take(columns, order, axis=1).T)
    flat, which, which_a, which_c = _touched_entries(col_a, col_c, touched)  # grasp-major: pairs grouped by grasp
    base = (which_a * n_c + which_c) * stride
    starts = np.searchsorted(key, base + np.clip(np.take(lo, flat) - origin[c], 0.0, stride - 0.5), side="left")
    stops = np.searchsorted(key, base + np.clip(np.take(hi, flat) - origin[c], -0.5, stride - 0.5), side="right")
    lengths = np.maximum(stops - starts, 0)
    per_grasp = np.bincount(which, weights=lengths, minlength=n).astype(np.int64)
    total = int(per_grasp.sum())
    if total == 0:
        return CollisionResult(zeros > collision_tolerance, zeros < empty_threshold, zeros, zeros.copy())
    # Flat point indices: each slice's start plus the running position inside its slice.
    index = np.arange(total, dtype=np.int64) + np.repeat(starts - (np.cumsum(lengths) - lengths), lengths)
    grasp = np.repeat(np.arange(n, dtype=np.int64), per_grasp)

    rotations = boxes.rotations
    translations = np.asarray(grasps.translations, dtype=np.float64)
    offsets = np.take(sorted_pts, index, axis=0) - np.repeat(translations, per_grasp, axis=0)
    # Every box lies in the thin slab |z_g| < height / 2: test that first, then transform the rest.
    in_slab = (
        np.abs(np.einsum("pk,pk->p", offsets, np.repeat(rotations[:, :, 2], per_grasp, axis=0))) < geometry.height / 2
    )
    # np.compress, not boolean indexing, here and below: the same rows, several times cheaper.
    offsets, grasp = np.compress(in_slab, offsets, axis=0), np.compress(in_slab, grasp)
    x = np.einsum("pk,pk->p", offsets, np.take(rotations[:, :, 0], grasp, axis=0))
    abs_y = np.abs(np.einsum("pk,pk->p", offsets, np.take(rotations[:, :, 1], grasp, axis=0)))
    half_w = np.take(np.asarray(grasps.widths, dtype=np.float64), grasp) / 2
    x_palm = -geometry.palm_depth
    x_tail = x_palm - geometry.palm_thickness - geometry.approach_distance
    outer = abs_y < half_w + geometry.finger_width
    along_fingers = (x > x_palm) & (x < np.take(np.asarray(grasps.depths, dtype=np.float64), grasp))
    fingers = outer & along_fingers & (abs_y > half_w)
    behind = outer & (x > x_tail) & (x < x_palm)  # palm (x_back, x_palm) and approach corridor (x_tail, x_back]
    colliding = np.bincount(np.compress(fingers | behind, grasp), minlength=n).astype(np.int64)
    between = np.bincount(np.compress(along_fingers & (abs_y <= half_w), grasp), minlength=n).astype(np.int64)
    return CollisionResult(colliding > collision_tolerance, between < empty_threshold, between, colliding)


def ranked_collisions_nms(
    points: np.ndarray,
    grasps: Grasps,
    geometry: GripperGeometry,
    nms_distance: float,
    nms_cos_angle: float,
    empty_threshold: int = 10,
    voxel_size: float | None = None,
    collision_tolerance: int = 0,
) -> np.ndarray | None:
    """(N,) bool over grasps given best first: valid (:func:`grasp_collisions`) and kept by the greedy NMS of
    the valid ones (``model.postprocess.grasp_nms``), in one compiled pass; None without the kernels.

    A grasp that a kept better grasp suppresses is dropped whatever its verdict, so the pass counts points
    only for the others. ``model.postprocess.collision_checked_nms`` holds the two-step reference.

    Args:
        points, geometry, empty_threshold, voxel_size, collision_tolerance: as :func:`grasp_collisions`.
        grasps: N grasps in rank order (best first).
        nms_distance: translation threshold (m); nms_cos_angle: the cosine of the rotation threshold.
    """
    columns, origin, top = _checked_inputs(points, grasps, voxel_size)
    if len(grasps) == 0 or columns.shape[1] == 0:
        return None  # nothing to count: the two steps cost no more
    return native.grasp_collisions_nms_keep(
        columns,
        origin,
        top - origin,
        voxel_size,
        *_native_grasps(grasps, geometry),
        (collision_tolerance, empty_threshold),
        (nms_distance, nms_cos_angle),
    )
