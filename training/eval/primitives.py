"""Simple object models (surface points with outward normals) for tests, checks and toy scenes.

Boxes and cylinders are sampled on a regular grid over each face, so counts and contact geometry are
exactly predictable; all shapes are centred on their own frame's origin.
"""

from __future__ import annotations

import numpy as np

__all__ = ["box_surface", "cylinder_surface", "table_block"]


def _grid(extent_a: float, extent_b: float, spacing: float) -> tuple[np.ndarray, np.ndarray]:
    na = max(int(round(extent_a / spacing)), 1) + 1
    nb = max(int(round(extent_b / spacing)), 1) + 1
    a, b = np.meshgrid(np.linspace(-extent_a / 2, extent_a / 2, na), np.linspace(-extent_b / 2, extent_b / 2, nb))
    return a.reshape(-1), b.reshape(-1)


def box_surface(size: tuple[float, float, float], spacing: float = 0.002) -> tuple[np.ndarray, np.ndarray]:
    """Points and outward normals on the six faces of an axis-aligned box centred at the origin.

    Args:
        size: (sx, sy, sz) edge lengths in metres.
        spacing: grid step on each face (m).

    Returns:
        points (P, 3) and unit normals (P, 3); edge points appear once per adjoining face.
    """
    half = np.asarray(size, dtype=np.float64) / 2
    points, normals = [], []
    for axis in range(3):
        u, v = [k for k in range(3) if k != axis]
        a, b = _grid(2 * half[u], 2 * half[v], spacing)
        for sign in (-1.0, 1.0):
            p = np.zeros((len(a), 3))
            p[:, u], p[:, v], p[:, axis] = a, b, sign * half[axis]
            n = np.zeros_like(p)
            n[:, axis] = sign
            points.append(p)
            normals.append(n)
    return np.concatenate(points), np.concatenate(normals)


def cylinder_surface(radius: float, height: float, spacing: float = 0.002) -> tuple[np.ndarray, np.ndarray]:
    """Points and outward normals on a closed cylinder (axis z) centred at the origin."""
    n_around = max(int(np.ceil(2 * np.pi * radius / spacing)), 8)
    n_up = max(int(round(height / spacing)), 1) + 1
    phi, z = np.meshgrid(
        np.linspace(0, 2 * np.pi, n_around, endpoint=False), np.linspace(-height / 2, height / 2, n_up)
    )
    side = np.stack([radius * np.cos(phi), radius * np.sin(phi), z], axis=-1).reshape(-1, 3)
    side_n = np.stack([np.cos(phi), np.sin(phi), np.zeros_like(z)], axis=-1).reshape(-1, 3)
    a, b = _grid(2 * radius, 2 * radius, spacing)
    disc = a**2 + b**2 <= radius**2
    caps, caps_n = [], []
    for sign in (-1.0, 1.0):
        caps.append(np.stack([a[disc], b[disc], np.full(disc.sum(), sign * height / 2)], axis=1))
        caps_n.append(np.tile([0.0, 0.0, sign], (int(disc.sum()), 1)))
    return np.concatenate([side, *caps]), np.concatenate([side_n, *caps_n])


def table_block(
    size_xy: float = 1.0, thickness: float = 0.05, step_xy: float = 0.008, step_z: float = 0.01
) -> np.ndarray:
    """graspnetAPI's table: a regular point block x, y ∈ [−size/2, size/2], z ∈ [−thickness, 0].

    The defaults give its 125 × 125 × 6 grid (table frame, top face at z = 0).
    """
    nxy = int(round(size_xy / step_xy))
    nz = int(round(thickness / step_z)) + 1
    xy = np.linspace(-size_xy / 2, size_xy / 2, nxy)
    z = np.linspace(-thickness, 0.0, nz)
    gx, gy, gz = np.meshgrid(xy, xy, z, indexing="ij")
    return np.stack([gx.reshape(-1), gy.reshape(-1), gz.reshape(-1)], axis=1)
