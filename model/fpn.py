"""Feature pyramid (Lin et al., 2017) sized from the encoder's feature channels."""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn


class FPN(nn.Module):
    """1×1 laterals to ``channels`` + a nearest-neighbour top-down path.

    Input: encoder features at strides 4, 8, 16, 32. Output: [P2, P3, P4, P5], each ``channels`` wide.
    No 3×3 smoothing convs: the heads that read P3 and the region sampler that reads P2 carry their own
    convs/FC layers, and the smoothing convs would cost more than the whole encoder's last stages.
    """

    def __init__(self, in_channels: tuple[int, ...], channels: int) -> None:
        super().__init__()
        self.laterals = nn.ModuleList(
            [nn.Sequential(nn.Conv2d(c, channels, 1, bias=False), nn.BatchNorm2d(channels)) for c in in_channels]
        )

    def forward(self, features: list[torch.Tensor]) -> list[torch.Tensor]:
        laterals = [lat(f) for lat, f in zip(self.laterals, features, strict=True)]
        outs = [laterals[-1]]
        for lateral in reversed(laterals[:-1]):
            top = F.interpolate(outs[0], size=lateral.shape[-2:], mode="nearest")
            outs.insert(0, lateral + top)
        return outs
