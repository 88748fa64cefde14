"""GraspNet-1Billion's dense per-object grasp labels (``grasp_label/NNN_labels.npz``, GraspNet's own format).

A file holds ``points`` (N, 3) grasp points in the object frame, ``offsets`` (N, V, A, D, 3) = in-plane angle /
depth / width per (point, approach view, angle, depth) and ``scores`` (N, V, A, D) = the friction coefficient μ
at which the grasp is force-closure (−1 = none); the V views are graspnetAPI's Fibonacci template
(:func:`graspnet_views`). ``training.dataset.GraspNetLayout`` reads these files and ours
(``training.labels.antipodal``) alike; this module holds only the dense format.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np


class DenseLabelError(ValueError):
    """A dense label file is unreadable or inconsistent; the message names the file."""


def graspnet_views(count: int = 300) -> np.ndarray:
    """graspnetAPI's approach-view template: ``count`` Fibonacci-lattice points on the unit sphere."""
    phi = (np.sqrt(5) - 1) / 2
    i = np.arange(count, dtype=np.float64)
    z = (2 * i + 1) / count - 1
    r = np.sqrt(1 - z**2)
    return np.stack([r * np.cos(2 * i * np.pi * phi), r * np.sin(2 * i * np.pi * phi), z], axis=1)


def viewpoint_to_matrix(towards: np.ndarray, angles: np.ndarray) -> np.ndarray:
    """GraspNet's (approach, in-plane angle) → rotation, (N, 3) and (N,) → (N, 3, 3).

    x = approach, y = the horizontal unit vector (−x_y, x_x, 0) (or (0, 1, 0) when x is vertical),
    z = x × y, then a rotation by ``angle`` about x.
    """
    x = towards / np.linalg.norm(towards, axis=1, keepdims=True)
    y = np.stack([-x[:, 1], x[:, 0], np.zeros(len(x))], axis=1)
    vertical = np.linalg.norm(y, axis=1) < 1e-12
    y[vertical] = [0.0, 1.0, 0.0]
    y /= np.linalg.norm(y, axis=1, keepdims=True)
    z = np.cross(x, y)
    base = np.stack([x, y, z], axis=-1)
    c, s = np.cos(angles), np.sin(angles)
    spin = np.zeros((len(x), 3, 3))
    spin[:, 0, 0] = 1
    spin[:, 1, 1], spin[:, 1, 2], spin[:, 2, 1], spin[:, 2, 2] = c, -s, s, c
    return base @ spin


def subset_indices(count: int, limit: int | None, rng: np.random.Generator) -> np.ndarray:
    """All of ``range(count)``, or a sorted random subset of ``limit`` of them."""
    if limit is None or count <= limit:
        return np.arange(count)
    return np.sort(rng.choice(count, size=limit, replace=False))


@dataclass
class DenseLabels:
    """GraspNet's own per-object labels.

    Attributes:
        points: (N, 3) grasp points in the object frame (m).
        offsets: (N, V, A, D, 3) in-plane angle (rad), depth (m), width (m).
        friction: (N, V, A, D) force-closure friction coefficient μ; ≤ 0 = not a grasp.
    """

    points: np.ndarray
    offsets: np.ndarray
    friction: np.ndarray

    @classmethod
    def load(cls, path: Path) -> DenseLabels:
        """Read and shape-check one ``NNN_labels.npz``; raises :class:`DenseLabelError`."""
        try:
            with np.load(path, allow_pickle=False) as data:
                dense = cls(
                    points=data["points"].astype(np.float64),
                    offsets=data["offsets"].astype(np.float64),
                    friction=data["scores"].astype(np.float64),
                )
        except Exception as exc:
            raise DenseLabelError(f"unreadable grasp label file {path}: {exc}") from None
        n = len(dense.points)
        if dense.offsets.shape[:1] != (n,) or dense.offsets.shape[-1] != 3:
            raise DenseLabelError(f"inconsistent shapes in grasp label file {path}")
        if dense.friction.shape != dense.offsets.shape[:-1]:
            raise DenseLabelError(f"inconsistent shapes in grasp label file {path}")
        return dense

    def grasps(
        self, collision: np.ndarray, max_friction: float, max_per_object: int | None, rng: np.random.Generator
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray] | None:
        """Collision-free force-closure grasps in the object frame, or None when there are none.

        Args:
            collision: (N, V, A, D) bool, the scene's collision flags of this object (same shape as ``friction``).
            max_friction: keep grasps with 0 < μ ≤ this.
            max_per_object: keep at most this many (a random subset drawn from ``rng``).
            rng: the subset's generator.

        Returns:
            (scores = 1.1 − μ, widths, depths, points (M, 3), rotations (M, 3, 3)).
        """
        mask = (self.friction > 0) & (self.friction <= max_friction) & ~collision
        idx = np.nonzero(mask)
        keep = subset_indices(len(idx[0]), max_per_object, rng)
        idx = tuple(i[keep] for i in idx)
        if len(idx[0]) == 0:
            return None
        offsets = self.offsets[idx]
        views = graspnet_views(self.friction.shape[1])[idx[1]]
        rotations = viewpoint_to_matrix(-views, offsets[:, 0])
        return (1.1 - self.friction[idx], offsets[:, 2], offsets[:, 1], self.points[idx[0]], rotations)
