"""Pre-processing: the depth channel's per-frame median equals torch.median of the valid depths; an integer
downscale keeps OpenCV's nearest depth pixels."""

from __future__ import annotations

import cv2
import numpy as np
import pytest
import torch

from model.config import E3GNetConfig
from model.preprocess import prepare_frame, valid_depth_median
from model.types import FrameRequest


@pytest.mark.parametrize("seed", range(6))
def test_valid_depth_median_equals_torch_median(seed: int) -> None:
    gen = torch.Generator().manual_seed(seed)
    depth = torch.rand(3, 1, 37 + seed, 53, generator=gen) * 1.5
    depth[torch.rand(depth.shape, generator=gen) < 0.4] = 0.0  # holes; odd and even valid counts
    depth[1] = 0.0  # a frame without valid depth
    depth = torch.round(depth * 1000) / 1000  # millimetre steps: ties, as a uint16 depth gives
    expected = torch.stack([f[f > 0].median() if bool((f > 0).any()) else f.new_tensor(0.0) for f in depth.flatten(1)])
    got = valid_depth_median(depth)
    assert got.dtype == depth.dtype
    assert torch.equal(got, expected)
    with torch.inference_mode():
        assert torch.equal(valid_depth_median(depth.clone()), expected)


@pytest.mark.parametrize("factor", [2, 3, 4, 8])
@pytest.mark.parametrize("dtype", [np.uint16, np.uint32, np.float32])
def test_integer_downscale_keeps_opencv_nearest_depth(factor: int, dtype: type) -> None:
    # prepare_frame takes every factor-th pixel for an integer downscale; OpenCV's INTER_NEAREST picks the same.
    rng = np.random.default_rng(factor)
    config = E3GNetConfig().with_input_size(80, 48).input
    h, w = 48 * factor, 80 * factor
    depth = rng.integers(0, 2500, (h, w)).astype(dtype)
    rgb = rng.integers(0, 256, (h, w, 3), dtype=np.uint8)
    k = {"fx": 0.9 * w, "fy": 0.9 * w, "cx": w / 2, "cy": h / 2}
    prepared = prepare_frame(FrameRequest(rgb, depth, k, 0.001), config)
    raw = depth if dtype != np.uint32 else depth.astype(np.float64)
    nearest = cv2.resize(raw, (80, 48), interpolation=cv2.INTER_NEAREST).astype(np.float32) * np.float32(0.001)
    nearest[(nearest < config.min_depth) | (nearest > config.max_depth)] = 0.0
    np.testing.assert_array_equal(prepared.depth_m, nearest)


@pytest.mark.parametrize("network", [(320, 180), (640, 360)])
def test_collision_cloud_is_the_callers_depth_every_stride_pixels(network: tuple[int, int]) -> None:
    # At 320x180 the network depth and the cloud are the same pixels and share one array; otherwise their own.
    rng = np.random.default_rng(1)
    depth = rng.uniform(0, 3, (720, 1280)).astype(np.float32)
    depth[rng.random(depth.shape) < 0.05] = np.nan
    rgb = rng.integers(0, 256, (720, 1280, 3), dtype=np.uint8)
    config = E3GNetConfig().with_input_size(*network).input
    prepared = prepare_frame(FrameRequest(rgb, depth, {"fx": 900, "fy": 900, "cx": 640, "cy": 360}, 1.0), config)
    expected = depth[::4, ::4].copy()
    expected[~np.isfinite(expected) | (expected < config.min_depth) | (expected > config.max_depth)] = 0.0
    np.testing.assert_array_equal(prepared.cloud_depth_m, expected)
    assert prepared.cloud_intrinsics.fx == 225.0 and prepared.cloud_intrinsics.cx == 160.0
