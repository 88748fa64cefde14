"""MobileOne encoder, written for E3GNet's 6-channel geometry-aware input.

Follows "MobileOne: An Improved One millisecond Mobile Backbone" (Vasu et al., CVPR 2023): each block
trains as a sum of k conv+BN branches, a 1×1 conv+BN "scale" branch and a BN identity branch, and
reparameterises exactly into a single conv for inference. Stage widths and branch counts per variant
are in ``model.config.MOBILEONE_VARIANTS``.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn

from model.config import EncoderConfig


def _fuse_conv_bn(kernel: torch.Tensor, bn: nn.BatchNorm2d) -> tuple[torch.Tensor, torch.Tensor]:
    """Fold an eval-mode BatchNorm into the preceding bias-free conv kernel."""
    std = (bn.running_var + bn.eps).sqrt()
    scale = bn.weight / std
    return kernel * scale.reshape(-1, 1, 1, 1), bn.bias - bn.running_mean * scale


class ConvBN(nn.Sequential):
    """Bias-free conv followed by BatchNorm."""

    def __init__(self, in_ch: int, out_ch: int, kernel_size: int, stride: int = 1, groups: int = 1) -> None:
        super().__init__(
            nn.Conv2d(in_ch, out_ch, kernel_size, stride, kernel_size // 2, groups=groups, bias=False),
            nn.BatchNorm2d(out_ch),
        )


class MobileOneBlock(nn.Module):
    """Over-parameterised conv block that reparameterises into one conv + ReLU.

    Args:
        in_ch, out_ch: channels.
        kernel_size: 3 for depthwise/full blocks, 1 for pointwise blocks.
        stride: 1 or 2.
        groups: ``in_ch`` for depthwise blocks.
        num_branches: train-time k×k conv+BN branches (k in the paper).

    Example:
        >>> block = MobileOneBlock(8, 8, 3, groups=8, num_branches=4).eval()
        >>> x = torch.randn(1, 8, 16, 16)
        >>> y = block(x); block.reparameterize()
        >>> torch.allclose(y, block(x), atol=1e-5)
        True
    """

    def __init__(
        self, in_ch: int, out_ch: int, kernel_size: int, stride: int = 1, groups: int = 1, num_branches: int = 1
    ) -> None:
        super().__init__()
        self.in_ch, self.out_ch, self.kernel_size = in_ch, out_ch, kernel_size
        self.stride, self.groups = stride, groups
        self.branches = nn.ModuleList([ConvBN(in_ch, out_ch, kernel_size, stride, groups) for _ in range(num_branches)])
        self.scale = ConvBN(in_ch, out_ch, 1, stride, groups) if kernel_size > 1 else None
        self.identity = nn.BatchNorm2d(in_ch) if in_ch == out_ch and stride == 1 else None
        self.fused: nn.Conv2d | None = None
        self.act = nn.ReLU(inplace=True)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        if self.fused is not None:
            return self.act(self.fused(x))
        out = sum(branch(x) for branch in self.branches)
        if self.scale is not None:
            out = out + self.scale(x)
        if self.identity is not None:
            out = out + self.identity(x)
        return self.act(out)

    def _fused_kernel_bias(self) -> tuple[torch.Tensor, torch.Tensor]:
        k = self.kernel_size
        pad = k // 2
        kernel = torch.zeros_like(self.branches[0][0].weight)
        bias = torch.zeros(self.out_ch, device=kernel.device, dtype=kernel.dtype)
        for branch in self.branches:
            w, b = _fuse_conv_bn(branch[0].weight, branch[1])
            kernel, bias = kernel + w, bias + b
        if self.scale is not None:
            w, b = _fuse_conv_bn(self.scale[0].weight, self.scale[1])
            kernel, bias = kernel + F.pad(w, [pad, pad, pad, pad]), bias + b
        if self.identity is not None:
            # The identity is a k×k kernel with a 1 at the centre of each channel's own input slice.
            per_group = self.in_ch // self.groups
            ident = torch.zeros_like(kernel)
            for c in range(self.in_ch):
                ident[c, c % per_group, pad, pad] = 1.0
            w, b = _fuse_conv_bn(ident, self.identity)
            kernel, bias = kernel + w, bias + b
        return kernel, bias

    @torch.no_grad()
    def reparameterize(self) -> None:
        """Replace the branches by one conv computing the same function (BN in eval statistics)."""
        if self.fused is not None:
            return
        kernel, bias = self._fused_kernel_bias()
        conv = nn.Conv2d(
            self.in_ch,
            self.out_ch,
            self.kernel_size,
            self.stride,
            self.kernel_size // 2,
            groups=self.groups,
            device=kernel.device,
            dtype=kernel.dtype,
        )
        conv.weight.copy_(kernel)
        conv.bias.copy_(bias)
        self.fused = conv
        self.branches = nn.ModuleList()
        self.scale = None
        self.identity = None


class MobileOneEncoder(nn.Module):
    """MobileOne backbone returning feature maps at strides 4, 8, 16 and 32.

    Input (B, C, H, W) with C = ``config.in_channels`` (6: RGB, depth, ray grid). Output: a list of 4
    tensors, ``feature_channels`` wide, at H/4 … H/32 (ceil division).
    """

    def __init__(self, config: EncoderConfig) -> None:
        super().__init__()
        widths, k = config.widths, config.num_branches
        self.stem = MobileOneBlock(config.in_channels, widths[0], 3, stride=2, num_branches=k)
        stages = []
        in_ch = widths[0]
        for out_ch, depth in zip(widths[1:], config.depths, strict=True):
            blocks: list[nn.Module] = []
            for i in range(depth):
                stride = 2 if i == 0 else 1
                blocks.append(MobileOneBlock(in_ch, in_ch, 3, stride, groups=in_ch, num_branches=k))
                blocks.append(MobileOneBlock(in_ch, out_ch, 1, 1, num_branches=k))
                in_ch = out_ch
            stages.append(nn.Sequential(*blocks))
        self.stages = nn.ModuleList(stages)
        self.feature_channels: tuple[int, ...] = tuple(widths[1:])

    def forward(self, x: torch.Tensor) -> list[torch.Tensor]:
        x = self.stem(x)
        features = []
        for stage in self.stages:
            x = stage(x)
            features.append(x)
        return features


def reparameterize_model(module: nn.Module) -> nn.Module:
    """Reparameterise every :class:`MobileOneBlock` in ``module`` in place (call in eval mode)."""
    for m in module.modules():
        if isinstance(m, MobileOneBlock):
            m.reparameterize()
    return module
