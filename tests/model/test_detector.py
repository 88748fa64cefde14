"""GraspDetector end to end: real frames, batching, bad input, weights I/O."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import torch
from safetensors.torch import save_file

from model.detector import GraspDetector
from model.types import DetectOptions, FrameRequest, InputError
from model.weights import DEFAULT_WEIGHTS, WeightsError, load_weights, save_weights
from tests.conftest import load_real_frame

K = {"fx": 150.0, "fy": 150.0, "cx": 79.5, "cy": 47.5}


@pytest.fixture(scope="module")
def tiny() -> GraspDetector:
    return GraspDetector.random_init("tiny", seed=0, input_size=(160, 96))


@pytest.fixture(scope="module")
def shipped() -> GraspDetector:
    """The bundled weights when they exist (the product), else the untrained S0 (before the first release)."""
    if DEFAULT_WEIGHTS.is_file():
        return GraspDetector.from_weights()
    return GraspDetector.random_init("s0")


def _frame(h: int = 96, w: int = 160) -> tuple[np.ndarray, np.ndarray]:
    rgb = np.random.default_rng(0).integers(0, 255, (h, w, 3), dtype=np.uint8)
    yy, xx = np.mgrid[0:h, 0:w]
    depth = (600 - 60 * ((np.abs(xx - w / 2) < w / 8) & (np.abs(yy - h / 2) < h / 6))).astype(np.uint16)
    return rgb, depth


@pytest.mark.real_data
def test_detect_on_real_frames(shipped: GraspDetector, real_frames: list[Path]) -> None:
    for folder in real_frames[:4]:
        rgb, depth, k, scale = load_real_frame(folder)
        result = shipped.detect(rgb, depth, k, depth_scale=scale, options=DetectOptions(max_grasps=30))
        g = result.grasps
        assert result.model_id == shipped.model_id
        assert len(g) >= 1, folder.name
        assert np.isfinite(g.translations).all() and np.isfinite(g.rotations).all()
        assert np.allclose(np.linalg.norm(g.as_quaternions(), axis=1), 1.0)
        assert np.allclose(g.rotations @ np.transpose(g.rotations, (0, 2, 1)), np.eye(3), atol=1e-6)
        assert ((g.widths >= 0) & (g.widths <= 0.10)).all()
        assert (np.diff(g.scores) <= 0).all()
        # Grasp points lie in front of the camera, within the frame's depth range.
        assert (g.translations[:, 2] > 0.2).all() and (g.translations[:, 2] < 1.5).all()
        assert set(result.timings_ms) >= {"preprocess", "network", "postprocess", "total"}


def test_any_resolution_and_batch_matches_single(tiny: GraspDetector) -> None:
    rgb, depth = _frame(192, 320)  # 2x the network size: resized inside, intrinsics scaled
    k2 = {"fx": 300.0, "fy": 300.0, "cx": 159.5, "cy": 95.5}
    single = tiny.detect(rgb, depth, k2)
    small_rgb, small_depth = _frame()
    batch = tiny.detect_batch(
        [FrameRequest(rgb, depth, k2), FrameRequest(small_rgb, small_depth, K, options=DetectOptions(max_grasps=3))]
    )
    assert len(batch) == 2 and len(batch[1].grasps) <= 3
    np.testing.assert_allclose(batch[0].grasps.translations, single.grasps.translations, atol=1e-5)
    assert batch[0].timings_ms["batch_size"] == 2.0


def test_extrinsics_give_base_frame_poses(tiny: GraspDetector) -> None:
    rgb, depth = _frame()
    t = np.eye(4)
    t[:3, 3] = [0.1, 0.2, 0.3]
    res = tiny.detect(rgb, depth, K, options=DetectOptions(extrinsics=t, base_frame_id="base_link"))
    assert res.grasps_base is not None and res.grasps_base.frame_id == "base_link"
    np.testing.assert_allclose(res.grasps_base.translations, res.grasps.translations + [0.1, 0.2, 0.3])


@pytest.mark.parametrize(
    ("mutate", "field"),
    [
        (lambda rgb, d: (rgb[:-1], d), "depth"),  # size mismatch
        (lambda rgb, d: (rgb[..., :2], d), "rgb"),  # channels
        (lambda rgb, d: (rgb.astype(np.float32), d), "rgb"),  # dtype
        (lambda rgb, d: (rgb, d.astype(np.int8)), "depth"),  # dtype
        (lambda rgb, d: (rgb, np.zeros_like(d)), "depth"),  # all invalid
        (lambda rgb, d: (rgb[:0], d[:0]), "rgb"),  # empty
        (lambda rgb, d: (rgb, d.astype(np.float32) * np.nan), "depth"),  # NaN depth
    ],
)
def test_bad_frames_raise_input_error_naming_the_field(tiny: GraspDetector, mutate, field: str) -> None:
    rgb, depth = mutate(*_frame())
    with pytest.raises(InputError) as err:
        tiny.detect(rgb, depth, K)
    assert err.value.field == field
    assert field in str(err.value)


@pytest.mark.parametrize(
    ("kwargs", "field"),
    [
        ({"intrinsics": {"fx": -1, "fy": 1, "cx": 0, "cy": 0}}, "intrinsics.fx"),
        ({"intrinsics": {"fx": float("nan"), "fy": 1, "cx": 0, "cy": 0}}, "intrinsics.fx"),
        ({"depth_scale": 1e3}, "depth_scale"),
        ({"depth_scale": float("nan")}, "depth_scale"),
        ({"depth_scale": 1e-5}, "depth"),  # plausible number, but every depth lands under 1 cm
    ],
)
def test_bad_intrinsics_and_scale(tiny: GraspDetector, kwargs: dict, field: str) -> None:
    rgb, depth = _frame()
    args = {"intrinsics": K, "depth_scale": 0.001, **kwargs}
    with pytest.raises(InputError) as err:
        tiny.detect(rgb, depth, args["intrinsics"], args["depth_scale"])
    assert err.value.field == field


def test_bad_options_name_the_field() -> None:
    with pytest.raises(InputError, match="options.max_grasps"):
        DetectOptions(max_grasps=0)
    with pytest.raises(InputError, match="options.colour"):
        DetectOptions.from_mapping({"colour": "red"})
    with pytest.raises(InputError, match="options.extrinsics"):
        DetectOptions(extrinsics=np.ones((4, 4)))


def test_weights_round_trip(tiny: GraspDetector, tmp_path: Path) -> None:
    path = tmp_path / "w.safetensors"
    save_weights(tiny.model, path, card={"training": "none"})
    model, card = load_weights(path)
    assert card["training"] == "none" and len(card["sha256"]) == 64
    assert json.loads((tmp_path / "model_card.json").read_text())["config"] == tiny.config.to_dict()
    x = torch.rand(1, 6, 96, 160)
    with torch.no_grad():
        a, b = tiny.model.forward_dense(x), model.forward_dense(x)
    # Same tensors; the live detector runs channels_last, so kernels may round differently.
    torch.testing.assert_close(a["heatmap"], b["heatmap"], atol=1e-5, rtol=1e-5)
    rgb, depth = _frame()
    loaded = GraspDetector.from_weights(path)
    np.testing.assert_allclose(loaded.detect(rgb, depth, K).grasps.scores, tiny.detect(rgb, depth, K).grasps.scores)


def test_bad_weights_fail_clearly(tiny: GraspDetector, tmp_path: Path) -> None:
    with pytest.raises(WeightsError, match="not found"):
        GraspDetector.from_weights(tmp_path / "missing.safetensors")
    garbage = tmp_path / "garbage.safetensors"
    garbage.write_bytes(b"\x00" * 64)
    with pytest.raises(WeightsError, match="garbage.safetensors"):
        GraspDetector.from_weights(garbage)
    good = tmp_path / "good.safetensors"
    save_weights(tiny.model, good)
    truncated = tmp_path / "truncated.safetensors"
    truncated.write_bytes(good.read_bytes()[:-1000])
    with pytest.raises(WeightsError, match="truncated.safetensors"):
        GraspDetector.from_weights(truncated)
    # Right card, wrong tensor shape.
    tensors = dict(tiny.model.state_dict())
    name = next(k for k, v in tensors.items() if v.ndim == 4)
    tensors[name] = torch.zeros(1, 1, 1, 1)
    meta = {"e3grasp_model_card": json.dumps({**json.loads((tmp_path / "model_card.json").read_text())})}
    bad_shape = tmp_path / "shape.safetensors"
    save_file({k: v.contiguous() for k, v in tensors.items()}, str(bad_shape), metadata=meta)
    with pytest.raises(WeightsError, match="shape"):
        GraspDetector.from_weights(bad_shape)


def test_theta_candidates_make_one_region_per_bin() -> None:
    import dataclasses

    from model.e3gnet import E3GNet

    base = GraspDetector.random_init("tiny", input_size=(160, 96)).config
    cfg = dataclasses.replace(base, region=dataclasses.replace(base.region, inference_regions=5, theta_candidates=2))
    net = E3GNet(cfg).eval()
    with torch.no_grad():
        out = net(torch.rand(1, 3, 96, 160), torch.full((1, 1, 96, 160), 0.6), torch.tensor([[150.0, 150, 79.5, 47.5]]))
    assert out["center_theta"].shape == (1, 10) and out["rotation"].shape == (1, 10, 81)
    # Region k and k + 5 share a centre but carry different θ bins.
    assert torch.equal(out["center_uv"][:, :5], out["center_uv"][:, 5:])
    bins = (out["center_theta"] / (np.pi / cfg.head.num_theta_bins)).floor()
    assert (bins[:, :5] != bins[:, 5:]).all()


def test_regions_set_the_centres_per_frame_everywhere_a_detector_is_built() -> None:
    """``regions`` (serve/detect/eval/bench ``--regions``) picks that many centres; the default is the config's."""
    from model.preprocess import collate, prepare_frame
    from service.__main__ import load_detector
    from service.config import parse_settings

    rgb, depth = _frame()
    default = GraspDetector.random_init("tiny", input_size=(160, 96))
    assert default.info()["regions"] == default.config.region.inference_regions == 64
    few = GraspDetector.random_init("tiny", input_size=(160, 96), regions=6)
    served = load_detector(parse_settings(["--random-init", "--variant", "tiny", "--input-size", "160x96",
                                           "--regions", "6"]))  # fmt: skip
    for detector in (few, served):
        assert detector.info()["regions"] == 6
        with torch.inference_mode():
            batch = collate([prepare_frame(FrameRequest(rgb, depth, K, 0.001), detector.config.input)], detector.device)
            out = detector.model(batch["rgb"], batch["depth"], batch["intrinsics"])
        assert out["rotation"].shape[:2] == (1, 6)
        assert detector.detect(rgb, depth, K, depth_scale=0.001).timings_ms["total"] > 0
    assert GraspDetector.from_weights(freeze=False, regions=16).config.region.inference_regions == 16
    for bad in (0, 5000):
        with pytest.raises(ValueError, match="regions"):
            GraspDetector.random_init("tiny", input_size=(160, 96), regions=bad)
