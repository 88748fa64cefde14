"""Reference implementations the vectorised post-processing replaced, kept as test oracles and A/B baselines.

:func:`grasp_collisions_loop` is the per-grasp collision check that ``model.gripper.grasp_collisions``
replaced (one numpy pass per grasp over a column-sorted crop of the cloud). The vectorised code must give
identical verdicts and counts (``tests/model/test_postprocess_vectorised.py``); ``bench model --ab`` times
the two. Nothing in the product imports this module.
"""

from __future__ import annotations

import numpy as np
from e3grasp_client.grasps import Grasps

from model.geometry import rotation_angle_between
from model.gripper import (
    CollisionResult,
    GripperGeometry,
    _validated_grasps,
    _validated_points,
    voxel_downsample,
)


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


def grasp_collisions_loop(
    points: np.ndarray,
    grasps: Grasps,
    geometry: GripperGeometry = GripperGeometry(),
    empty_threshold: int = 10,
    voxel_size: float | None = None,
    collision_tolerance: int = 0,
) -> CollisionResult:
    """Per-grasp reference of ``model.gripper.grasp_collisions`` (one numpy pass per grasp; same arguments and result).

    Kept for ``tests/model/test_postprocess_vectorised.py`` and ``bench model --ab``: the batched check must
    give identical verdicts.

    Args:
        points: (P, 3) scene points in the grasps' frame (non-finite rows are ignored).
        grasps: N grasps; uses ``rotations``, ``translations``, ``widths`` and ``depths``.
        geometry: the gripper's box model (``model.gripper.GRASPNET_EVAL_GRIPPER`` for graspnetAPI's evaluator).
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
        >>> r = grasp_collisions_loop(np.zeros((0, 3)), g)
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


def grasp_nms_loop(grasps: Grasps, distance: float, angle_deg: float) -> np.ndarray:
    """The per-grasp greedy NMS loop that ``model.postprocess.grasp_nms`` replaced (indices kept, best first).

    Kept for ``tests/model/test_postprocess_vectorised.py`` and ``bench model --ab``.
    """
    n = len(grasps)
    if n == 0:
        return np.zeros(0, dtype=np.int64)
    order = np.argsort(-grasps.scores, kind="stable")
    t = grasps.translations[order]
    close = np.linalg.norm(t[:, None] - t[None], axis=-1) < distance
    similar = rotation_angle_between(grasps.rotations[order], grasps.rotations[order]) < np.deg2rad(angle_deg)
    suppress = close & similar
    keep = np.ones(n, dtype=bool)
    for i in range(n):
        if keep[i]:
            later = suppress[i].copy()
            later[: i + 1] = False
            keep &= ~later
    return order[keep]
