"""ONNX export and the onnxruntime backend, on a random-init tiny network at 160x96 (real exporter, real ORT)."""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import numpy as np
import onnx
import pytest
import torch

from benchmarks.frames import tabletop_frame
from model.detector import GraspDetector
from model.e3gnet import E3GNet
from model.onnx_backend import OnnxBackendError, OnnxE3GNet, use_onnx_backend
from model.onnx_export import (
    DENSE_FILE,
    DENSE_OUTPUTS,
    MANIFEST_FILE,
    REGIONAL_FILE,
    ExportedModel,
    OnnxExportError,
    compare_with_torch,
    export_onnx,
)
from model.types import FrameRequest

# torch.export internals warn about their own pytree API; not ours to fix.
pytestmark = pytest.mark.filterwarnings("ignore:.*LeafSpec.*:FutureWarning")

SIZE = (160, 96)
TOLERANCE = 1e-4  # the bar for max |onnxruntime - torch|


@pytest.fixture(scope="module")
def exported(onnx_dir: Path) -> Path:
    return onnx_dir


def tiny_detector(input_size: tuple[int, int] = SIZE) -> GraspDetector:
    return GraspDetector.random_init("tiny", seed=0, input_size=input_size)


def test_export_writes_self_contained_graphs_with_metadata(exported: Path) -> None:
    manifest = json.loads((exported / MANIFEST_FILE).read_text())
    assert manifest["input_size"] == list(SIZE)
    assert manifest["dense"]["outputs"] == list(DENSE_OUTPUTS)
    for name in (DENSE_FILE, REGIONAL_FILE):
        proto = onnx.load(str(exported / name))  # fails if weights live in a missing side file
        meta = {p.key: p.value for p in proto.metadata_props}
        assert meta["e3grasp.input_size"] == "160x96"
        assert json.loads(meta["e3grasp.config"]) == tiny_detector().config.to_dict()
        # the batch / region dimension is symbolic, the rest static
        dim0 = proto.graph.input[0].type.tensor_type.shape.dim[0]
        assert dim0.dim_param and not dim0.HasField("dim_value")
    assert not list(exported.glob("*.data"))


def test_onnxruntime_matches_torch(exported: Path) -> None:
    det = tiny_detector()
    files = ExportedModel(exported, exported / DENSE_FILE, exported / REGIONAL_FILE, {})
    stats = compare_with_torch(det.model, files, batch_sizes=(1, 3))
    assert set(stats) == {*DENSE_OUTPUTS, "rotation", "refine"}
    for name, entry in stats.items():
        # Head outputs are O(1): absolute bar. The P2 feature map reaches ~10, where float32 rounding alone
        # (torch fp32 vs a float64 reference) is ~1e-4, so the bar scales with its magnitude there.
        bar = TOLERANCE * max(1.0, entry["max_abs_value"]) if name == "features" else TOLERANCE
        assert entry["max_abs_diff"] <= bar, f"{name}: max abs diff {entry['max_abs_diff']:.2e} > {bar:.1e}"


def test_onnx_backend_detector_matches_torch_detector(exported: Path) -> None:
    torch_det = tiny_detector()
    onnx_det = use_onnx_backend(tiny_detector(), exported)
    assert isinstance(onnx_det.model, OnnxE3GNet)
    assert onnx_det.model_id.endswith("+onnx")
    rgb, depth, k = tabletop_frame(320, 192, seed=3)
    a = torch_det.detect(rgb, depth, k)
    b = onnx_det.detect(rgb, depth, k)
    assert len(a.grasps) > 0
    assert len(a.grasps) == len(b.grasps)
    np.testing.assert_allclose(b.grasps.scores, a.grasps.scores, atol=1e-4)
    np.testing.assert_allclose(b.grasps.translations, a.grasps.translations, atol=1e-4)
    np.testing.assert_allclose(b.grasps.rotations, a.grasps.rotations, atol=1e-3)
    # a batch through ORT gives each frame the same result as alone
    batch = onnx_det.detect_batch([FrameRequest(rgb, depth, k), FrameRequest(rgb[::-1].copy(), depth, k)])
    np.testing.assert_allclose(batch[0].grasps.scores, b.grasps.scores, atol=1e-5)


def test_backend_refuses_graphs_of_another_config(exported: Path) -> None:
    other = GraspDetector.random_init("tiny", input_size=(192, 96))
    with pytest.raises(OnnxBackendError, match="another config.*input"):
        use_onnx_backend(other, exported)


def test_backend_takes_graphs_whatever_the_inference_only_settings(exported: Path) -> None:
    # The number of regions at inference and the proposal threshold act outside the graphs.
    det = tiny_detector()
    region = dataclasses.replace(det.config.region, inference_regions=32, candidate_threshold=0.3)
    det.model.config = det.config = dataclasses.replace(det.config, region=region)
    onnx_det = use_onnx_backend(det, exported)
    assert isinstance(onnx_det.model, OnnxE3GNet) and onnx_det.model.config.region.inference_regions == 32
    rgb, depth, k = tabletop_frame(320, 192, seed=3)
    assert len(onnx_det.detect(rgb, depth, k).grasps) > 0


def test_backend_refuses_missing_or_corrupt_graph(tmp_path: Path) -> None:
    det = tiny_detector()
    with pytest.raises(OnnxBackendError, match="does not exist"):
        OnnxE3GNet(det.model, tmp_path / "nope.onnx")
    bad = tmp_path / DENSE_FILE
    bad.write_bytes(b"\x08\x07not a protobuf")
    with pytest.raises(OnnxBackendError, match="cannot load ONNX graph"):
        OnnxE3GNet(det.model, bad)


def test_dense_input_shape_is_checked(exported: Path) -> None:
    net = OnnxE3GNet(tiny_detector().model, exported / DENSE_FILE)
    with pytest.raises(OnnxBackendError, match=r"\(B, 6, 96, 160\)"):
        net.forward_dense(torch.zeros(1, 6, 64, 64))


def test_export_refuses_train_form_network(tmp_path: Path) -> None:
    net = E3GNet(tiny_detector().config)  # not reparameterised
    with pytest.raises(OnnxExportError, match="reparameterised"):
        export_onnx(net, tmp_path)


def test_bench_model_backend_onnx_prints_both_runtimes(exported: Path, capsys: pytest.CaptureFixture[str]) -> None:
    from benchmarks.bench_model import main as bench_main

    argv = ["--backend", "onnx", "--variant", "tiny", "--size", "160x96", "--runs", "2", "--warmup", "1"]
    assert bench_main([*argv, "--threads", "1", "--onnx-dir", str(exported)]) == 0
    report = json.loads(capsys.readouterr().out)
    assert set(report["backends"]) == {"torch", "onnx"}
    for stats in report["backends"].values():
        assert stats["dense_network_ms_p50"] > 0 and stats["total_ms_p50"] > 0 and stats["grasps_last_run"] >= 0
    assert report["onnx_speedup_dense"] > 0 and report["model_id"] == "random-init-tiny-seed0"
