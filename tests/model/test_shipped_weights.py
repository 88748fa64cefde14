"""The bundled weights: a valid card, a small file, and useful grasps on the real sample frames."""

from __future__ import annotations

from pathlib import Path

import pytest

from benchmarks.real_frames import frame_report
from model.detector import GraspDetector
from model.weights import DEFAULT_WEIGHTS, read_card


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
