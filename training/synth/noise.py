"""A placeholder RealSense-like depth noise model (data-feasibility.md §3; not fitted to a real sensor).

Axial noise σ(z) = 1 mm + 1.9 mm · (z − 0.4 m)², and holes: half of the pixels whose depth gradient exceeds
1 cm per pixel (object edges, grazing surfaces) drop to 0, as stereo matching fails there.
"""

from __future__ import annotations

import numpy as np


def add_depth_noise(depth_m: np.ndarray, rng: np.random.Generator, hole_fraction: float = 0.5) -> np.ndarray:
    """Return a noisy copy of ``depth_m`` (H, W) float metres; 0 stays 0 (invalid)."""
    depth = np.asarray(depth_m, dtype=np.float64)
    valid = depth > 0
    sigma = 0.001 + 0.0019 * (depth - 0.4) ** 2
    noisy = np.where(valid, depth + rng.standard_normal(depth.shape) * sigma, 0.0)
    gy, gx = np.gradient(depth)
    edge = np.hypot(gx, gy) > 0.01
    holes = edge & (rng.random(depth.shape) < hole_fraction)
    noisy[holes] = 0.0
    return np.clip(noisy, 0.0, None)
