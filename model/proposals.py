"""Region centre proposals: heatmap peaks → 3-D points → farthest point sampling → K region centres.

The inference-time middle of E3GNet between the dense heads and Region Feature Propagation
(:meth:`model.e3gnet.E3GNet.forward_regions`). Everything is batched over the frames of a batch and over
the cells of a heatmap; the only loop left is farthest point sampling's K greedy picks
(:func:`model.region_sampling.farthest_point_sample`), which run on a precomputed distance matrix of the
candidate cells only.
"""

from __future__ import annotations

import math

import torch
import torch.nn.functional as F

from model.config import E3GNetConfig
from model.region_sampling import farthest_point_sample

__all__ = ["DEPTH_OFFSET_SCALE", "propose_centers"]

# Scales of the raw head outputs (documented once, shared with training/targets).
DEPTH_OFFSET_SCALE = 0.05  # metres per unit of the dense depth-offset output


@torch.no_grad()
def propose_centers(
    config: E3GNetConfig,
    dense: dict[str, torch.Tensor],
    depth_m: torch.Tensor,
    intrinsics: torch.Tensor,
    num_regions: int | None = None,
) -> dict[str, torch.Tensor]:
    """Heatmap peaks above threshold → 3-D points → farthest point sampling → K region centres.

    Args:
        config: the model config (head stride, θ bins, thresholds).
        dense: the dense head outputs (``heatmap``, ``theta_logits``, ``theta_offset``, ``width``,
            ``depth_offset``), each (B, ·, h, w).
        depth_m: (B, 1, H, W) metric depth of the network input (0 = invalid).
        intrinsics: (B, 4) fx, fy, cx, cy at input resolution.
        num_regions: K centres per frame (default ``config.region.num_regions``).

    Returns:
        A dict of (B, K·n, ·) tensors, n = ``theta_candidates``: ``uv`` (input px), ``z`` (grasp-point depth,
        m), ``theta``, ``heat`` (peak probability), ``width`` (fraction of stroke), ``valid`` (bool).
    """
    cfg = config
    k = num_regions or cfg.region.num_regions
    stride = cfg.head.head_stride
    heat = torch.sigmoid(dense["heatmap"])  # (B, 1, h, w)
    b, _, hh, ww = heat.shape
    peaks = heat == F.max_pool2d(heat, 3, stride=1, padding=1)
    # Depth at each cell centre pixel of the input (nearest sample; 0 = invalid).
    cell_v = (
        ((torch.arange(hh, device=heat.device) + 0.5) * stride - 0.5).round().long().clamp(0, depth_m.shape[-2] - 1)
    )
    cell_u = (
        ((torch.arange(ww, device=heat.device) + 0.5) * stride - 0.5).round().long().clamp(0, depth_m.shape[-1] - 1)
    )
    # Use the nearest valid depth inside the cell: min-pool over invalid-as-inf.
    d = torch.where(depth_m > 0, depth_m, torch.full_like(depth_m, math.inf))
    cell_depth = -F.max_pool2d(-d, kernel_size=stride, stride=stride, ceil_mode=True)[..., :hh, :ww]
    cell_depth = torch.where(torch.isfinite(cell_depth), cell_depth, torch.zeros_like(cell_depth))
    surface = cell_depth[:, 0]
    score = heat[:, 0]
    cand = peaks[:, 0] & (score > cfg.region.candidate_threshold) & (surface > 0)
    # Always keep at least the best few valid cells so a low-confidence frame still yields grasps.
    flat_score = torch.where(surface > 0, score, torch.full_like(score, -1.0)).flatten(1)
    top = flat_score.topk(min(k, flat_score.shape[1]), dim=1).indices
    cand = cand.flatten(1).scatter(1, top, flat_score.gather(1, top) > 0)
    z = (surface + torch.tanh(dense["depth_offset"][:, 0]) * DEPTH_OFFSET_SCALE).clamp(min=0.05)
    vs, us = torch.meshgrid(cell_v.float(), cell_u.float(), indexing="ij")
    fx, fy, cx, cy = (intrinsics[:, i].view(-1, 1, 1) for i in range(4))
    xyz = torch.stack([(us - cx) / fx * z, (vs - cy) / fy * z, z], dim=-1).flatten(1, 2)
    idx = farthest_point_sample(xyz, cand, k, scores=flat_score)
    n_valid = cand.sum(1, keepdim=True)
    valid = torch.arange(k, device=heat.device).view(1, -1) < n_valid
    bins = cfg.head.num_theta_bins
    t_logits = dense["theta_logits"].flatten(2).gather(2, idx[:, None].expand(-1, bins, -1))
    t_offset = dense["theta_offset"].flatten(2).gather(2, idx[:, None].expand(-1, bins, -1))
    # The n most likely θ bins of each centre each become a region (θ is multi-modal at a point:
    # a box corner can be grasped across either pair of faces).
    n = max(1, min(cfg.region.theta_candidates, bins))
    best = t_logits.topk(n, dim=1).indices  # (B, n, K)
    offset = torch.tanh(t_offset.gather(1, best)) * 0.5
    theta = ((best.float() + 0.5 + offset) * (math.pi / bins)) % math.pi
    uv = torch.stack([us.flatten().expand(b, -1).gather(1, idx), vs.flatten().expand(b, -1).gather(1, idx)], -1)
    fields = {
        "uv": uv,
        "z": z.flatten(1).gather(1, idx),
        "heat": score.flatten(1).gather(1, idx),
        "width": torch.sigmoid(dense["width"][:, 0]).flatten(1).gather(1, idx),
        "valid": valid,
    }
    # Region r = j·K + k holds centre k with its j-th θ.
    out = {name: torch.cat([value] * n, dim=1) if n > 1 else value for name, value in fields.items()}
    out["theta"] = theta.flatten(1)
    return out
