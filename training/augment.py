"""Photometric and depth-sensor augmentation of network-size frames (numpy, in the DataLoader workers).

Synthetic renders are clean; real RealSense frames are not. Depth gets depth-proportional noise,
missing blobs, random dropout and flying-pixel loss at depth edges (where stereo sensors fail most);
colour gets brightness / contrast / saturation / per-channel gain jitter and pixel noise. Geometric
augmentation is left out on purpose: the ray-grid input channels tie pixels to intrinsics. (Region
scale jitter, the paper's augmentation, lives in ``training/targets.py``.)
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class AugmentConfig:
    """Augmentation strengths; ``enabled=False`` turns everything off (evaluation, tests)."""

    enabled: bool = True
    brightness: float = 0.25
    contrast: float = 0.25
    saturation: float = 0.3
    channel_gain: float = 0.05
    rgb_noise: float = 3.0
    depth_noise_rel: float = 0.002  # σ of the multiplicative depth noise at 1 m, grows with z
    hole_prob: float = 0.7
    max_holes: int = 6
    max_hole_radius_px: float = 0.03  # of the image width
    dropout: float = 0.02
    edge_drop_prob: float = 0.5
    edge_jump_m: float = 0.02
    # Colour dropout: depth carries the sim-to-real transfer (sim-to-real.md); colour is a cue the
    # network may use but must not need. Grey keeps the luminance, flat removes colour altogether.
    grey_prob: float = 0.25
    flat_prob: float = 0.1
    channel_shuffle_prob: float = 0.2


def jitter_colour(rgb: np.ndarray, cfg: AugmentConfig, rng: np.random.Generator) -> np.ndarray:
    """(H, W, 3) uint8 → jittered uint8 copy."""
    x = rgb.astype(np.float32)
    grey = x.mean(axis=2, keepdims=True)
    x = grey + (x - grey) * rng.uniform(1 - cfg.saturation, 1 + cfg.saturation)
    x = (x - x.mean()) * rng.uniform(1 - cfg.contrast, 1 + cfg.contrast) + x.mean()
    x = x * rng.uniform(1 - cfg.brightness, 1 + cfg.brightness)
    x = x * rng.uniform(1 - cfg.channel_gain, 1 + cfg.channel_gain, size=3).astype(np.float32)
    x = x + rng.normal(0.0, cfg.rgb_noise, size=x.shape).astype(np.float32)
    return drop_colour(np.clip(x, 0, 255).astype(np.uint8), cfg, rng)


def drop_colour(rgb: np.ndarray, cfg: AugmentConfig, rng: np.random.Generator) -> np.ndarray:
    """With the configured probabilities: flat grey, greyscale, or shuffled channels; else unchanged."""
    draw = rng.random()
    if draw < cfg.flat_prob:
        return np.full_like(rgb, int(rng.integers(60, 200)))
    if draw < cfg.flat_prob + cfg.grey_prob:
        grey = rgb.astype(np.float32) @ np.array([0.299, 0.587, 0.114], np.float32)
        return np.repeat(np.clip(grey, 0, 255).astype(np.uint8)[..., None], 3, axis=2)
    if draw < cfg.flat_prob + cfg.grey_prob + cfg.channel_shuffle_prob:
        return np.ascontiguousarray(rgb[..., rng.permutation(3)])
    return rgb


def corrupt_depth(depth_m: np.ndarray, cfg: AugmentConfig, rng: np.random.Generator) -> np.ndarray:
    """(H, W) metres (0 = invalid) → noisy copy with holes; never invents depth where there was none."""
    h, w = depth_m.shape
    valid = depth_m > 0
    z = depth_m * (1.0 + rng.normal(0.0, 1.0, size=depth_m.shape).astype(np.float32) * cfg.depth_noise_rel * depth_m)
    drop = rng.random(depth_m.shape) < rng.uniform(0.0, cfg.dropout)
    if rng.random() < cfg.edge_drop_prob:
        jump = np.zeros_like(valid)
        jump[:, 1:] |= np.abs(np.diff(depth_m, axis=1)) > cfg.edge_jump_m
        jump[1:, :] |= np.abs(np.diff(depth_m, axis=0)) > cfg.edge_jump_m
        drop |= jump & (rng.random(depth_m.shape) < 0.5)
    if rng.random() < cfg.hole_prob:
        vv, uu = np.mgrid[0:h, 0:w]
        for _ in range(rng.integers(1, cfg.max_holes + 1)):
            cu, cv = rng.uniform(0, w), rng.uniform(0, h)
            ru, rv = rng.uniform(1.0, cfg.max_hole_radius_px * w, size=2)
            drop |= ((uu - cu) / ru) ** 2 + ((vv - cv) / rv) ** 2 < 1.0
    return np.where(valid & ~drop, z, 0.0).astype(np.float32)


def augment_frame(
    rgb: np.ndarray, depth_m: np.ndarray, cfg: AugmentConfig, rng: np.random.Generator
) -> tuple[np.ndarray, np.ndarray]:
    """Augment one network-size frame; returns (rgb uint8, depth float32 m). Identity when disabled."""
    if not cfg.enabled:
        return rgb, depth_m
    return jitter_colour(rgb, cfg, rng), corrupt_depth(depth_m, cfg, rng)
