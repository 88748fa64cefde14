"""E3GNet training losses, one function per head, on the targets of ``training/targets.py``.

- Location heatmap: CenterNet's penalty-reduced focal loss (Zhou et al., 2019; HGGD uses the same
  family, ../shared/research/model-anchors.md §2.4), normalised by the number of positive cells.
- θ bins: cross-entropy against the score-weighted histogram of GT bins in each positive cell (a
  one-hot target when one grasp is there; a soft one keeps argmax on the dominant angle when many).
- Offsets (θ, width, depth, regional refinements): smooth-L1 on the *decoded* values in physical
  units (1 cm, 3°), so every term is about 1 for a typical error and the weights stay readable.
- (γ, β) anchors: quality focal loss (Li et al., "Generalized Focal Loss", 2020) on the Gaussian soft
  labels, normalised by the total label mass — HGGD's 0.99 hard threshold discards most labels.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch
import torch.nn.functional as F

from model.config import E3GNetConfig
from model.e3gnet import DEPTH_OFFSET_SCALE

CM = 0.01
THREE_DEG = math.radians(3.0)


@dataclass(frozen=True)
class LossWeights:
    """Per-term weights of the total loss."""

    heatmap: float = 1.0
    theta_cls: float = 1.0
    theta_offset: float = 0.5
    width: float = 0.5
    depth: float = 0.5
    rotation: float = 1.0
    refine_width: float = 0.5
    refine_theta: float = 0.5
    refine_offset: float = 0.5


def heatmap_focal_loss(
    logits: torch.Tensor, target: torch.Tensor, alpha: float = 2.0, beta: float = 4.0
) -> torch.Tensor:
    """CenterNet focal loss; ``logits`` (B, 1, h, w), ``target`` (B, h, w) with exact 1 at positives."""
    logits = logits[:, 0]
    pos = target >= 1.0
    log_p, log_1mp = F.logsigmoid(logits), F.logsigmoid(-logits)
    p = log_p.exp()
    pos_term = ((1 - p) ** alpha * log_p)[pos].sum()
    neg_term = ((1 - target) ** beta * p**alpha * log_1mp)[~pos].sum()
    return -(pos_term + neg_term) / pos.sum().clamp(min=1)


def _masked_mean(values: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
    """Mean of ``values`` where ``mask``; exactly 0 (with a gradient path) when the mask is empty."""
    mask = mask.to(values.dtype)
    return (values * mask).sum() / mask.sum().clamp(min=1.0)


def dense_losses(
    out: dict[str, torch.Tensor], tgt: dict[str, torch.Tensor], config: E3GNetConfig
) -> dict[str, torch.Tensor]:
    """Losses of the dense heads. ``out`` from ``forward_dense``; ``tgt`` batched ``dense_*`` targets."""
    pos = tgt["dense_heat"] >= 1.0  # (B, h, w)
    ce = -(tgt["dense_theta_dist"] * F.log_softmax(out["theta_logits"], dim=1)).sum(1)
    theta_pred = torch.tanh(out["theta_offset"]) * 0.5
    theta_err = F.smooth_l1_loss(theta_pred, tgt["dense_theta_offset"], reduction="none", beta=1.0)
    bin_deg = 180.0 / config.head.num_theta_bins
    theta_err = theta_err * (bin_deg / 3.0)  # bin fractions → units of 3°
    width_pred = torch.sigmoid(out["width"][:, 0]) * config.gripper.max_width
    depth_pred = torch.tanh(out["depth_offset"][:, 0]) * DEPTH_OFFSET_SCALE
    reg = tgt["dense_reg_mask"]
    return {
        "heatmap": heatmap_focal_loss(out["heatmap"], tgt["dense_heat"]),
        "theta_cls": _masked_mean(ce, pos),
        "theta_offset": _masked_mean(theta_err, tgt["dense_theta_mask"]),
        "width": _masked_mean(F.smooth_l1_loss(width_pred / CM, tgt["dense_width"] / CM, reduction="none"), reg),
        "depth": _masked_mean(F.smooth_l1_loss(depth_pred / CM, tgt["dense_depth_offset"] / CM, reduction="none"), reg),
    }


def quality_focal_loss(
    logits: torch.Tensor, soft: torch.Tensor, weight: torch.Tensor | None = None, beta: float = 2.0
) -> torch.Tensor:
    """Quality focal loss summed over (optionally weighted) entries and divided by the label mass (≥ 1)."""
    loss = F.binary_cross_entropy_with_logits(logits, soft, reduction="none")
    loss = loss * (torch.sigmoid(logits) - soft).abs().pow(beta)
    if weight is not None:
        loss, soft = loss * weight, soft * weight
    return loss.sum() / soft.sum().clamp(min=1.0)


def region_losses(
    out: dict[str, torch.Tensor], tgt: dict[str, torch.Tensor], config: E3GNetConfig
) -> dict[str, torch.Tensor]:
    """Losses of the regional head. ``out`` from ``forward_regions``; ``tgt`` batched ``rot_*`` targets."""
    refine = out["refine"]  # (B, K, A, 5)
    target = tgt["rot_refine"]
    mask = tgt["rot_refine_mask"]
    region_ok = tgt["region_valid"][..., None].to(out["rotation"].dtype)
    width = torch.sigmoid(refine[..., 0]) * config.gripper.max_width
    dtheta = torch.tanh(refine[..., 1]) * (math.pi / config.head.num_theta_bins / 2)
    offset = torch.tanh(refine[..., 2:5]) * config.region.max_offset
    offset_err = F.smooth_l1_loss(offset / CM, target[..., 2:5] / CM, reduction="none").sum(-1)
    return {
        "rotation": quality_focal_loss(out["rotation"], tgt["rot_rotation"], region_ok),
        "refine_width": _masked_mean(F.smooth_l1_loss(width / CM, target[..., 0] / CM, reduction="none"), mask),
        "refine_theta": _masked_mean(
            F.smooth_l1_loss(dtheta / THREE_DEG, target[..., 1] / THREE_DEG, reduction="none"), mask
        ),
        "refine_offset": _masked_mean(offset_err, mask),
    }


def total_loss(terms: dict[str, torch.Tensor], weights: LossWeights | None = None) -> torch.Tensor:
    """Weighted sum of the named loss terms."""
    weights = weights or LossWeights()
    return sum(getattr(weights, name) * value for name, value in terms.items())
