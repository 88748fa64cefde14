"""Reduced precision for the dense pass (model/precision.py) and its flags on detect, serve and bench."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import onnx
import pytest
import torch

from benchmarks.frames import tabletop_frame
from model.cli_detect import build_parser
from model.detector import GraspDetector
from model.onnx_export import OnnxExportError
from model.precision import (
    INT8_FILE,
    PRECISIONS,
    PrecisionError,
    apply_precision,
    bf16_supported,
    calibration_frames,
    resolve_precision,
)
from model.types import FrameRequest

pytestmark = pytest.mark.filterwarnings("ignore:.*LeafSpec.*:FutureWarning")

SIZE = (160, 96)


def _detector() -> GraspDetector:
    return GraspDetector.random_init("tiny", input_size=SIZE)


def _dense(detector: GraspDetector) -> dict[str, torch.Tensor]:
    gen = torch.Generator().manual_seed(0)
    x = torch.rand(2, 6, SIZE[1], SIZE[0], generator=gen) * 2 - 1
    with torch.inference_mode():
        return detector.model.forward_dense(x)


def _frame() -> FrameRequest:
    rgb, depth, k = tabletop_frame(320, 192)
    return FrameRequest(rgb, depth, k, 0.001)


def test_fp32_is_the_untouched_detector() -> None:
    reference, detector = _detector(), _detector()
    assert apply_precision(detector, "fp32") is detector
    assert detector.model_id == reference.model_id
    for name, value in _dense(reference).items():
        assert torch.equal(value, _dense(detector)[name]), name


def test_unknown_precision_is_refused() -> None:
    with pytest.raises(PrecisionError, match="fp16"):
        apply_precision(_detector(), "fp16")


@pytest.mark.skipif(not bf16_supported(), reason="this CPU has no oneDNN bfloat16 kernels")
def test_bf16_dense_pass_is_close_to_fp32_and_float32_out() -> None:
    reference = _dense(_detector())
    detector = apply_precision(_detector(), "bf16")
    assert detector.model_id.endswith("+bf16") and detector.card["precision"] == "bf16"
    assert next(detector.model.encoder.parameters()).dtype == torch.bfloat16
    assert next(detector.model.regional_head.parameters()).dtype == torch.float32  # only the dense pass
    got = _dense(detector)
    for name, value in got.items():
        assert value.dtype == torch.float32, name
        # bf16 keeps 8 significant bits; an untrained network amplifies the rounding (trained: ~2 %).
        relative = (value - reference[name]).abs().mean() / reference[name].abs().mean()
        assert relative.item() < 0.3, name
    heat_error = (torch.sigmoid(got["heatmap"]) - torch.sigmoid(reference["heatmap"])).abs().mean().item()
    assert heat_error < 0.05
    assert not torch.equal(got["heatmap"], reference["heatmap"])  # it really ran in bf16
    result = detector.detect_batch([_frame(), _frame()])
    assert len(result) == 2 and all(np.isfinite(r.grasps.scores).all() for r in result)


def test_int8_quantises_once_caches_detects_and_refuses_twice(tmp_path: Path) -> None:
    no_data = tmp_path / "no-dataset"
    frames = calibration_frames(no_data, count=3)
    assert len(frames) == 3  # the bundled samples, then synthetic tabletops
    detector = apply_precision(_detector(), "int8", cache_dir=tmp_path, data_root=no_data)
    graph = tmp_path / INT8_FILE
    assert graph.is_file() and detector.model_id.endswith("+int8")
    assert type(detector.model).__name__ == "OnnxE3GNet"
    # Quantised weights: fewer bytes than the float graph, and quantise/dequantise pairs in it.
    assert graph.stat().st_size < 0.7 * (tmp_path / "e3gnet_dense.onnx").stat().st_size
    ops = [node.op_type for node in onnx.load(str(graph)).graph.node]
    assert ops.count("QuantizeLinear") > 10 and "DequantizeLinear" in ops
    reference = _dense(_detector())
    got = _dense(detector)
    for name, value in got.items():
        assert value.shape == reference[name].shape and value.dtype == torch.float32, name
        assert not torch.equal(value, reference[name]), name
    heat_error = (torch.sigmoid(got["heatmap"]) - torch.sigmoid(reference["heatmap"])).abs().mean().item()
    assert heat_error < 0.1
    result = detector.detect(*tabletop_frame(320, 192))
    assert np.isfinite(result.grasps.scores).all()
    # A second detector reuses the cached graph instead of quantising again.
    stamp = graph.stat().st_mtime_ns
    again = apply_precision(_detector(), "int8", cache_dir=tmp_path, data_root=no_data)
    assert graph.stat().st_mtime_ns == stamp and again.model_id == detector.model_id
    # Other weights (another model id) are quantised afresh, not served from the stale cache.
    other = _detector()
    other.model_id = "random-init-tiny-seed1"
    apply_precision(other, "int8", cache_dir=tmp_path, data_root=no_data)
    assert graph.stat().st_mtime_ns != stamp
    # Reduced precision applies to the torch network only, once.
    for precision in ("int8", "bf16"):
        with pytest.raises(PrecisionError, match="OnnxE3GNet"):
            apply_precision(detector, precision, cache_dir=tmp_path)


def test_flags_exist_on_detect_serve_and_bench() -> None:
    from benchmarks.bench_model import build_parser as bench_parser
    from service.config import parse_settings

    args = build_parser().parse_args(["--rgb", "a", "--depth", "b", "--intrinsics", "c", "--precision", "int8"])
    assert args.precision == "int8"
    with pytest.raises(SystemExit):
        build_parser().parse_args(["--rgb", "a", "--depth", "b", "--intrinsics", "c", "--precision", "fp16"])
    assert parse_settings(["--random-init", "--precision", "bf16"]).precision == "bf16"
    with pytest.raises(ValueError, match="precision"):
        parse_settings(["--random-init", "--precision", "int8", "--backend", "onnx"])
    assert bench_parser().parse_args(["--precision", "bf16"]).precision == "bf16"
    assert set(PRECISIONS) == {"auto", "fp32", "bf16", "int8"}
    # auto is the default of serve, detect and bench model (tests/conftest.py pins the test servers to fp32).
    assert build_parser().parse_args(["--rgb", "a", "--depth", "b", "--intrinsics", "c"]).precision == "auto"
    assert bench_parser().parse_args([]).precision == "auto"


def test_auto_is_bf16_exactly_where_the_cpu_has_native_bf16(monkeypatch: pytest.MonkeyPatch) -> None:
    from service.__main__ import load_backend
    from service.config import parse_settings

    monkeypatch.delenv("E3GRASP_PRECISION", raising=False)  # the graphs go to the tests' cache (conftest.py)
    settings = parse_settings(["--random-init"])
    assert settings.precision == "auto"
    detector = load_backend(_detector(), settings)
    expected = "bf16" if bf16_supported() else "fp32"
    assert detector.model_id.endswith("+bf16") == (expected == "bf16")
    # Without native bf16, auto's fp32 network runs in onnxruntime (installed with the serve lock).
    assert detector.model_id.endswith("+onnx") == (expected == "fp32")
    assert resolve_precision("auto") == expected
    # onnxruntime and CUDA run fp32; explicit precisions pass through.
    assert resolve_precision("auto", backend="onnx") == resolve_precision("auto", device="cuda") == "fp32"
    assert [resolve_precision(p) for p in ("fp32", "bf16", "int8")] == ["fp32", "bf16", "int8"]
    onnx_settings = parse_settings(["--random-init", "--backend", "onnx"])  # auto with onnx is not an error
    assert onnx_settings.precision == "auto"


def test_auto_runtime_is_onnxruntime_only_for_fp32_on_the_cpu(monkeypatch: pytest.MonkeyPatch) -> None:
    import model.precision as precision

    for has_bf16, has_ort, device, backend, expected in [
        (False, True, "cpu", "torch", "onnx"),
        (True, True, "cpu", "torch", "torch"),  # torch's bf16 pass is the faster one
        (False, False, "cpu", "torch", "torch"),  # no onnxruntime installed: torch fp32
        (False, True, "cuda", "torch", "torch"),
        (True, True, "cpu", "onnx", "onnx"),
    ]:
        monkeypatch.setattr(precision, "bf16_supported", lambda has_bf16=has_bf16: has_bf16)
        monkeypatch.setattr(precision, "onnxruntime_available", lambda has_ort=has_ort: has_ort)
        assert precision.auto_runtime(device, backend) == expected, (has_bf16, has_ort, device, backend)


def test_auto_without_bf16_exports_once_per_model_and_matches_torch(monkeypatch: pytest.MonkeyPatch,
                                                                     tmp_path: Path) -> None:  # fmt: skip
    import model.precision as precision

    monkeypatch.setattr(precision, "bf16_supported", lambda: False)
    monkeypatch.setenv("E3GRASP_CACHE_DIR", str(tmp_path))
    reference = _detector()  # torch fp32
    detector = apply_precision(_detector(), "auto")
    assert detector.model_id == f"{reference.model_id}+onnx" and detector.card["precision"] == "fp32"
    assert type(detector.model).__name__ == "OnnxE3GNet" and torch.get_num_threads() == 1
    folder = tmp_path / "onnx" / f"{reference.model_id}-{SIZE[0]}x{SIZE[1]}"
    graph = folder / "e3gnet_dense.onnx"
    assert graph.is_file() and (folder / "e3gnet_regional_head.onnx").is_file()
    assert not [p for p in folder.iterdir() if p.name.startswith(".export-")]  # the staging folder is gone
    # Same network, another runtime: the same grasps up to float rounding.
    rgb, depth, k = tabletop_frame(320, 192)
    want, got = reference.detect(rgb, depth, k), detector.detect(rgb, depth, k)
    assert len(got.grasps) == len(want.grasps) > 0
    np.testing.assert_allclose(got.grasps.scores, want.grasps.scores, atol=1e-4)
    np.testing.assert_allclose(got.grasps.translations, want.grasps.translations, atol=1e-5)
    # A second start reads the cache; other weights with the same config and cache export their own graphs.
    stamp = graph.stat().st_mtime_ns
    assert apply_precision(_detector(), "auto").model_id == detector.model_id and graph.stat().st_mtime_ns == stamp
    other = GraspDetector.random_init("tiny", seed=1, input_size=SIZE)  # other weights, the same config
    assert apply_precision(other, "auto", cache_dir=folder).model_id == "random-init-tiny-seed1+onnx"
    recorded = {p.key: p.value for p in onnx.load(str(graph)).metadata_props}["e3grasp.model_id"]
    assert graph.stat().st_mtime_ns != stamp and recorded == "random-init-tiny-seed1"


def test_auto_exports_for_the_run_where_the_cache_cannot_be_written(monkeypatch: pytest.MonkeyPatch,
                                                                    tmp_path: Path) -> None:  # fmt: skip
    import model.onnx_backend as onnx_backend
    import model.precision as precision

    monkeypatch.setattr(precision, "bf16_supported", lambda: False)
    blocker = tmp_path / "not-a-folder"
    blocker.write_text("")
    detector = apply_precision(_detector(), "auto", cache_dir=blocker / "graphs")
    assert detector.model_id.endswith("+onnx")  # exported into a temporary folder for this run
    assert not Path(detector.card["onnx_dir"]).is_relative_to(blocker)

    # Where no export works at all, auto still starts: torch runs the same fp32 network.
    def failing_export(*_args: object, **_kwargs: object) -> None:
        raise OnnxExportError("the exporter failed")

    monkeypatch.setattr(onnx_backend, "export_onnx", failing_export)
    unfrozen = GraspDetector.random_init("tiny", input_size=SIZE, freeze=False)  # as the service builds it
    fallback = apply_precision(unfrozen, "auto", cache_dir=blocker / "graphs")
    assert not fallback.model_id.endswith("+onnx") and type(fallback.model).__name__ == "E3GNet"
    assert fallback.model._dense_graph is not None  # torch's fp32 pass runs as the frozen graph after all


def test_the_service_traces_the_fp32_graph_only_where_it_runs(monkeypatch: pytest.MonkeyPatch) -> None:
    import model.precision as precision
    from service.__main__ import load_backend, load_detector
    from service.config import parse_settings

    monkeypatch.setattr(precision, "bf16_supported", lambda: False)
    assert precision.runs_torch_fp32("fp32") and not precision.runs_torch_fp32("bf16")
    assert not precision.runs_torch_fp32("int8") and not precision.runs_torch_fp32("fp32", backend="onnx")
    assert not precision.runs_torch_fp32("auto")  # onnxruntime runs it here
    size = ["--random-init", "--variant", "tiny", "--input-size", f"{SIZE[0]}x{SIZE[1]}"]
    fp32 = load_detector(parse_settings([*size, "--precision", "fp32"]))
    assert fp32.model._dense_graph is not None
    auto = load_detector(parse_settings([*size, "--precision", "auto"]))
    assert auto.model._dense_graph is None  # not traced: onnxruntime replaces the dense pass
    served = load_backend(auto, parse_settings([*size, "--precision", "auto"]))
    assert served.model_id.endswith("+onnx")
