"""Region Feature Propagation: farthest point sampling of centres and depth-scaled region sampling.

E3GNet replaces HGGD's point-cloud grouping by sampling an s×s grid of FPN features around each
region centre with ``grid_sample``; the grid spans a fixed metric extent, so its size in pixels is
``radius · f / z``. The grid is rotated by the region's in-plane angle θ so the regional head sees
every region in its own grasp-aligned frame (u axis = closing direction).
"""

from __future__ import annotations

import numpy as np
import torch
import torch.nn.functional as F

# Above this many valid points per frame the (M, M) distance matrix would cost more memory than it saves.
_MAX_MATRIX_POINTS = 1024


def farthest_point_sample(
    points: torch.Tensor, valid: torch.Tensor, k: int, scores: torch.Tensor | None = None
) -> torch.Tensor:
    """Pick ``k`` mutually far points per batch element.

    Only the valid points take part: they are gathered (in their original order) into a (B, M, M)
    squared-distance matrix, computed once, so each of the k greedy picks is a row lookup, a minimum and
    an argmax over M ≤ N values, in numpy, batched over the frames. Same picks as the textbook loop over
    all N points (:func:`_farthest_point_sample_loop`).

    Args:
        points: (B, N, 3) candidate positions.
        valid: (B, N) bool; invalid candidates are never picked while valid ones remain.
        k: number of points to pick.
        scores: optional (B, N); the first pick is the best-scoring valid point (else the first valid one).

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
