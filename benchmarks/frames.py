"""Deterministic synthetic RGB-D frames for benchmarks (no files needed)."""

from __future__ import annotations

import numpy as np

from model.types import CameraIntrinsics


def tabletop_frame(
    width: int = 1280, height: int = 720, seed: int = 0
) -> tuple[np.ndarray, np.ndarray, CameraIntrinsics]:
    """A table plane 0.6 m away with a few boxes on it, D435-like intrinsics; depth uint16 in mm.

    Returns:
        (rgb (H, W, 3) uint8, depth (H, W) uint16 mm, intrinsics).
    """
    rng = np.random.default_rng(seed)
    f = 0.72 * width  # ~ D435 colour camera's 69° horizontal field of view
    k = CameraIntrinsics(f, f, width / 2 - 0.5, height / 2 - 0.5)
    depth = np.full((height, width), 600.0)
    # Tilt the table so depth grows towards the top of the image, as in an oblique tabletop view.
    depth += (height / 2 - np.arange(height))[:, None] * (150.0 / height)
    rgb = np.zeros((height, width, 3), np.uint8)
    rgb[:] = (150, 120, 90)
    for _ in range(5):
        w, h = rng.integers(width // 16, width // 8), rng.integers(height // 10, height // 5)
        u, v = rng.integers(width // 5, 4 * width // 5 - w), rng.integers(height // 5, 4 * height // 5 - h)
        depth[v : v + h, u : u + w] -= rng.uniform(40, 90)
        rgb[v : v + h, u : u + w] = rng.integers(30, 230, 3)
    depth[rng.random((height, width)) < 0.02] = 0  # sensor holes
    return rgb, depth.astype(np.uint16), k
