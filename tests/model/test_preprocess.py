"""Pre-processing: the depth channel's per-frame median equals torch.median of the valid depths."""

from __future__ import annotations

import pytest
import torch

from model.preprocess import valid_depth_median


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
