"""Training targets for E3GNet: 6-DoF grasp labels → dense-head and regional-head targets.

Follows HGGD's 6D→2D conversion (THU-VCLab/HGGD, MIT; see ../shared/research/model-anchors.md §2.1):
each ground-truth grasp is projected to the image and factored as R = R0(θ)·Rz(γ)·Ry(β)
(``model.geometry.rotation_to_angles``). The dense heads learn where grasp points project (a
Gaussian heatmap at ``head_stride`` cells), the in-plane angle θ (bins + offset), width and the
grasp point's depth behind the observed surface; the regional head learns, for each sampled region,
a (γ, β) anchor heatmap (soft labels, multi-label) and per-anchor refinements.

Everything is numpy and runs in the DataLoader workers; all outputs are float32 / bool arrays.
The decoding each target mirrors is ``model.e3gnet.E3GNet.propose_centers`` and ``model.heads``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from e3grasp_client.grasps import Grasps

from model.config import E3GNetConfig
from model.e3gnet import DEPTH_OFFSET_SCALE
from model.geometry import anchor_angles, rotation_to_angles
from model.types import CameraIntrinsics


@dataclass(frozen=True)
class TargetConfig:
    """Knobs of the target builder (defaults follow HGGD where it has one).

    Attributes:
        heat_sigma_cells: σ of the location Gaussian, in head cells.
        positive_fraction: share of the K training regions placed on cells with ground-truth grasps.
        match_radius_m: a GT grasp labels a region when its grasp point is this close to the region centre.
        match_theta_bins: ... and its in-plane angle is within this many θ bins (flip-aware).
        anchor_sigma_deg: σ of the (γ, β) Gaussian soft label around each matched grasp.
        refine_min_label: refinement targets are trained on anchors whose soft label is at least this.
        z_noise_m, theta_noise_bins: noise on the training region centre depth and angle (inference
            uses predicted values, so the regional head must tolerate their errors).
        scale_jitter: region scale drawn uniformly from [1 − j, 1 + j] (E3GNet: ×[0.8, 1.2]).
        max_in_front_m: grasp points more than this in front of the observed surface are dropped; GraspNet's
            t sits ``depth`` before the jaw line, so on flat objects it floats up to a few cm above the
            surface. Points behind the surface by more than the dense depth-offset range (5 cm,
            occluded) are dropped too.
        theta_random_fraction: share of positive regions given a uniformly random θ instead of the GT
            one, so the regional score also learns to say "no grasp at this θ" (lets inference search θ
            when the dense θ head is unsure). Off by default until a run shows it helps.
    """

    heat_sigma_cells: float = 1.0
    positive_fraction: float = 0.75
    match_radius_m: float = 0.02
    match_theta_bins: float = 1.0
    anchor_sigma_deg: float = 10.0
    refine_min_label: float = 0.5
    z_noise_m: float = 0.005
    theta_noise_bins: float = 0.15
    scale_jitter: float = 0.2
    max_in_front_m: float = 0.05
    theta_random_fraction: float = 0.0


@dataclass
class GraspLabels:
    """Ground-truth grasps of one view projected for the network (only usable ones kept).

    Attributes:
        uv: (N, 2) projected grasp points (network pixels). cell: (N,) flat head-cell index.
        theta, gamma, beta: (N,) angles (rad), θ in [0, π). width: (N,) m. t: (N, 3) m. score: (N,).
    """

    uv: np.ndarray
    cell: np.ndarray
    theta: np.ndarray
    gamma: np.ndarray
    beta: np.ndarray
    width: np.ndarray
    t: np.ndarray
    score: np.ndarray

    def __len__(self) -> int:
        return int(self.cell.shape[0])


def head_shape(height: int, width: int, stride: int) -> tuple[int, int]:
    """Size (h, w) of the dense head output for an input of (height, width)."""
    return math.ceil(height / stride), math.ceil(width / stride)


def cell_centers(h: int, w: int, stride: int) -> tuple[np.ndarray, np.ndarray]:
    """Centre pixels (u of each column, v of each row) of the head cells, as in ``propose_centers``."""
    return (np.arange(w) + 0.5) * stride - 0.5, (np.arange(h) + 0.5) * stride - 0.5


def cell_surface_depth(depth_m: np.ndarray, stride: int) -> np.ndarray:
    """(h, w) minimum valid depth inside each stride×stride cell (0 where the cell has none)."""
    hh, ww = head_shape(*depth_m.shape, stride)
    padded = np.full((hh * stride, ww * stride), np.inf, dtype=np.float32)
    padded[: depth_m.shape[0], : depth_m.shape[1]] = np.where(depth_m > 0, depth_m, np.inf)
    surface = padded.reshape(hh, stride, ww, stride).min(axis=(1, 3))
    return np.where(np.isfinite(surface), surface, 0.0).astype(np.float32)


def project_grasps(
    grasps: Grasps, intrinsics: CameraIntrinsics, image_size: tuple[int, int], config: E3GNetConfig
) -> GraspLabels:
    """Project camera-frame grasps and factor their rotations; drop those the network cannot represent.

    Kept: grasp point in front of the camera and inside the image, approach towards the scene
    (|β| < 90°, i.e. approach z > 0), width within the gripper's stroke.
    """
    height, width = image_size
    stride = config.head.head_stride
    # The network locates the jaw line (where the fingers close: t + depth·approach, GraspNet's convention),
    # which does not depend on the label's depth; decoding steps back by the output depth (model/decode.py).
    t = np.asarray(grasps.translations, dtype=np.float64).reshape(-1, 3)
    if len(t):
        t = t + np.asarray(grasps.depths, dtype=np.float64)[:, None] * np.asarray(grasps.rotations)[:, :, 0]
    z = t[:, 2]
    safe_z = np.where(z > 1e-6, z, 1.0)
    u = t[:, 0] / safe_z * intrinsics.fx + intrinsics.cx
    v = t[:, 1] / safe_z * intrinsics.fy + intrinsics.cy
    theta, gamma, beta = rotation_to_angles(grasps.rotations) if len(grasps) else (np.zeros(0),) * 3
    keep = (
        (z > 1e-3)
        & (u >= -0.5)
        & (u < width - 0.5)
        & (v >= -0.5)
        & (v < height - 0.5)
        & (np.abs(beta) < np.pi / 2)
        & (grasps.widths > 0)
        & (grasps.widths <= config.gripper.max_width)
    )
    _, ww = head_shape(height, width, stride)
    col = np.floor((u[keep] + 0.5) / stride).astype(np.int64)
    row = np.floor((v[keep] + 0.5) / stride).astype(np.int64)
    return GraspLabels(
        uv=np.stack([u[keep], v[keep]], axis=1),
        cell=row * ww + col,
        theta=theta[keep],
        gamma=gamma[keep],
        beta=beta[keep],
        width=np.asarray(grasps.widths, dtype=np.float64)[keep],
        t=t[keep],
        score=np.asarray(grasps.scores, dtype=np.float64)[keep],
    )


def visible_only(labels: GraspLabels, surface: np.ndarray, tcfg: TargetConfig) -> GraspLabels:
    """Keep grasps whose point lies just behind the observed surface of its cell (HGGD drops grasps
    > 1 cm from the observed cloud); occluded ones deeper than the depth-offset range cannot be decoded."""
    behind = labels.t[:, 2] - surface.reshape(-1)[labels.cell]
    keep = (surface.reshape(-1)[labels.cell] > 0) & (behind > -tcfg.max_in_front_m) & (behind < DEPTH_OFFSET_SCALE)
    return GraspLabels(**{name: getattr(labels, name)[keep] for name in GraspLabels.__dataclass_fields__})


def _best_per_key(keys: np.ndarray, score: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Unique keys and, for each, the index of its highest-scoring entry."""
    order = np.lexsort((-score, keys))
    uniq, first = np.unique(keys[order], return_index=True)
    return uniq, order[first]


def dense_targets(
    labels: GraspLabels, depth_m: np.ndarray, config: E3GNetConfig, tcfg: TargetConfig
) -> dict[str, np.ndarray]:
    """Targets of the dense heads on the (h, w) head grid.

    Returns:
        ``heat`` (h, w) Gaussian in [0, 1] (exactly 1 on cells that contain a GT grasp point);
        ``theta_dist`` (T, h, w) score-weighted histogram of GT θ bins per positive cell (sums to 1);
        ``theta_offset`` (T, h, w) θ/binw − bin − 0.5 of the best grasp per (cell, bin), ``theta_mask``;
        ``width`` (h, w) best grasp width (m); ``depth_offset`` (h, w) t_z − cell surface depth (m),
        ``reg_mask`` (h, w) where width/depth targets are defined; ``surface`` (h, w) cell surface depth.
    """
    stride, bins = config.head.head_stride, config.head.num_theta_bins
    hh, ww = head_shape(*depth_m.shape, stride)
    surface = cell_surface_depth(depth_m, stride)
    heat = np.zeros(hh * ww, dtype=np.float32)
    theta_dist = np.zeros((bins, hh * ww), dtype=np.float32)
    theta_offset = np.zeros((bins, hh * ww), dtype=np.float32)
    theta_mask = np.zeros((bins, hh * ww), dtype=bool)
    width = np.zeros(hh * ww, dtype=np.float32)
    depth_offset = np.zeros(hh * ww, dtype=np.float32)
    reg_mask = np.zeros(hh * ww, dtype=bool)
    out = {"surface": surface}
    if len(labels):
        # Gaussian around every distinct projected point, evaluated on a window of ±3σ cells.
        # Continuous cell coordinates: cell j spans pixels [j·s − 0.5, (j+1)·s − 0.5), centre at j.
        points = np.unique(np.round((labels.uv + 0.5) / stride - 0.5, 2), axis=0)
        sigma = tcfg.heat_sigma_cells
        radius = int(math.ceil(3 * sigma))
        # Every point stamps a (2r+1)² window; windows overlap, so take the maximum (CenterNet).
        steps = np.arange(-radius, radius + 1)
        di, dj = (a.reshape(-1) for a in np.meshgrid(steps, steps, indexing="ij"))
        ci = np.floor(points[:, 1:2] + 0.5).astype(np.int64) + di[None]
        cj = np.floor(points[:, 0:1] + 0.5).astype(np.int64) + dj[None]
        g = np.exp(-((cj - points[:, 0:1]) ** 2 + (ci - points[:, 1:2]) ** 2) / (2 * sigma**2))
        inside = (ci >= 0) & (ci < hh) & (cj >= 0) & (cj < ww)
        np.maximum.at(heat, ci[inside] * ww + cj[inside], g[inside].astype(np.float32))
        heat[labels.cell] = 1.0

        binw = np.pi / bins
        tbin = np.clip(np.floor(labels.theta / binw).astype(np.int64), 0, bins - 1)
        np.add.at(theta_dist, (tbin, labels.cell), labels.score.clip(min=1e-3))
        cells = np.unique(labels.cell)
        theta_dist[:, cells] /= theta_dist[:, cells].sum(axis=0, keepdims=True)
        keys, best = _best_per_key(labels.cell * bins + tbin, labels.score)
        theta_offset[keys % bins, keys // bins] = labels.theta[best] / binw - tbin[best] - 0.5
        theta_mask[keys % bins, keys // bins] = True
        cell_ids, best = _best_per_key(labels.cell, labels.score)
        width[cell_ids] = labels.width[best]
        surf = surface.reshape(-1)[cell_ids]
        depth_offset[cell_ids] = np.clip(labels.t[best, 2] - surf, -DEPTH_OFFSET_SCALE, DEPTH_OFFSET_SCALE)
        reg_mask[cell_ids] = surf > 0
    out.update(
        heat=heat.reshape(hh, ww),
        theta_dist=theta_dist.reshape(bins, hh, ww),
        theta_offset=theta_offset.reshape(bins, hh, ww),
        theta_mask=theta_mask.reshape(bins, hh, ww),
        width=width.reshape(hh, ww),
        depth_offset=depth_offset.reshape(hh, ww),
        reg_mask=reg_mask.reshape(hh, ww),
    )
    return out


def sample_regions(
    dense: dict[str, np.ndarray],
    config: E3GNetConfig,
    tcfg: TargetConfig,
    rng: np.random.Generator,
) -> dict[str, np.ndarray]:
    """Pick the K training regions: mostly on cells holding GT grasps, the rest on random valid cells.

    Positive regions take the cell-centre pixel (as inference does), the best grasp's depth and θ with
    noise; negatives take the surface depth and a random θ. Returns ``uv`` (K, 2) px, ``z`` (K,) m,
    ``theta`` (K,) rad, ``scale`` (K,) and ``valid`` (K,) bool (False only if the view has no valid depth).
    """
    k = config.region.num_regions
    stride, bins = config.head.head_stride, config.head.num_theta_bins
    surface = dense["surface"]
    hh, ww = surface.shape
    cu, cv = cell_centers(hh, ww, stride)
    flat_surface = surface.reshape(-1)
    pos_cells = np.flatnonzero(dense["reg_mask"].reshape(-1))
    # Few positive cells are reused (each copy draws its own noise) so the regional head always sees
    # about ``positive_fraction`` labelled regions.
    n_pos = int(round(k * tcfg.positive_fraction)) if len(pos_cells) else 0
    chosen_pos = rng.choice(pos_cells, size=n_pos, replace=len(pos_cells) < n_pos)
    valid_cells = np.flatnonzero(flat_surface > 0)
    n_neg = k - n_pos
    if len(valid_cells):
        chosen_neg = rng.choice(valid_cells, size=n_neg, replace=len(valid_cells) < n_neg)
    else:
        chosen_neg = np.zeros(n_neg, np.int64)
    cells = np.concatenate([chosen_pos, chosen_neg]).astype(np.int64)
    uv = np.stack([cu[cells % ww], cv[cells // ww]], axis=1)
    z = flat_surface[cells].astype(np.float64)
    z[:n_pos] += dense["depth_offset"].reshape(-1)[chosen_pos]
    z += rng.normal(0.0, tcfg.z_noise_m, size=k)
    binw = np.pi / bins
    theta = rng.uniform(0.0, np.pi, size=k)
    if n_pos:
        dist = dense["theta_dist"].reshape(bins, -1)[:, chosen_pos]
        tbin = dist.argmax(axis=0)
        frac = dense["theta_offset"].reshape(bins, -1)[tbin, chosen_pos] + 0.5
        theta[:n_pos] = (tbin + frac) * binw
    theta[:n_pos] += rng.normal(0.0, tcfg.theta_noise_bins * binw, size=n_pos)
    if n_pos and tcfg.theta_random_fraction > 0:
        scramble = rng.random(n_pos) < tcfg.theta_random_fraction
        theta[:n_pos][scramble] = rng.uniform(0.0, np.pi, size=int(scramble.sum()))
    scale = rng.uniform(1.0 - tcfg.scale_jitter, 1.0 + tcfg.scale_jitter, size=k)
    return {
        "uv": uv.astype(np.float32),
        "z": np.maximum(z, 0.05).astype(np.float32),
        "theta": np.mod(theta, np.pi).astype(np.float32),
        "scale": scale.astype(np.float32),
        "valid": np.full(k, len(valid_cells) > 0),
    }


def region_targets(
    labels: GraspLabels,
    regions: dict[str, np.ndarray],
    intrinsics: CameraIntrinsics,
    config: E3GNetConfig,
    tcfg: TargetConfig,
) -> dict[str, np.ndarray]:
    """Regional targets: (γ, β) soft labels and per-anchor refinements for each region.

    A GT grasp labels a region when its grasp point is within ``match_radius_m`` of the region's
    back-projected centre and its θ within ``match_theta_bins`` of the region's θ, modulo π. When the
    nearest representative is θ_g ± π, the grasp is the finger-flipped one: (γ, β) → (−γ, −β).

    Returns:
        ``rotation`` (K, A) soft labels in [0, 1] (flat anchor index iγ·Nβ + iβ);
        ``refine`` (K, A, 5): width (m), dθ (rad, added to the region θ), centre offset (dx, dy, dz) (m);
        ``refine_mask`` (K, A) bool.
    """
    rc = config.region
    k, a = len(regions["z"]), rc.num_anchors
    rotation = np.zeros((k, a), dtype=np.float32)
    refine = np.zeros((k, a, 5), dtype=np.float32)
    refine_mask = np.zeros((k, a), dtype=bool)
    out = {"rotation": rotation, "refine": refine, "refine_mask": refine_mask}
    if not len(labels):
        return out
    uv, z = regions["uv"].astype(np.float64), regions["z"].astype(np.float64)
    centers = np.stack(
        [(uv[:, 0] - intrinsics.cx) / intrinsics.fx * z, (uv[:, 1] - intrinsics.cy) / intrinsics.fy * z, z], axis=1
    )
    binw = np.pi / config.head.num_theta_bins
    dist = np.linalg.norm(labels.t[None] - centers[:, None], axis=-1)  # (K, N)
    # dθ in [−π/2, π/2): wrapping by ±π means the flipped twin of the grasp is the one near the region.
    raw = labels.theta[None] - regions["theta"].astype(np.float64)[:, None]
    dtheta = np.mod(raw + np.pi / 2, np.pi) - np.pi / 2
    flipped = np.abs(raw - dtheta) > np.pi / 2
    match = (dist < tcfg.match_radius_m) & (np.abs(dtheta) < tcfg.match_theta_bins * binw)
    ri, gi = np.nonzero(match)
    if not len(ri):
        return out
    sign = np.where(flipped[ri, gi], -1.0, 1.0)
    gamma, beta = sign * labels.gamma[gi], sign * labels.beta[gi]
    ga, ba = anchor_angles(rc.num_gamma), anchor_angles(rc.num_beta)
    anchor_g = np.repeat(ga, rc.num_beta)
    anchor_b = np.tile(ba, rc.num_gamma)
    sigma = np.deg2rad(tcfg.anchor_sigma_deg)
    # (P, A) Gaussian similarity of each matched pair to every anchor.
    sim = np.exp(-((gamma[:, None] - anchor_g[None]) ** 2 + (beta[:, None] - anchor_b[None]) ** 2) / (2 * sigma**2))
    np.maximum.at(rotation, ri, sim.astype(np.float32))
    # Per (region, anchor), the pair with the highest similarity supplies the refinement target.
    key = ri[:, None] * a + np.arange(a)[None]
    keys, best = _best_per_key(key.reshape(-1), sim.reshape(-1))
    pair = best // a
    ok = sim.reshape(-1)[best] >= tcfg.refine_min_label
    keys, pair = keys[ok], pair[ok]
    r_idx, a_idx = keys // a, keys % a
    half_bin = binw / 2
    offset = labels.t[gi[pair]] - centers[ri[pair]]
    refine[r_idx, a_idx, 0] = labels.width[gi[pair]]
    refine[r_idx, a_idx, 1] = np.clip(dtheta[ri[pair], gi[pair]], -half_bin, half_bin)
    refine[r_idx, a_idx, 2:5] = np.clip(offset, -rc.max_offset, rc.max_offset)
    refine_mask[r_idx, a_idx] = True
    return out


def build_targets(
    grasps: Grasps,
    depth_m: np.ndarray,
    intrinsics: CameraIntrinsics,
    config: E3GNetConfig,
    rng: np.random.Generator,
    tcfg: TargetConfig | None = None,
) -> dict[str, np.ndarray]:
    """All targets of one view at network resolution.

    Args:
        grasps: ground-truth grasps in the camera frame.
        depth_m: (H, W) metric depth at network resolution (0 = invalid), as the network sees it.
        intrinsics: intrinsics at network resolution.
        config: model configuration (head stride, bins, anchors, region count).
        rng: source of the region sampling noise.
        tcfg: target knobs.

    Returns:
        Dense targets (see :func:`dense_targets`), region inputs prefixed ``region_`` (see
        :func:`sample_regions`) and regional targets prefixed ``rot_`` (see :func:`region_targets`).
    """
    tcfg = tcfg or TargetConfig()
    labels = project_grasps(grasps, intrinsics, depth_m.shape, config)
    labels = visible_only(labels, cell_surface_depth(depth_m, config.head.head_stride), tcfg)
    dense = dense_targets(labels, depth_m, config, tcfg)
    regions = sample_regions(dense, config, tcfg, rng)
    regional = region_targets(labels, regions, intrinsics, config, tcfg)
    out = {f"dense_{k}": v for k, v in dense.items() if k != "surface"}
    out.update({f"region_{k}": v for k, v in regions.items()})
    out.update({f"rot_{k}": v for k, v in regional.items()})
    return out
