"""E3GNet's hierarchical heatmaps: the dense location heatmap head on P3 and the regional rotation heatmap head.

The paper's two heads. :class:`LocationHeatmapHead` says *where* to grasp (per cell of P3, with the cell's
θ bins, width and depth offset); :class:`RotationHeatmapHead` says *how*, scoring the (γ, β) rotation anchors
of each region that Region Feature Propagation (:mod:`model.region_feature_propagation`) sampled.
In :class:`~model.e3gnet.E3GNet` they sit at the attributes ``global_heads`` and ``regional_head``: those
names form the state-dict keys of every weights file and checkpoint, so they stay.
"""

from __future__ import annotations

import torch
from torch import nn

from model.config import HeadConfig, RegionConfig

__all__ = ["LocationHeatmapHead", "RotationHeatmapHead"]


class LocationHeatmapHead(nn.Module):
    """The location heatmap and the other dense per-cell predictions at ``head_stride``.

    Output channels (in this order): 1 location-heatmap logit, T θ-bin logits, T θ offsets (fraction of a
    bin, in [−0.5, 0.5] after tanh/2), 1 width (fraction of the gripper stroke after sigmoid), 1 depth
    offset (grasp point behind the observed surface, metres / 0.05).
    """

    def __init__(self, channels: int, config: HeadConfig) -> None:
        super().__init__()
        t = config.num_theta_bins
        self.num_theta_bins = t
        self.body = nn.Sequential(
            nn.Conv2d(channels, channels, 3, padding=1, bias=False), nn.BatchNorm2d(channels), nn.ReLU(inplace=True)
        )
        self.out = nn.Conv2d(channels, 1 + 2 * t + 2, 1)
        # Focal-loss prior (RetinaNet): start the heatmap at p ≈ 0.01 so early training is stable.
        assert self.out.bias is not None
        with torch.no_grad():
            self.out.bias[0].fill_(-4.6)

    def forward(self, p3: torch.Tensor) -> dict[str, torch.Tensor]:
        """(B, C, h, w) → dict of (B, ·, h, w) raw outputs (logits / pre-activations)."""
        y = self.out(self.body(p3))
        t = self.num_theta_bins
        return {
            "heatmap": y[:, :1],
            "theta_logits": y[:, 1 : 1 + t],
            "theta_offset": y[:, 1 + t : 1 + 2 * t],
            "width": y[:, 1 + 2 * t : 2 + 2 * t],
            "depth_offset": y[:, 2 + 2 * t : 3 + 2 * t],
        }


class RotationHeatmapHead(nn.Module):
    """The regional head: two FC layers from flattened region features to the (γ, β) rotation heatmap + refinements.

    Input: (N, C, s, s) region features. Output: ``rotation`` (N, A) anchor logits and ``refine``
    (N, A, 5) raw per-anchor refinements: width, dθ, and the centre offset (dx, dy, dz) in the camera frame.
    """

    def __init__(self, in_channels: int, config: RegionConfig) -> None:
        super().__init__()
        self.num_anchors = config.num_anchors
        flat = in_channels * config.grid_size * config.grid_size
        self.fc1 = nn.Sequential(nn.Linear(flat, config.hidden), nn.ReLU(inplace=True))
        self.fc2 = nn.Linear(config.hidden, self.num_anchors * 6)
        with torch.no_grad():
            self.fc2.bias[: self.num_anchors].fill_(-4.6)

    def forward(self, regions: torch.Tensor) -> dict[str, torch.Tensor]:
        """(N, C, s, s) → ``rotation`` (N, A) logits and ``refine`` (N, A, 5) raw refinements."""
        y = self.fc2(self.fc1(regions.flatten(1)))
        a = self.num_anchors
        return {"rotation": y[:, :a], "refine": y[:, a:].reshape(-1, a, 5)}
