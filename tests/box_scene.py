"""Analytic RGB-D test scenes: axis-aligned boxes (a table, objects) ray-cast into a pinhole camera.

The world frame has z up; a box is ``(x_min, y_min, z_min, x_max, y_max, z_max)`` in metres. Each pixel's
ray is intersected with every box (slab method) and the nearest hit gives the depth: exact geometry, no
renderer needed, so tests of the plane fit, the workspace filter and the §6.1 judge run anywhere.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

from model.types import CameraIntrinsics

Box = tuple[float, float, float, float, float, float]


def look_down_pose(height: float, tilt_deg: float = 0.0) -> np.ndarray:
    """4×4 world-from-camera pose: the camera ``height`` m above the origin, looking down, tilted about x.

    The OpenCV camera axes (x right, y down, z forward) map to world (x, −y, −z) at zero tilt; a tilt
    turns the view towards world +y.
    """
    base = np.array([[1.0, 0.0, 0.0], [0.0, -1.0, 0.0], [0.0, 0.0, -1.0]])
    a = math.radians(tilt_deg)
    tilt = np.array([[1.0, 0.0, 0.0], [0.0, math.cos(a), -math.sin(a)], [0.0, math.sin(a), math.cos(a)]])
    pose = np.eye(4)
    pose[:3, :3] = base @ tilt
    pose[:3, 3] = (0.0, 0.0, height)
    return pose


def render_boxes(
    boxes: Sequence[Box], pose: np.ndarray, intrinsics: CameraIntrinsics, size: tuple[int, int]
) -> tuple[np.ndarray, np.ndarray]:
    """Metric depth and per-pixel box index of a box scene.

    Args:
        boxes: world-frame axis-aligned boxes.
        pose: 4×4 world-from-camera transform.
        intrinsics: pinhole intrinsics.
        size: (width, height) in pixels.

    Returns:
        (depth (H, W) float64 m with 0 where no box is hit, ids (H, W) int64 box index or −1).
    """
    w, h = size
    k = intrinsics
    u, v = np.meshgrid(np.arange(w, dtype=np.float64), np.arange(h, dtype=np.float64))
    rays_cam = np.stack([(u - k.cx) / k.fx, (v - k.cy) / k.fy, np.ones_like(u)], axis=-1)
    rays = rays_cam @ pose[:3, :3].T  # world directions; the ray parameter is the camera depth
    origin = pose[:3, 3]
    depth = np.full((h, w), np.inf)
    ids = np.full((h, w), -1, dtype=np.int64)
    with np.errstate(divide="ignore", invalid="ignore"):
        inv = 1.0 / rays
    for index, box in enumerate(boxes):
        lo, hi = np.asarray(box[:3]), np.asarray(box[3:])
        t1, t2 = (lo - origin) * inv, (hi - origin) * inv
        near = np.nanmax(np.minimum(t1, t2), axis=-1)
        far = np.nanmin(np.maximum(t1, t2), axis=-1)
        hit = (far >= near) & (near > 0) & (near < depth)
        depth[hit] = near[hit]
        ids[hit] = index
    depth[~np.isfinite(depth)] = 0.0
    return depth, ids


def world_to_camera(points: np.ndarray, pose: np.ndarray) -> np.ndarray:
    """(N, 3) world points in the camera frame of ``pose`` (world-from-camera)."""
    return (np.asarray(points, dtype=np.float64) - pose[:3, 3]) @ pose[:3, :3]
