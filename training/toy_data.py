"""A procedural in-memory dataset of boxes on a table, for trainer tests and GPU smoke runs.

Each view is rendered analytically (box tops as a height field over a table plane; no sides, no
shadows) with top-down ground-truth grasps across each box's short side. It exercises every part of
the training path in milliseconds and without files; it is not a substitute for the synthetic scenes.
"""

from __future__ import annotations

import numpy as np
from e3grasp_client.grasps import Grasps

from model.geometry import angles_to_rotation
from model.types import CameraIntrinsics, FrameRequest

TABLE_DEPTH_M = 0.6


class ToySource:
    """``num_views`` deterministic views of 2–4 boxes each.

    Args:
        num_views: dataset size.
        width, height: image size (px); intrinsics scale with it (D435-like field of view).
        seed: base seed; view i is generated from (seed, i).
    """

    def __init__(self, num_views: int, width: int = 320, height: int = 180, seed: int = 0) -> None:
        if num_views < 1:
            raise ValueError(f"num_views must be >= 1, got {num_views}")
        self.num_views, self.width, self.height, self.seed = num_views, width, height, seed
        f = 0.72 * width  # ≈ 70° horizontal field of view
        self.intrinsics = CameraIntrinsics(f, f, (width - 1) / 2, (height - 1) / 2)

    def views(self) -> list[tuple[int, int]]:
        """All (scene, view) ids; one view per scene."""
        return [(i, 0) for i in range(self.num_views)]

    def load(self, view: tuple[int, int]) -> tuple[FrameRequest, Grasps]:
        """Render view ``view`` → (frame with uint16 mm depth, ground-truth grasps in the camera frame)."""
        rng = np.random.default_rng((self.seed, view[0]))
        k = self.intrinsics
        u, v = np.meshgrid(np.arange(self.width), np.arange(self.height))
        rx, ry = (u - k.cx) / k.fx, (v - k.cy) / k.fy
        depth = np.full((self.height, self.width), TABLE_DEPTH_M)
        rgb = np.empty((self.height, self.width, 3), np.uint8)
        rgb[:] = rng.integers(90, 160, size=3)
        scores, widths, translations, rotations = [], [], [], []
        for _ in range(rng.integers(2, 5)):
            size = rng.uniform([0.03, 0.06, 0.03], [0.07, 0.12, 0.10])  # short side, long side, height
            yaw = rng.uniform(0, np.pi)
            center = np.array([rng.uniform(-0.15, 0.15), rng.uniform(-0.08, 0.08)])
            top = TABLE_DEPTH_M - size[2]
            # Pixel rays hitting the box top plane, expressed in the box's own (short, long) axes.
            dx, dy = rx * top - center[0], ry * top - center[1]
            a = dx * np.cos(yaw) + dy * np.sin(yaw)
            b = -dx * np.sin(yaw) + dy * np.cos(yaw)
            inside = (np.abs(a) < size[0] / 2) & (np.abs(b) < size[1] / 2) & (top < depth)
            depth[inside] = top
            rgb[inside] = rng.integers(0, 256, size=3)
            # Grasps: closing along the short axis, at points along the long axis, slight tilts.
            for s in np.linspace(-0.3, 0.3, 4) * size[1]:
                for beta in np.deg2rad([-15.0, 0.0, 15.0]):
                    p = center + s * np.array([-np.sin(yaw), np.cos(yaw)])
                    translations.append([p[0], p[1], top + 0.01])
                    rotations.append(angles_to_rotation(np.array([yaw]), np.zeros(1), np.array([beta]))[0])
                    widths.append(min(size[0] + 0.01, 0.1))
                    scores.append(1.0 - abs(beta))
        depth_mm = np.round(depth * 1000 * rng.normal(1.0, 0.001, depth.shape)).astype(np.uint16)
        frame = FrameRequest(rgb=rgb, depth=depth_mm, intrinsics=k, depth_scale=0.001)
        grasps = Grasps(scores, widths, np.array(translations), np.array(rotations))
        return frame, grasps
