"""The bundled weights: a valid card, a small file, strict loading with the recorded outputs, useful grasps."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch
from safetensors.torch import load_file

from benchmarks.frames import tabletop_frame
from benchmarks.real_frames import frame_report
from model.detector import GraspDetector
from model.preprocess import collate, prepare_frame
from model.types import FrameRequest
from model.weights import DEFAULT_WEIGHTS, load_weights, read_card


def test_bundled_weights_are_small_reparameterised_and_described() -> None:
    assert DEFAULT_WEIGHTS.is_file(), "model/weights/e3gnet-s0.safetensors must ship with the repo"
    assert DEFAULT_WEIGHTS.stat().st_size < 10 * 2**20
    card = read_card(DEFAULT_WEIGHTS)
    assert card["reparameterized"] is True
    assert card["config"]["encoder"]["variant"] == "s0"
    assert "training" in card and card["training"]


@pytest.mark.real_data
def test_top_grasps_on_real_frames_are_on_the_object_and_free(real_frames: list[Path]) -> None:
    detector = GraspDetector.from_weights()
    for folder in real_frames:
        report = frame_report(detector, folder, top_k=10, on_object_m=0.02)
        assert report["grasps"] == 10, report
        # At least 8 of the top 10: collision-free and non-empty against the observed cloud, jaw line on the object.
        assert report["good_of_top"] >= 8, report


# Raw outputs of the bundled weights on benchmarks.frames.tabletop_frame(1280, 720), recorded before model/heads.py
# and model/proposals.py became model/heatmap_heads.py and model/region_feature_propagation.py (refine: every 9th
# anchor). A rename or refactor of model/ must leave the state-dict keys and the network's outputs as they were.
RECORDED_OUTPUTS = Path(__file__).parent / "fixtures" / "shipped_weights_outputs.npz"


def test_bundled_weights_load_strict_and_give_the_recorded_outputs() -> None:
    tensors = load_file(str(DEFAULT_WEIGHTS))
    model, _ = load_weights(DEFAULT_WEIGHTS)
    assert set(tensors) == set(model.state_dict()), "state-dict keys of the shipped weights changed"
    model.load_state_dict({k: v.float() if v.is_floating_point() else v for k, v in tensors.items()}, strict=True)
    detector = GraspDetector(model, "shipped", {})
    rgb, depth, k = tabletop_frame(1280, 720)
    prep = prepare_frame(detector.validate(FrameRequest(rgb, depth, k, 0.001)), detector.config.input)
    batch = collate([prep], detector.device)
    with torch.inference_mode():
        out = detector.model(
            batch["rgb"].contiguous(memory_format=torch.channels_last), batch["depth"], batch["intrinsics"]
        )
    recorded = np.load(RECORDED_OUTPUTS)
    assert set(recorded) <= set(out)
    for name in recorded:
        got = out[name].numpy()
        if name == "refine":
            got = got[:, :, ::9]
        np.testing.assert_allclose(got, recorded[name], rtol=1e-4, atol=1e-4, err_msg=name)
