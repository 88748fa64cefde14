"""Collision re-check of the leading grasps against the caller's depth at the sensor's own resolution.

The main check (:func:`model.gripper.grasp_collisions`) runs on a ~320-px-wide cloud voxelised at 5 mm, so
that 200 candidates cost a few milliseconds. A voxel centroid averages the points around it: a thin rim
or handle that pokes a few millimetres into a finger box can average out of it, and at 640 px or more
the coarse cloud has skipped the pixels that show it. The grasps a robot executes are the first few
(:data:`SENSOR_CHECK_TOP`), so those are re-checked against every depth pixel whose ray can meet their
gripper, with the collision rule of DESIGN §6.1: more than :data:`MAX_COLLIDING_POINTS` points inside the
two fingers, or inside the palm, within the finger height. The approach corridor is left to the main
check: it is there for the wrist, not for thin parts.

Measured on the 20 real dev frames (``e3grasp bench real``, shipped weights, ``workspace: "auto"``): the
re-check took the judge's "collision" verdicts among the top 10 from 8 to 0, and the top-1 good count
from 17 to 19 of 20. On the 1280×720 benchmark frame it takes about 0.7 ms for 10 grasps on its own and
adds 1.1 ms to the detector's post-processing (A/B in one process).

Cost: each of a grasp's three solid parts (two fingers, the palm) is a box; its 8 corners project to a
pixel window that holds every pixel whose point can fall inside it (a convex box in front of the camera
projects into the hull of its corners). Windows wider or taller than :data:`MAX_WINDOW_SIDE_PX` are read
every s-th pixel, and each read pixel then counts for s², so the rule stays about as strict as at full
resolution. One comparison per window pixel keeps the pixels within the box's depth range; only those
few are back-projected and tested, for all boxes at once; where this install has them, the compiled loops
of :mod:`model.native` do all of it (boxes, corners, windows and the pixel test) in one call, with the same
floating-point expressions.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from e3grasp_client.grasps import Grasps

from model import native
from model.gripper import GripperGeometry
from model.types import CameraIntrinsics

__all__ = [
    "MAX_COLLIDING_POINTS",
    "SENSOR_CHECK_TOP",
    "SensorDepth",
    "first_clear",
    "recheck_leading",
    "sensor_collisions",
]

# DESIGN §6.1: a grasp collides with more than 3 observed points inside its fingers, or inside its palm.
MAX_COLLIDING_POINTS = 3
# The grasps re-checked: the leading ones, which a robot executes; the rest keep the main check's verdict.
SENSOR_CHECK_TOP = 10
# A part's window wider or taller than this is read every s-th pixel (at most about this squared pixels).
MAX_WINDOW_SIDE_PX = 160


# Per grasp, its boxes' counts (left finger, right finger, palm) summed as DESIGN §6.1 counts them.
_FINGERS_AND_PALM = np.array([[1.0, 0.0], [1.0, 0.0], [0.0, 1.0]])


@dataclass(frozen=True)
class SensorDepth:
    """The caller's depth image as it arrived (raw units, not copied), read in pixel windows.

    Attributes:
        depth: (H, W) raw depth (any real dtype); ``depth · depth_scale`` is metres, 0 or NaN invalid.
        depth_scale: metres per unit.
        intrinsics: the caller's intrinsics.
        min_depth: metres; nearer pixels are invalid.
        max_depth: metres; farther pixels are invalid.
    """

    depth: np.ndarray
    depth_scale: float
    intrinsics: CameraIntrinsics
    min_depth: float
    max_depth: float


def _part_boxes(grasps: Grasps, geometry: GripperGeometry) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The three solid parts of each grasp's gripper as boxes in its frame: (3N,) grasp, (3N, 3) low, high.

    Left finger, right finger, palm (DESIGN §6.1): x from −palm_depth to the grasp depth for the fingers,
    |y| from w/2 to w/2 + finger_width; the palm behind them, across the full outer width. The boxes are
    disjoint, so a point counts for at most one.
    """
    n = len(grasps)
    half_w = np.asarray(grasps.widths, dtype=np.float64) / 2
    outer = half_w + geometry.finger_width
    x_palm = np.full(n, -geometry.palm_depth)
    x_front = np.asarray(grasps.depths, dtype=np.float64)
    half_h = np.full(n, geometry.height / 2)
    low = np.stack(
        [
            np.stack([x_palm, -outer, -half_h], axis=1),
            np.stack([x_palm, half_w, -half_h], axis=1),
            np.stack([x_palm - geometry.palm_thickness, -outer, -half_h], axis=1),
        ],
        axis=1,
    )
    high = np.stack(
        [
            np.stack([x_front, -half_w, half_h], axis=1),
            np.stack([x_front, outer, half_h], axis=1),
            np.stack([x_palm, outer, half_h], axis=1),
        ],
        axis=1,
    )
    return np.repeat(np.arange(n), 3), low.reshape(-1, 3), high.reshape(-1, 3)


def _corners(rotations: np.ndarray, translations: np.ndarray, low: np.ndarray, high: np.ndarray) -> np.ndarray:
    """(B, 8, 3) camera-frame corners of boxes given in their grasps' frames."""
    pick = np.array([[i, j, k] for i in (0, 1) for j in (0, 1) for k in (0, 1)])  # 0 = low, 1 = high
    local = np.where(pick[None] == 1, high[:, None, :], low[:, None, :])
    return np.einsum("bij,bkj->bki", rotations, local) + translations[:, None]


def _windows(corners: np.ndarray, k: CameraIntrinsics, shape: tuple[int, int]) -> tuple[np.ndarray, ...]:
    """Per box: first column, first row, columns, rows and stride of its pixel window (ints, (B,) each)."""
    h, w = shape
    z = corners[:, :, 2]
    in_front = (z > 1e-6).all(axis=1)
    safe_z = np.where(z > 1e-6, z, 1.0)
    u = k.fx * corners[:, :, 0] / safe_z + k.cx
    v = k.fy * corners[:, :, 1] / safe_z + k.cy
    # A box reaching behind the camera can project anywhere: read the whole image (strided) for it.
    u0 = np.where(in_front, np.floor(u.min(axis=1)), 0).clip(0, w)
    u1 = np.where(in_front, np.ceil(u.max(axis=1)) + 1, w).clip(0, w)
    v0 = np.where(in_front, np.floor(v.min(axis=1)), 0).clip(0, h)
    v1 = np.where(in_front, np.ceil(v.max(axis=1)) + 1, h).clip(0, h)
    span = np.maximum(u1 - u0, v1 - v0)
    stride = np.maximum(1, np.ceil(span / MAX_WINDOW_SIDE_PX)).astype(np.int64)
    cols = np.ceil((u1 - u0) / stride).astype(np.int64)
    rows = np.ceil((v1 - v0) / stride).astype(np.int64)
    return u0.astype(np.int64), v0.astype(np.int64), cols, rows, stride


def sensor_collisions(
    sensor: SensorDepth, grasps: Grasps, geometry: GripperGeometry = GripperGeometry(), use_native: bool = True
) -> np.ndarray:
    """(N,) bool: grasps whose fingers, or whose palm, hold more than :data:`MAX_COLLIDING_POINTS` sensor points.

    Args:
        sensor: the caller's depth.
        grasps: grasps in the camera frame of ``sensor``.
        geometry: the gripper's box model (its approach corridor is not used here).
        use_native: build the boxes and count their window pixels in the compiled call (:mod:`model.native`)
            where this install has it (the same counts); False forces the numpy passes (the reference).
    """
    n = len(grasps)
    if n == 0:
        return np.zeros(0, dtype=bool)
    k = sensor.intrinsics
    if use_native:  # the boxes, their windows and the pixel counts in one compiled call (the same counts)
        weighted = native.sensor_grasp_counts(
            sensor.depth,
            sensor.depth_scale,
            (k.fx, k.fy, k.cx, k.cy),
            (sensor.min_depth, sensor.max_depth),
            grasps.rotations,
            grasps.translations,
            grasps.widths,
            grasps.depths,
            (geometry.height, geometry.finger_width, geometry.palm_depth, geometry.palm_thickness),
            MAX_WINDOW_SIDE_PX,
        )
        if weighted is not None:
            return (weighted @ _FINGERS_AND_PALM > MAX_COLLIDING_POINTS).any(axis=1)
    owner, low, high = _part_boxes(grasps, geometry)
    rotations = np.take(np.asarray(grasps.rotations, dtype=np.float64), owner, axis=0)
    translations = np.take(np.asarray(grasps.translations, dtype=np.float64), owner, axis=0)
    corners = _corners(rotations, translations, low, high)
    u0, v0, cols, rows, stride = _windows(corners, k, sensor.depth.shape)
    # Only pixels within a box's depth range can hold a point inside it: one comparison per window pixel
    # drops most, on a strided view of the window (no copy); the few survivors are tested exactly below.
    z_near = np.maximum(corners[:, :, 2].min(axis=1) - 1e-6, sensor.min_depth) / sensor.depth_scale
    z_far = np.minimum(corners[:, :, 2].max(axis=1) + 1e-6, sensor.max_depth) / sensor.depth_scale
    hits: list[tuple[np.ndarray, np.ndarray, np.ndarray]] = []
    for b in np.flatnonzero(cols * rows):  # at most 3 × SENSOR_CHECK_TOP boxes per round
        s = int(stride[b])
        window = sensor.depth[v0[b] : v0[b] + rows[b] * s : s, u0[b] : u0[b] + cols[b] * s : s]
        r, c = np.nonzero((window >= z_near[b]) & (window <= z_far[b]))
        if len(r):
            hits.append((np.full(len(r), b), v0[b] + r * s, u0[b] + c * s))
    if not hits:
        return np.zeros(n, dtype=bool)
    box, v, u = (np.concatenate(parts) for parts in zip(*hits, strict=True))
    step = np.take(stride, box)
    z = sensor.depth[v, u].astype(np.float64) * sensor.depth_scale
    points = np.stack([(u - k.cx) / k.fx * z, (v - k.cy) / k.fy * z, z], axis=1)
    offsets = points - np.take(translations, box, axis=0)
    in_grasp = np.einsum("pk,pkj->pj", offsets, np.take(rotations, box, axis=0))  # p_g = Rᵀ (p − t)
    inside = ((in_grasp > np.take(low, box, axis=0)) & (in_grasp < np.take(high, box, axis=0))).all(axis=1)
    weight = (step * step).astype(np.float64)  # a strided pixel stands for s² pixels
    # DESIGN §6.1 counts the two fingers together and the palm on its own: bin 2·grasp + (part is palm).
    bins = 2 * np.take(owner, box) + (box % 3 == 2)
    counts = np.bincount(np.compress(inside, bins), weights=np.compress(inside, weight), minlength=2 * n)
    return (counts.reshape(n, 2) > MAX_COLLIDING_POINTS).any(axis=1)


def first_clear(sensor: SensorDepth, grasps: Grasps, wanted: int, geometry: GripperGeometry) -> np.ndarray:
    """Indices of ``grasps`` (in order) without the leading ones that collide at the sensor's resolution.

    The first ``wanted`` grasps that pass are kept in order; grasps beyond them are kept unchecked. Checks
    run in rounds of just as many grasps as are still missing, so a clean frame costs one round.
    """
    n = len(grasps)
    keep = np.ones(n, dtype=bool)
    clear, next_index = 0, 0
    while clear < wanted and next_index < n:
        batch = np.arange(next_index, min(n, next_index + max(1, wanted - clear)))
        hits = sensor_collisions(sensor, grasps[batch], geometry)
        keep[batch[hits]] = False
        clear += int(np.count_nonzero(~hits))
        next_index = int(batch[-1]) + 1
    return np.flatnonzero(keep)


def recheck_leading(sensor: SensorDepth, grasps: Grasps, max_grasps: int, geometry: GripperGeometry) -> Grasps:
    """A ranked result's top ``max_grasps`` after re-checking its first :data:`SENSOR_CHECK_TOP` grasps.

    The one entry point of the detector's post-processing and the analytic baseline: a leading grasp that
    collides at the sensor's resolution is dropped and the next one moves up.
    """
    return grasps[first_clear(sensor, grasps, min(max_grasps, SENSOR_CHECK_TOP), geometry)[:max_grasps]]
