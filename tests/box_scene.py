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


def render_upright_cylinder(
    centre_xy: tuple[float, float],
    radius: float,
    height: float,
    pose: np.ndarray,
    intrinsics: CameraIntrinsics,
    size: tuple[int, int],
) -> np.ndarray:
    """Metric depth (0 = missed) of a closed cylinder standing on the world z = 0 plane (a can)."""
    w, h = size
    k = intrinsics
    u, v = np.meshgrid(np.arange(w, dtype=np.float64), np.arange(h, dtype=np.float64))
    rays = np.stack([(u - k.cx) / k.fx, (v - k.cy) / k.fy, np.ones_like(u)], axis=-1) @ pose[:3, :3].T
    o = pose[:3, 3] - np.array([centre_xy[0], centre_xy[1], 0.0])
    depth = np.full((h, w), np.inf)
    # Side wall: |o_xy + t·d_xy| = r, the nearer root, with 0 <= z <= height.
    a = rays[..., 0] ** 2 + rays[..., 1] ** 2
    b = 2 * (o[0] * rays[..., 0] + o[1] * rays[..., 1])
    c = o[0] ** 2 + o[1] ** 2 - radius**2
    disc = b**2 - 4 * a * c
    with np.errstate(invalid="ignore", divide="ignore"):
        t_side = (-b - np.sqrt(disc)) / (2 * a)
        z_side = o[2] + t_side * rays[..., 2]
        side = (disc > 0) & (t_side > 0) & (z_side >= 0) & (z_side <= height)
        depth[side] = t_side[side]
        # Top cap: z = height, inside the radius.
        t_top = (height - o[2]) / rays[..., 2]
    x_top = o[0] + t_top * rays[..., 0]
    y_top = o[1] + t_top * rays[..., 1]
    top = (t_top > 0) & (x_top**2 + y_top**2 <= radius**2) & (t_top < depth)
    depth[top] = t_top[top]
    depth[~np.isfinite(depth)] = 0.0
    return depth
