"""Antipodal contact geometry on the observed cloud: surface normals and a per-grasp contact score.

The score is the analytic baseline's two-contact test (dex-net's antipodal criterion, see
``model/baseline.py``) applied to a grasp the network proposed: among the observed points between the
jaws, the outermost ones on each side (within :data:`CONTACT_BAND_M` of the extreme along the closing
axis) are where the jaws touch first; their mean outward normal should point along the closing axis,
away from the other jaw. With ``c`` the cosine of the worse of the two contacts,
``score = (1 + c) / 2``: 1 for faces square to the closing axis, 0.5 for a contact seen edge-on (a flat
top face between the jaws: a single view rarely shows both sides, so that is neutral, not a veto), 0 for
faces turned the wrong way. Normals face the camera, so unseen back faces never count for or against.

Ranking with :func:`combine_scores` keeps the network in charge: the candidates (poses, widths, depths)
are the network's, and its score enters the geometric mean with the same weight as the contacts.
"""

from __future__ import annotations

import numpy as np
from e3grasp_client.grasps import Grasps

from model.geometry import depth_to_points
from model.gripper import GripperGeometry
from model.types import CameraIntrinsics

__all__ = ["CONTACT_BAND_M", "GEOMETRY_WEIGHT", "combine_scores", "contact_scores", "estimate_normals"]

CONTACT_BAND_M = 0.005
# Exponent of the contact score in the weighted geometric mean (0 = network only, 1 = geometry only).
GEOMETRY_WEIGHT = 0.5
# Normals from every NORMAL_STRIDE-th pixel of the caller's cloud: contacts need direction, not density.
NORMAL_STRIDE = 2


def estimate_normals(points: np.ndarray, valid: np.ndarray, step: int = 2, max_jump: float = 0.03) -> np.ndarray:
    """Per-pixel unit normals of an (H, W, 3) point map, facing the camera; NaN where undefined.

    Central differences over ``step`` pixels; a pixel whose stencil crosses a depth jump larger than
    ``max_jump`` × its depth (an object's silhouette) gets no normal.

    Args:
        points: (H, W, 3) camera-frame point map.
        valid: (H, W) bool, pixels with a depth.
        step: central-difference offset (pixels).
        max_jump: relative depth difference across the stencil beyond which the pixel is an edge.

    Returns:
        (H, W, 3) float64 normals, NaN rows where undefined.
    """
    h, w, _ = points.shape
    normals = np.full((h, w, 3), np.nan)
    s = step
    if h <= 2 * s or w <= 2 * s:
        return normals
    centre = points[s:-s, s:-s]
    right, left = points[s:-s, 2 * s :], points[s:-s, : -2 * s]
    down, up = points[2 * s :, s:-s], points[: -2 * s, s:-s]
    ok = valid[s:-s, s:-s] & valid[s:-s, 2 * s :] & valid[s:-s, : -2 * s] & valid[2 * s :, s:-s]
    ok &= valid[: -2 * s, s:-s]
    z = np.maximum(centre[..., 2], 1e-6)
    for neighbour in (right, left, down, up):
        ok &= np.abs(neighbour[..., 2] - centre[..., 2]) < max_jump * z
    n = np.cross(right - left, down - up)
    length = np.linalg.norm(n, axis=-1, keepdims=True)
    ok &= length[..., 0] > 1e-12
    n = n / np.maximum(length, 1e-12)
    # Face the camera: the normal points back along the viewing ray.
    flip = np.einsum("hwk,hwk->hw", n, centre) > 0
    n[flip] *= -1.0
    n[~ok] = np.nan
    normals[s:-s, s:-s] = n
    return normals


def contact_scores(
    grasps: Grasps,
    depth_m: np.ndarray,
    intrinsics: CameraIntrinsics,
    gripper: GripperGeometry = GripperGeometry(),
) -> np.ndarray:
    """(N,) antipodal contact score in [0, 1] of each grasp against the observed cloud.

    Args:
        grasps: grasps in the camera frame of ``depth_m``.
        depth_m: (H, W) metric depth, 0 = invalid.
        intrinsics: intrinsics of ``depth_m``.
        gripper: finger height and palm depth bound the closing region (as in the collision check).

    Returns:
        (N,) float64; 0 for a grasp with fewer than 3 points with normals between its jaws.
    """
    n = len(grasps)
    scores = np.zeros(n)
    if n == 0:
        return scores
    depth = np.where(np.isfinite(depth_m) & (depth_m > 0), depth_m, 0.0).astype(np.float64)
    k = intrinsics
    point_map = depth_to_points(depth, k.fx, k.fy, k.cx, k.cy)
    normal_map = estimate_normals(point_map, depth > 0)
    s = NORMAL_STRIDE
    points, normals = point_map[::s, ::s], normal_map[::s, ::s]
    h, w = points.shape[:2]
    fx, fy, cx, cy = k.fx / s, k.fy / s, k.cx / s, k.cy / s
    half_h = gripper.height / 2
    for i in range(n):
        rot, t = grasps.rotations[i], grasps.translations[i]
        half_w, reach = float(grasps.widths[i]) / 2, float(grasps.depths[i])
        radius = float(np.sqrt(max(reach, gripper.palm_depth) ** 2 + half_w**2 + half_h**2))
        # Everything within the radius of t images inside this window (2x slack for off-axis rays).
        pad = int(np.ceil(2.0 * radius * max(fx, fy) / max(t[2] - radius, 0.05)))
        u, v = int(round(fx * t[0] / t[2] + cx)), int(round(fy * t[1] / t[2] + cy))
        window = (
            slice(max(v - pad, 0), max(min(v + pad + 1, h), 0)),
            slice(max(u - pad, 0), max(min(u + pad + 1, w), 0)),
        )
        near_points, near_normals = points[window].reshape(-1, 3), normals[window].reshape(-1, 3)
        usable = np.isfinite(near_normals).all(axis=1)
        near_points, near_normals = near_points[usable], near_normals[usable]
        local = (near_points - t) @ rot
        between = (
            (local[:, 0] > -gripper.palm_depth)
            & (local[:, 0] < reach)
            & (np.abs(local[:, 1]) <= half_w)
            & (np.abs(local[:, 2]) <= half_h)
        )
        if np.count_nonzero(between) < 3:
            continue
        y = local[between, 1]
        closing_component = near_normals[between] @ rot[:, 1]  # normal · closing axis
        left = y <= y.min() + CONTACT_BAND_M
        right = y >= y.max() - CONTACT_BAND_M
        # Outward normals: the −y contact's normal points to −y, the +y contact's to +y.
        cos_left = -float(np.mean(closing_component[left]))
        cos_right = float(np.mean(closing_component[right]))
        scores[i] = (1.0 + min(cos_left, cos_right)) / 2.0
    return np.clip(scores, 0.0, 1.0)


def combine_scores(network: np.ndarray, contact: np.ndarray, weight: float = GEOMETRY_WEIGHT) -> np.ndarray:
    """Weighted geometric mean network^(1 − weight) · contact^weight, in [0, 1]."""
    network = np.clip(np.asarray(network, dtype=np.float64), 0.0, 1.0)
    contact = np.clip(np.asarray(contact, dtype=np.float64), 0.0, 1.0)
    return network ** (1.0 - weight) * contact**weight
