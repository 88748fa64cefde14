"""Region Feature Propagation (E3GNet §III-C): region centres on the location heatmap, then their features.

The middle of E3GNet between the location heatmap head and the rotation heatmap head
(:mod:`model.heatmap_heads`), in two steps:

1. :func:`propose_region_centers`: location-heatmap peaks → 3-D points → farthest point sampling → K region
   centres, each with its in-plane angle θ from the dense θ bins. Batched over the frames of a batch and
   the cells of a heatmap; the only loop left is farthest point sampling's K greedy picks
   (:func:`farthest_point_sample`), on a precomputed distance matrix of the candidate cells only.
2. :func:`propagate_region_features`: E3GNet replaces HGGD's point-cloud grouping by sampling an s×s grid of
   FPN features around each region centre with ``grid_sample``. The grid spans a fixed metric extent, so its
   size in pixels is ``radius · f / z``, and it is rotated by the region's θ so the rotation heatmap head
   sees every region in its own grasp-aligned frame (u axis = closing direction). Two geometry channels
   (depth relative to the centre, validity) join the features.
"""

from __future__ import annotations

import math

import numpy as np
import torch
import torch.nn.functional as F

from model import native
from model.config import E3GNetConfig, RegionConfig

__all__ = [
    "DEPTH_OFFSET_SCALE",
    "farthest_point_sample",
    "propagate_region_features",
    "propose_region_centers",
    "region_grid",
    "sample_regions",
]

# Scales of the raw head outputs (documented once, shared with training/targets).
DEPTH_OFFSET_SCALE = 0.05  # metres per unit of the dense depth-offset output
# Above this many valid points per frame the (M, M) distance matrix would cost more memory than it saves.
_MAX_MATRIX_POINTS = 1024


@torch.no_grad()
def propose_region_centers(
    config: E3GNetConfig,
    dense: dict[str, torch.Tensor],
    depth_m: torch.Tensor,
    intrinsics: torch.Tensor,
    num_regions: int | None = None,
) -> dict[str, torch.Tensor]:
    """Location-heatmap peaks above threshold → 3-D points → farthest point sampling → K region centres.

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
    surface = _cell_depth(depth_m, stride, hh, ww)
    z = (surface + torch.tanh(dense["depth_offset"][:, 0]) * DEPTH_OFFSET_SCALE).clamp(min=0.05)
    n = max(1, min(cfg.region.theta_candidates, cfg.head.num_theta_bins))
    compiled = _native_proposals(cfg, dense, heat, surface, z, intrinsics, depth_m.shape[-2:], k, n)
    if compiled is not None:
        return compiled
    peaks = heat == F.max_pool2d(heat, 3, stride=1, padding=1)
    # Depth at each cell centre pixel of the input (nearest sample; 0 = invalid).
    cell_v = (
        ((torch.arange(hh, device=heat.device) + 0.5) * stride - 0.5).round().long().clamp(0, depth_m.shape[-2] - 1)
    )
    cell_u = (
        ((torch.arange(ww, device=heat.device) + 0.5) * stride - 0.5).round().long().clamp(0, depth_m.shape[-1] - 1)
    )
    score = heat[:, 0]
    cand = peaks[:, 0] & (score > cfg.region.candidate_threshold) & (surface > 0)
    # Always keep at least the best few valid cells so a low-confidence frame still yields grasps.
    flat_score = torch.where(surface > 0, score, torch.full_like(score, -1.0)).flatten(1)
    top = flat_score.topk(min(k, flat_score.shape[1]), dim=1).indices
    cand = cand.flatten(1).scatter(1, top, flat_score.gather(1, top) > 0)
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


def _native_proposals(
    cfg: E3GNetConfig,
    dense: dict[str, torch.Tensor],
    heat: torch.Tensor,
    surface: torch.Tensor,
    z: torch.Tensor,
    intrinsics: torch.Tensor,
    image_size: tuple[int, int],
    k: int,
    n: int,
) -> dict[str, torch.Tensor] | None:
    """:func:`propose_region_centers`' result from the compiled loop, given the elementwise maps; or None.

    torch computes the maps (sigmoid, tanh: its own transcendental functions), the kernel the rest (peaks,
    the best cells, farthest point sampling, θ bins, gathers) with the torch code's float32 expressions:
    the same regions, one call instead of ~40 small torch ops. CPU float32 outside tracing only.
    """
    maps = (heat, surface, z, intrinsics, *(dense[name] for name in ("width", "theta_logits", "theta_offset")))
    if not all(t.device.type == "cpu" and t.dtype == torch.float32 for t in maps):
        return None
    if torch.jit.is_tracing() or not native.available():
        return None
    out = native.propose_regions(
        heat[:, 0].contiguous().numpy(),
        surface.contiguous().numpy(),
        z.contiguous().numpy(),
        torch.sigmoid(dense["width"][:, 0]).contiguous().numpy(),
        dense["theta_logits"].contiguous().numpy(),
        torch.tanh(dense["theta_offset"]).contiguous().numpy(),
        intrinsics.contiguous().numpy(),
        cfg.head.head_stride,
        (int(image_size[0]), int(image_size[1])),
        cfg.region.candidate_threshold,
        k,
        n,
    )
    if out is None:
        return None
    return {name: torch.from_numpy(value) for name, value in out.items()}


def _cell_depth(depth_m: torch.Tensor, stride: int, hh: int, ww: int) -> torch.Tensor:
    """(B, hh, ww) nearest valid depth inside each heatmap cell (a min-pool over invalid-as-inf), 0 where none.

    On the CPU without autograd the compiled loop computes it (the same values: a minimum, 0.33 -> 0.03 ms at
    320×180), else torch.
    """
    plain = depth_m.device.type == "cpu" and depth_m.dtype == torch.float32 and not depth_m.requires_grad
    if plain and not torch.jit.is_tracing():
        cells = native.cell_min_depth(depth_m[:, 0].numpy(), stride, (hh, ww))
        if cells is not None:
            return torch.from_numpy(cells)
    d = torch.where(depth_m > 0, depth_m, torch.full_like(depth_m, math.inf))
    cell_depth = -F.max_pool2d(-d, kernel_size=stride, stride=stride, ceil_mode=True)[..., :hh, :ww]
    return torch.where(torch.isfinite(cell_depth), cell_depth, torch.zeros_like(cell_depth))[:, 0]


def farthest_point_sample(
    points: torch.Tensor, valid: torch.Tensor, k: int, scores: torch.Tensor | None = None, use_native: bool = True
) -> torch.Tensor:
    """Pick ``k`` mutually far points per batch element.

    Only the valid points take part: they are gathered (in their original order) into a (B, M, M)
    squared-distance matrix, computed once, so each of the k greedy picks is a row lookup, a minimum and
    an argmax over M ≤ N values: all k picks in one compiled call (:func:`model.native.farthest_points`),
    else numpy rounds batched over the frames. Same picks as the textbook loop over all N points
    (:func:`_farthest_point_sample_loop`).

    Args:
        points: (B, N, 3) candidate positions.
        valid: (B, N) bool; invalid candidates are never picked while valid ones remain.
        k: number of points to pick.
        scores: optional (B, N); the first pick is the best-scoring valid point (else the first valid one).
        use_native: run the k picks in the compiled loop of :mod:`model.native` where this install has it
            (the same picks); False forces the numpy loop.

    Returns:
        (B, k) long indices. Where fewer than k valid points exist, the last picks repeat earlier ones;
        callers compare with ``valid.sum(1)`` to know how many are distinct.
    """
    b, n, _ = points.shape
    if n == 0 or k == 0:
        return torch.zeros(b, k, dtype=torch.long, device=points.device)
    counts = valid.sum(1)
    m = max(int(counts.max()), 1)
    if m > _MAX_MATRIX_POINTS:  # a flat heatmap makes every cell a peak: keep the memory linear
        return _farthest_point_sample_loop(points, valid, k, scores)
    # Valid points first, each frame's in their original order (ties of argmax resolve the same way).
    member = torch.argsort((~valid).to(torch.uint8), dim=1, stable=True)[:, :m]
    chosen = points.gather(1, member[..., None].expand(-1, -1, points.shape[-1]))
    # Same expression as the loop's per-pick distance, so the same float32 values.
    dist_matrix = ((chosen[:, None, :, :] - chosen[:, :, None, :]) ** 2).sum(-1).cpu().numpy()
    inside = (torch.arange(m, device=points.device)[None] < counts[:, None]).cpu().numpy()
    big = np.finfo(dist_matrix.dtype).max
    if scores is not None:
        first_score = np.where(inside, scores.gather(1, member).cpu().numpy(), -big)
        current = first_score.argmax(axis=1)
    else:
        current = np.zeros(b, dtype=np.int64)
    picks = native.farthest_points(dist_matrix, inside, current, k) if use_native else None
    if picks is None:
        dist = np.where(inside, big, np.float32(-1.0)).astype(dist_matrix.dtype)
        rows = np.arange(b)
        picks = np.empty((b, k), dtype=np.int64)
        for i in range(k):  # greedy: each pick depends on the previous one
            picks[:, i] = current
            dist = np.where(inside, np.minimum(dist, dist_matrix[rows, current]), dist)
            current = dist.argmax(axis=1)
    return member.gather(1, torch.from_numpy(picks).to(member.device))


def _farthest_point_sample_loop(
    points: torch.Tensor, valid: torch.Tensor, k: int, scores: torch.Tensor | None = None
) -> torch.Tensor:
    """Reference of :func:`farthest_point_sample`: the loop over all N points it replaced (tests only)."""
    b, n, _ = points.shape
    idx = torch.zeros(b, k, dtype=torch.long, device=points.device)
    if n == 0:
        return idx
    big = torch.finfo(points.dtype).max
    dist = torch.where(
        valid,
        torch.full((b, n), big, device=points.device, dtype=points.dtype),
        torch.full((b, n), -1.0, device=points.device, dtype=points.dtype),
    )
    if scores is not None:
        first = torch.where(valid, scores, torch.full_like(scores, -big)).argmax(dim=1)
    else:
        first = valid.float().argmax(dim=1)
    current = first
    batch = torch.arange(b, device=points.device)
    for i in range(k):
        idx[:, i] = current
        d = ((points - points[batch, current].unsqueeze(1)) ** 2).sum(-1)
        dist = torch.where(valid, torch.minimum(dist, d), dist)
        current = dist.argmax(dim=1)
    return idx


def region_grid(
    centers_uv: torch.Tensor,
    theta: torch.Tensor,
    radius_px: torch.Tensor,
    grid_size: int,
    image_size: tuple[int, int],
) -> torch.Tensor:
    """Normalised ``grid_sample`` coordinates of rotated s×s grids.

    Args:
        centers_uv: (B, K, 2) centre pixels (u, v) in the network input image.
        theta: (B, K) in-plane angle (rad); the grid's first axis follows (cos θ, sin θ).
        radius_px: (B, K) half-extent of each region in input pixels.
        grid_size: s.
        image_size: (H, W) of the input image.

    Returns:
        (B, K·s, s, 2) grid in [−1, 1] (x, y) order, align_corners=False convention.
    """
    b, k, _ = centers_uv.shape
    h, w = image_size
    steps = (torch.arange(grid_size, device=centers_uv.device, dtype=centers_uv.dtype) + 0.5) / grid_size * 2 - 1
    a = steps.view(1, 1, 1, grid_size)  # along the closing axis
    c = steps.view(1, 1, grid_size, 1)  # along the perpendicular axis
    cos, sin = torch.cos(theta)[..., None, None], torch.sin(theta)[..., None, None]
    r = radius_px[..., None, None]
    u = centers_uv[..., 0, None, None] + r * (a * cos - c * sin)
    v = centers_uv[..., 1, None, None] + r * (a * sin + c * cos)
    gx = (u + 0.5) / w * 2 - 1
    gy = (v + 0.5) / h * 2 - 1
    return torch.stack([gx, gy], dim=-1).reshape(b, k * grid_size, grid_size, 2)


def sample_regions(
    feature_map: torch.Tensor, grid: torch.Tensor, grid_size: int, align_corners: bool = False, mode: str = "bilinear"
) -> torch.Tensor:
    """Bilinearly sample region features.

    Args:
        feature_map: (B, C, h, w).
        grid: (B, K·s, s, 2) from :func:`region_grid`.

    Returns:
        (B, K, C, s, s).
    """
    b, c = feature_map.shape[:2]
    out = F.grid_sample(feature_map, grid, mode=mode, padding_mode="zeros", align_corners=align_corners)
    k = grid.shape[1] // grid_size
    return out.view(b, c, k, grid_size, grid_size).permute(0, 2, 1, 3, 4)


def _native_propagation(
    features: torch.Tensor,
    depth_m: torch.Tensor,
    centers_uv: torch.Tensor,
    centers_z: torch.Tensor,
    theta: torch.Tensor,
    fx: torch.Tensor,
    radius_m: torch.Tensor,
    grid_size: int,
) -> torch.Tensor | None:
    """:func:`propagate_region_features` (align_corners off) in one compiled pass, or None.

    The grid, the depth's nearest samples and the geometry channels are the torch code's float32 expressions
    (cos and sin from torch); the features are ``grid_sample``'s to float rounding (torch's kernel may fuse
    multiply-adds, which can also move a nearest depth sample that lies within a rounding error of a pixel
    edge). Only for CPU float32 tensors that need no gradient, outside tracing.
    """
    tensors = (features, depth_m, centers_uv, centers_z, theta, fx, radius_m)
    if not all(t.device.type == "cpu" and t.dtype == torch.float32 and not t.requires_grad for t in tensors):
        return None
    if features.dim() != 4 or torch.jit.is_tracing() or not native.available():
        return None
    b, d = features.shape[:2]
    if not (features.is_contiguous() or features.is_contiguous(memory_format=torch.channels_last)):
        features = features.contiguous()  # the kernel reads NCHW (onnxruntime's) and channels-last (torch's)
    out = native.propagate_regions(
        features.numpy(),
        depth_m[:, 0].contiguous().numpy(),
        centers_uv.contiguous().numpy(),
        centers_z.contiguous().numpy(),
        torch.cos(theta).contiguous().numpy(),
        torch.sin(theta).contiguous().numpy(),
        radius_m.contiguous().numpy(),
        fx.contiguous().numpy(),
        grid_size,
    )
    if out is None:
        return None
    return torch.from_numpy(out).view(-1, d + 2, grid_size, grid_size)


def propagate_region_features(
    features: torch.Tensor,
    depth_m: torch.Tensor,
    centers_uv: torch.Tensor,
    centers_z: torch.Tensor,
    theta: torch.Tensor,
    fx: torch.Tensor,
    config: RegionConfig,
    scale: torch.Tensor | float = 1.0,
) -> torch.Tensor:
    """Region Feature Propagation: depth-scaled, θ-rotated s×s samples of P2 plus two geometry channels.

    Args:
        features: (B, D, H/4, W/4) P2 features.
        depth_m: (B, 1, H, W) metric depth of the input.
        centers_uv: (B, K, 2) region centres in input pixels.
        centers_z: (B, K) centre depths (m), > 0.
        theta: (B, K) in-plane angle of each region (rad).
        fx: (B,) focal length at input resolution (px).
        config: the region config (radius, grid size, ``grid_sample`` convention).
        scale: region scale factor (training jitter), scalar or (B, K).

    Returns:
        (B·K, D + 2, s, s) region tensors, frame-major: the features, then the depth relative to the centre
        in units of the region radius (clamped to ±3, 0 where invalid), then the validity mask.
    """
    h, w = depth_m.shape[-2:]
    radius_m = config.region_radius * (scale if isinstance(scale, torch.Tensor) else torch.full_like(centers_z, scale))
    if not config.align_corners:
        regions = _native_propagation(features, depth_m, centers_uv, centers_z, theta, fx, radius_m, config.grid_size)
        if regions is not None:
            return regions
    radius_px = radius_m * fx.view(-1, 1) / centers_z.clamp(min=0.05)
    grid = region_grid(centers_uv, theta, radius_px, config.grid_size, (h, w))
    patch = sample_regions(depth_m, grid, config.grid_size, config.align_corners, mode="nearest")
    valid = (patch > 0).to(features.dtype)
    # Region-local geometry: depth relative to the centre, in units of the region radius.
    rel = ((patch - centers_z[..., None, None, None]) / radius_m[..., None, None, None]).clamp(-3, 3) * valid
    feats = sample_regions(features, grid, config.grid_size, config.align_corners)
    return torch.cat([feats, rel, valid], dim=2).flatten(0, 1)
