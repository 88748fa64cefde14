"""The compiled loops of model.native: OpenCV's INTER_AREA bytes, and wrappers that check what the C trusts."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from model import native
from model.config import E3GNetConfig
from model.preprocess import prepare_frame
from model.types import FrameRequest


@pytest.mark.parametrize("factor", [2, 3, 4, 5, 6, 8, 16, 32])
def test_equals_opencv_inter_area_for_integer_scales(factor: int) -> None:
    """4x (its own contiguous uint16 passes) and the other factors (pixel by pixel), any channel count."""
    rng = np.random.default_rng(factor)
    for trial in range(7):
        h, w = factor * int(rng.integers(8, 60)), factor * int(rng.integers(8, 80))
        channels = (3, 3, 3, 3, 1, 4, 3)[trial]
        image = rng.integers(0, 256, (h, w, channels), dtype=np.uint8)
        if trial % 2:
            image = image // 64 * 64  # block sums that land exactly between two integers: the rounding rule
        if trial == 6:
            image[: h // 2] = 255  # the largest block sums
        expected = cv2.resize(image, (w // factor, h // factor), interpolation=cv2.INTER_AREA)
        expected = expected.reshape(h // factor, w // factor, channels)  # OpenCV drops a single channel's axis
        got = native.area_downsample(image, factor)
        assert got is not None
        np.testing.assert_array_equal(got, expected)


def test_other_inputs_are_left_to_opencv() -> None:
    image = np.zeros((10, 12, 3), np.uint8)
    assert native.area_downsample(image, 4) is None  # 10 is no multiple of 4
    assert native.area_downsample(image.astype(np.float32), 2) is None
    assert native.area_downsample(image, 1) is None


def test_prepare_frame_gives_the_same_network_input_either_way(monkeypatch: pytest.MonkeyPatch) -> None:
    from benchmarks.frames import tabletop_frame

    rgb, depth, k = tabletop_frame(1280, 720)
    config = E3GNetConfig().with_input_size(320, 180).input
    compiled = prepare_frame(FrameRequest(rgb, depth, k, 0.001), config)
    monkeypatch.setattr(native, "_library", lambda: None)
    reference = prepare_frame(FrameRequest(rgb, depth, k, 0.001), config)
    np.testing.assert_array_equal(compiled.rgb, reference.rgb)
    np.testing.assert_array_equal(compiled.depth_m, reference.depth_m)


def test_the_kernel_wrappers_refuse_arrays_of_the_wrong_length() -> None:
    """The C loops trust their arrays' lengths, so the wrappers check them (a ValueError, never a bad read)."""
    cloud = np.random.default_rng(0).uniform(0.4, 0.6, (3, 100))
    low, high = cloud.min(axis=1), cloud.max(axis=1)
    good = (np.tile(np.eye(3), (2, 1, 1)), np.full((2, 3), 0.5), np.full(2, 0.05), np.full(2, 0.02))
    geometry = (0.02, 0.01, 0.02, 0.01, 0.05)
    assert native.grasp_collision_counts(cloud, low, high - low, 0.005, *good, geometry) is not None
    with pytest.raises(ValueError, match="translations"):
        native.grasp_collision_counts(cloud, low, high - low, 0.005, good[0], good[1][:1], *good[2:], geometry)
    nms = ((0, 6), (0.03, 0.8))
    assert native.grasp_collisions_nms_keep(cloud, low, high - low, 0.005, *good, geometry, *nms) is not None
    with pytest.raises(ValueError, match="depths"):
        native.grasp_collisions_nms_keep(cloud, low, high - low, 0.005, *good[:3], good[3][:1], geometry, *nms)
    with pytest.raises(ValueError, match="columns"):
        native.grasp_collisions_nms_keep(cloud[:2], low, high - low, 0.005, *good, geometry, *nms)
    depth = np.full((40, 60), 500, np.uint16)
    poses = (np.tile(np.eye(3), (2, 1, 1)), np.full((2, 3), 0.5), np.full(2, 0.05), np.full(2, 0.02))
    args = (0.001, (50.0, 50.0, 30.0, 20.0), (0.1, 2.0))
    assert native.sensor_grasp_counts(depth, *args, *poses, (0.02, 0.01, 0.02, 0.01), 160).shape == (2, 3)
    with pytest.raises(ValueError, match="widths"):
        native.sensor_grasp_counts(depth, *args, *poses[:2], np.full(3, 0.05), poses[3], (0.02, 0.01, 0.02, 0.01), 160)


def test_network_input_equals_torch_build_input(monkeypatch: pytest.MonkeyPatch) -> None:
    import torch

    from model.preprocess import build_input

    config = E3GNetConfig().input
    rng = np.random.default_rng(0)
    for trial in range(12):
        b, h, w = int(rng.integers(1, 4)), int(rng.integers(16, 200)), int(rng.integers(16, 330))
        colour = rng.integers(0, 256, (b, h, w, 3), dtype=np.uint8)
        rgb = torch.from_numpy(colour).permute(0, 3, 1, 2).float().div_(255.0)  # collate's channels-last memory
        if trial % 3 == 0:
            rgb = rgb.contiguous()
        depth = torch.from_numpy(rng.uniform(0.1, 2.5, (b, 1, h, w)).astype(np.float32))
        depth[torch.from_numpy(rng.random((b, 1, h, w)) < 0.2)] = 0.0  # holes
        k = torch.tensor(rng.uniform([100, 100, 0, 0], [900, 900, w, h], (b, 4)), dtype=torch.float32)
        compiled = build_input(rgb, depth, k, config)
        with monkeypatch.context() as patch:
            patch.setattr(native, "_library", lambda: None)
            reference = build_input(rgb, depth, k, config)
        assert compiled.shape == (b, 6, h, w) and compiled.is_contiguous()
        assert torch.equal(compiled, reference), trial
        # collate(..., rgb_bytes=True) hands over the bytes: divided by 255 inside, the same values either way
        raw = torch.from_numpy(colour).permute(0, 3, 1, 2)
        assert torch.equal(build_input(raw, depth, k, config), reference), trial
        with monkeypatch.context() as patch:
            patch.setattr(native, "_library", lambda: None)
            assert torch.equal(build_input(raw, depth, k, config), reference), trial
    # Tensors that need a gradient, or live elsewhere, take torch's path (the same function, differentiable).
    rgb.requires_grad_(True)
    assert build_input(rgb, depth, k, config).requires_grad


def test_network_input_refuses_arrays_of_the_wrong_shape() -> None:
    depth = np.ones((1, 8, 8), np.float32)
    with pytest.raises(ValueError, match="rgb"):
        native.network_input(np.zeros((1, 8, 8, 4), np.float32), True, depth, np.ones(1), np.ones((1, 4)), 0.2, 3.0)
    with pytest.raises(ValueError, match="intrinsics"):
        native.network_input(np.zeros((1, 3, 8, 8), np.float32), False, depth, np.ones(1), np.ones(4), 0.2, 3.0)


def test_region_features_match_grid_sample(monkeypatch: pytest.MonkeyPatch) -> None:
    import torch

    from model import region_feature_propagation as rfp

    config = E3GNetConfig().region
    rng = np.random.default_rng(0)
    for trial in range(10):
        b, k, d = int(rng.integers(1, 4)), int(rng.integers(1, 80)), 64
        h, w = int(rng.integers(10, 50)), int(rng.integers(10, 90))
        features = torch.from_numpy(rng.standard_normal((b, d, h, w)).astype(np.float32))
        if trial % 2:
            features = features.contiguous(memory_format=torch.channels_last)  # the torch backend's layout
        depth = torch.from_numpy(rng.uniform(0.3, 1.0, (b, 1, 4 * h, 4 * w)).astype(np.float32))
        # Centres also beyond the image: corners outside the map contribute zero, as grid_sample's padding.
        uv = torch.from_numpy(rng.uniform(-20, [4 * w + 20, 4 * h + 20], (b, k, 2)).astype(np.float32))
        z = torch.from_numpy(rng.uniform(0.3, 1.0, (b, k)).astype(np.float32))
        theta = torch.from_numpy(rng.uniform(0, np.pi, (b, k)).astype(np.float32))
        fx = torch.full((b,), 230.0)
        compiled = rfp.propagate_region_features(features, depth, uv, z, theta, fx, config)
        with monkeypatch.context() as patch:
            patch.setattr(native, "_library", lambda: None)
            reference = rfp.propagate_region_features(features, depth, uv, z, theta, fx, config)
        assert compiled.shape == reference.shape == (b * k, d + 2, config.grid_size, config.grid_size)
        # The features agree to float rounding (torch's kernel may fuse multiply-adds); so do the geometry
        # channels, but for a nearest depth sample that such a rounding moves across a pixel edge (rare).
        torch.testing.assert_close(compiled[:, :d], reference[:, :d], rtol=1e-5, atol=5e-5)
        moved = (compiled[:, d + 1] != reference[:, d + 1]) | ~torch.isclose(compiled[:, d], reference[:, d])
        assert moved.float().mean() <= 1e-3


def test_region_propagation_refuses_arrays_of_the_wrong_shape() -> None:
    features = np.zeros((1, 4, 6, 6), np.float32)
    depth = np.ones((1, 24, 24), np.float32)
    centres = (np.full((1, 2, 2), 10.0, np.float32), *(np.full((1, 2), v, np.float32) for v in (0.5, 1.0, 0.0, 0.05)))
    fx = np.full(1, 20.0, np.float32)
    assert native.propagate_regions(features, depth, *centres, fx, 3).shape == (2, 6, 9)
    channels_last = features.transpose(0, 2, 3, 1).copy().transpose(0, 3, 1, 2)
    assert native.propagate_regions(channels_last, depth, *centres, fx, 3).shape == (2, 6, 9)
    with pytest.raises(ValueError, match="centers_uv"):
        native.propagate_regions(features, depth, centres[0][:, :1], *centres[1:], fx, 3)
    with pytest.raises(ValueError, match="fx"):
        native.propagate_regions(features, depth, *centres, np.full(2, 20.0, np.float32), 3)
    with pytest.raises(ValueError, match="strides"):  # a view whose frames are not one block: the C would overrun
        native.propagate_regions(np.zeros((1, 4, 6, 12), np.float32)[..., ::2], depth, *centres, fx, 3)


def test_cell_min_depth_equals_torch_min_pool(monkeypatch: pytest.MonkeyPatch) -> None:
    import torch

    from model import region_feature_propagation as rfp

    rng = np.random.default_rng(0)
    for trial in range(20):
        b, h, w, stride = (
            int(rng.integers(1, 3)),
            int(rng.integers(8, 200)),
            int(rng.integers(8, 330)),
            (4, 8)[trial % 2],
        )
        depth = rng.uniform(0.2, 1.5, (b, 1, h, w)).astype(np.float32)
        depth[rng.random(depth.shape) < (0.1, 0.5, 0.97)[trial % 3]] = 0.0  # holes, up to cells without any pixel
        depth[rng.random(depth.shape) < 0.01] = np.inf
        tensor = torch.from_numpy(depth)
        hh, ww = -(-h // stride), -(-w // stride)
        compiled = rfp._cell_depth(tensor, stride, hh, ww)
        with monkeypatch.context() as patch:
            patch.setattr(native, "_library", lambda: None)
            reference = rfp._cell_depth(tensor, stride, hh, ww)
        assert compiled.shape == reference.shape == (b, hh, ww)
        assert torch.equal(compiled, reference), trial


@pytest.mark.parametrize("theta_candidates", [1, 2])
def test_compiled_region_proposals_equal_torch(monkeypatch: pytest.MonkeyPatch, theta_candidates: int) -> None:
    """The same centres, depths, angles and flags as the torch code, bit for bit, on flat, peaky and empty maps."""
    import dataclasses

    import torch

    from model.region_feature_propagation import propose_region_centers

    if not native.available():
        pytest.skip("this install has no compiled kernels")
    gen = torch.Generator().manual_seed(theta_candidates)
    base = E3GNetConfig().with_input_size(160, 96)
    config = dataclasses.replace(base, region=dataclasses.replace(base.region, theta_candidates=theta_candidates))
    h, w, hh, ww = 96, 160, 12, 20
    for trial in range(6):
        b = 1 + trial % 3
        scale = (0.1, 3.0, 30.0, 0.0, 3.0, 3.0)[trial]  # 0: a flat heatmap, every cell a peak
        channels = {"heatmap": 1, "theta_logits": 6, "theta_offset": 6, "width": 1, "depth_offset": 1}
        dense = {name: torch.randn(b, c, hh, ww, generator=gen) for name, c in channels.items()}
        dense["heatmap"] = dense["heatmap"] * scale
        depth = 0.4 + 0.5 * torch.rand(b, 1, h, w, generator=gen)
        if trial % 2:
            depth[:, :, : h // 3] = 0.0  # cells without depth are never centres
        if trial == 5:
            depth[:] = 0.0  # no valid cell at all
        k_matrix = torch.tensor([[0.9 * w, 0.9 * w, w / 2, h / 2]] * b)
        for k in (8, 48, 500):  # 500 > the 240 cells
            compiled = propose_region_centers(config, dense, depth, k_matrix, k)
            with monkeypatch.context() as patch:
                patch.setattr(native, "_library", lambda: None)
                reference = propose_region_centers(config, dense, depth, k_matrix, k)
            assert compiled.keys() == reference.keys()
            for name, value in reference.items():
                assert compiled[name].dtype == value.dtype and torch.equal(compiled[name], value), (trial, k, name)


@pytest.mark.parametrize("dtype", [np.uint16, np.float32, np.float64, np.uint32, np.int32])
def test_compiled_metric_depth_equals_numpy(monkeypatch: pytest.MonkeyPatch, dtype: type) -> None:
    """prepare_frame's depth, collision cloud and warnings are the same with the compiled pass, for every dtype."""
    rng = np.random.default_rng(5)
    h, w = 360, 640
    config = E3GNetConfig().with_input_size(320, 180).input
    if np.issubdtype(dtype, np.floating):
        depth = rng.uniform(0.0, 4.0, (h, w)).astype(dtype)
        depth[rng.random((h, w)) < 0.1] = np.nan
        depth[rng.random((h, w)) < 0.02] = np.inf
        depth[rng.random((h, w)) < 0.02] = np.float32(0.35)  # float32(0.35) < 0.35: the bounds are float32
        depth[rng.random((h, w)) < 0.02] = np.float32(config.max_depth)
        scale = 1.0
    else:
        depth = rng.integers(0, 3500, (h, w)).astype(dtype)
        scale = 0.001
    depth[rng.random((h, w)) < 0.05] = 0
    frame = FrameRequest(rng.integers(0, 256, (h, w, 3), dtype=np.uint8), depth, {"fx": 500.0, "fy": 500.0,
                         "cx": 320.0, "cy": 180.0}, scale)  # fmt: skip
    compiled = prepare_frame(frame, config)
    monkeypatch.setattr(native, "_library", lambda: None)
    reference = prepare_frame(frame, config)
    np.testing.assert_array_equal(compiled.depth_m, reference.depth_m)
    np.testing.assert_array_equal(compiled.cloud_depth_m, reference.cloud_depth_m)
    assert compiled.warnings == reference.warnings


def test_positive_median_is_the_lower_median() -> None:
    rng = np.random.default_rng(6)
    for n in (1, 2, 3, 10, 1001, 57600):
        for values in (rng.uniform(0, 2, n), np.ones(n), np.r_[np.zeros(n), -rng.random(n), rng.integers(1, 4, n) / 3]):
            v = values.astype(np.float32)
            positive = np.sort(v[v > 0])
            assert native.positive_median(v) == (float(positive[(len(positive) - 1) // 2]), len(positive))
    assert native.positive_median(np.zeros(5, np.float32)) == (0.0, 0)


def test_compiled_decoding_equals_numpy(monkeypatch: pytest.MonkeyPatch) -> None:
    """decode_grasps gives the same grasps, bit for bit, with the compiled loop and with its numpy twin."""
    import torch

    from model.decode import decode_grasps
    from model.e3gnet import E3GNet

    if not native.available():
        pytest.skip("this install has no compiled kernels")
    torch.manual_seed(0)
    config = E3GNetConfig().with_variant("tiny").with_input_size(160, 96)
    net = E3GNet(config).eval()
    gen = torch.Generator().manual_seed(1)
    depth = 0.5 + 0.2 * torch.rand(3, 1, 96, 160, generator=gen)
    depth[:, :, :30] = 0.0
    k = torch.tensor([[140.0, 140.0, 80.0, 48.0]] * 3)
    with torch.no_grad():
        outputs = net(torch.rand(3, 3, 96, 160, generator=gen), depth, k)
    outputs["center_valid"][0, ::3] = False  # invalid regions are skipped, frame by frame
    compiled = decode_grasps(outputs, k, config)
    monkeypatch.setattr(native, "_library", lambda: None)
    reference = decode_grasps(outputs, k, config)
    assert [len(g) for g in compiled] == [len(g) for g in reference] and len(compiled[0]) < len(compiled[1])
    for got, expected in zip(compiled, reference, strict=True):
        for field in ("scores", "widths", "translations", "rotations", "heights", "depths"):
            np.testing.assert_array_equal(getattr(got, field), getattr(expected, field))
