"""Reduced precision for E3GNet's dense pass: ``auto`` (the service's default), ``fp32``, ``bf16`` and ``int8``.

- ``auto``: ``bf16`` on a CPU detector where oneDNN has native bfloat16 (:func:`bf16_supported`), else
  ``fp32`` (:func:`resolve_precision`); on a CPU without native bfloat16 that fp32 dense pass and the
  regional head run in onnxruntime where it is installed (:func:`auto_runtime`). Chosen by measurement
  (model card, "Precision and cost"): with the shipped weights bf16 keeps synthetic AP (novel 29.48 vs
  29.45, seen 24.19 vs 24.02) and the default's real-frame verdicts (19/20 top-1, 177/200 top-10 good, as
  fp32) and halves the dense pass at 640×360; on an AVX2-only CPU onnxruntime's fp32 graph takes the
  320×180 dense pass from 8.5 to 5.8 ms, with outputs within 3e-6 of torch's. Its graphs are exported once
  per model and input size into a cache folder (:func:`default_cache_dir`). The ``model_id`` says which
  ran (``+bf16``, ``+onnx``); ``--precision fp32`` runs torch and gives the same answers on every host.

- ``bf16``: the encoder, FPN and location heatmap head hold bfloat16 weights and run in bfloat16 (oneDNN;
  AMX on CPUs that have it, which :func:`bf16_supported` checks; on a CUDA detector, a GPU that
  ``torch.cuda.is_bf16_supported()``); their outputs are cast back to float32,
  so Region Feature Propagation (centre proposal, region sampling), the rotation heatmap head and
  decoding stay float32.
- ``int8``: the dense graph is exported to ONNX (``model/onnx_export.py``), statically quantised by
  onnxruntime (QDQ, per-channel int8 weights, uint8 activations, percentile calibration, the first 12
  convolutions left float) on synthetic frames, and run by onnxruntime in place of the torch dense pass
  (``model/onnx_backend.py``); the regional head stays in torch float32. Calibration frames come from
  the synthetic train split (``data/synth2`` of the checkout, or a given dataset root), else from the
  bundled ``samples/`` and the benchmark's synthetic tabletop. The quantised graph is cached in
  ``cache_dir`` and reused when its recorded model id (weights hash), config and recipe (file name) match.

The accuracy cost of each mode is measured, not assumed: see the model card's precision table.

Example:
    >>> det = GraspDetector.random_init("tiny", input_size=(160, 96))
    >>> det = apply_precision(det, "bf16")   # doctest: +SKIP (needs a bf16-capable CPU)
    >>> det.model_id.endswith("+bf16")       # doctest: +SKIP
    True
"""

from __future__ import annotations

import contextlib
import importlib.util
import io
import json
import logging
import os
import tempfile
from collections.abc import Iterator, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from model.types import FrameRequest

log = logging.getLogger(__name__)

if TYPE_CHECKING:  # torch loads lazily: the CLIs import this module for its names before any model
    from model.detector import GraspDetector

__all__ = [
    "PRECISIONS",
    "PrecisionError",
    "apply_precision",
    "bundled_frames",
    "auto_runtime",
    "bf16_supported",
    "calibration_frames",
    "default_cache_dir",
    "resolve_precision",
    "runs_torch_fp32",
]

PRECISIONS = ("auto", "fp32", "bf16", "int8")
# The quantisation recipe is part of the file name, so a cached graph of another recipe is not reused.
INT8_FILE = "e3gnet_dense_int8-pct-f12.onnx"
# The first convolutions (stem and first stage: full resolution, next to the mixed-scale input channels
# RGB / depth / ray grid) stay float: measured on 8 synthetic test views against the fp32 graph, that
# took the heatmap's mean |Δp| from 0.026 to 0.016 and θ-bin agreement from 71 % to 83 % for +5 % time.
INT8_FLOAT_CONVS = 12
CALIBRATION_FRAMES = 32
_ROOT = Path(__file__).resolve().parents[1]
DEFAULT_CALIBRATION_DATA = _ROOT / "data" / "synth2"


class PrecisionError(RuntimeError):
    """The requested precision cannot run here (no bf16 support, no onnxruntime, failed quantisation)."""


def bf16_supported() -> bool:
    """Whether this CPU runs oneDNN bfloat16 kernels (AVX-512 BF16 or AMX)."""
    import torch

    try:
        return bool(torch.ops.mkldnn._is_mkldnn_bf16_supported())
    except (AttributeError, RuntimeError):  # builds without oneDNN
        return False


def resolve_precision(precision: str, device: str = "cpu", backend: str = "torch") -> str:
    """The precision ``precision`` runs as: ``auto`` becomes ``bf16`` or ``fp32``, the others stay.

    ``auto`` is ``bf16`` only for the torch backend on a CPU with native bfloat16 kernels: onnxruntime
    (``--backend onnx``) and CUDA devices run the fp32 graph.
    """
    if precision != "auto":
        return precision
    return "bf16" if backend == "torch" and device == "cpu" and bf16_supported() else "fp32"


def onnxruntime_available() -> bool:
    """Whether onnxruntime is installed (it is in the serve lock; a bare ``pip install e3grasp`` may lack it)."""
    return importlib.util.find_spec("onnxruntime") is not None


def auto_runtime(device: str = "cpu", backend: str = "torch") -> str:
    """Where ``auto``'s network runs: ``"onnx"`` (onnxruntime) or ``"torch"``.

    onnxruntime where ``auto`` resolves to fp32 on a CPU (no native bfloat16) and onnxruntime is installed:
    measured on an AVX2-only CPU (AMD EPYC, 2 cores) its fp32 graph runs the 320×180 dense pass in 5.8 ms
    against torch's 8.5 ms (frozen graph), and on an AVX-512 CPU in 6.8 ms against 12.4 ms (one thread).
    With native bfloat16, torch's bf16 pass is the faster one.
    """
    if backend == "onnx":
        return "onnx"
    if device != "cpu" or bf16_supported() or not onnxruntime_available():
        return "torch"
    return "onnx"


def runs_torch_fp32(precision: str, device: str = "cpu", backend: str = "torch") -> bool:
    """Whether ``precision`` leaves the detector on torch's fp32 dense pass (so freezing it at build pays).

    bf16 traces its own graph after converting the weights; int8 and ``auto``'s onnxruntime path replace it.
    """
    if backend != "torch":
        return False
    if precision == "auto":
        return resolve_precision(precision, device, backend) == "fp32" and auto_runtime(device, backend) == "torch"
    return precision == "fp32"


def default_cache_dir() -> Path:
    """Where ``auto`` keeps the onnxruntime graphs it exports.

    ``$E3GRASP_CACHE_DIR``, else ``$XDG_CACHE_HOME/e3grasp``, else ``~/.cache/e3grasp``. Graphs are kept
    per model id (the weights' hash) and input size, so a stale graph is never read.
    """
    if os.environ.get("E3GRASP_CACHE_DIR"):
        return Path(os.environ["E3GRASP_CACHE_DIR"])
    base = Path(os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache")
    return base / "e3grasp"


def calibration_frames(data_root: str | Path | None = None, count: int = CALIBRATION_FRAMES) -> list[FrameRequest]:
    """Frames for INT8 calibration: ``count`` views of the synthetic train split, or the bundled samples.

    Args:
        data_root: a dataset root in GraspNet layout with ``split: train`` scenes; None means the checkout's
            ``data/synth2`` when it is there. A missing folder or one without train scenes falls back to
            ``samples/*`` plus the benchmark's synthetic tabletop.
        count: views to take, one per scene, spread evenly over the train scenes.
    """
    if data_root is None and DEFAULT_CALIBRATION_DATA.is_dir():
        data_root = DEFAULT_CALIBRATION_DATA
    if data_root is not None and Path(data_root).is_dir():
        from model.graspnet_views import GraspNetViews  # lazy: only for calibration

        layout = GraspNetViews(data_root)
        train = layout.scene_ids("train")
        if train:
            frames = []
            for scene_id in train[:: max(1, len(train) // count)][:count]:
                view = layout.load_view(scene_id, layout.view_ids(scene_id)[0])
                frames.append(FrameRequest(view.rgb, view.depth, view.intrinsics, view.depth_scale))
            return frames
    return [frame for _, frame in bundled_frames(count)]


def bundled_frames(count: int | None = None) -> list[tuple[str, FrameRequest]]:
    """(name, frame) of the repository's sample frames (``samples/scene_*``), then synthetic tabletops.

    Args:
        count: this many frames, the tabletops (the benchmark's, seeds 0, 1, ...) filling up after the samples,
            at least one of them; None: every sample and one tabletop.
    """
    import cv2

    from benchmarks.frames import tabletop_frame

    frames = []
    for folder in sorted((_ROOT / "samples").glob("scene_*")):
        rgb = cv2.cvtColor(cv2.imread(str(folder / "rgb.png")), cv2.COLOR_BGR2RGB)
        depth = cv2.imread(str(folder / "depth.png"), cv2.IMREAD_UNCHANGED)
        k = json.loads((folder / "intrinsics.json").read_text())
        frames.append((folder.name, FrameRequest(rgb, depth, k, float(k.get("depth_scale", 0.001)))))
    tabletops = 1 if count is None else max(1, count - len(frames))
    for seed in range(tabletops):
        rgb, depth, k = tabletop_frame(1280, 720, seed=seed)
        frames.append(("tabletop" if seed == 0 else f"tabletop_{seed}", FrameRequest(rgb, depth, k, 0.001)))
    return frames if count is None else frames[:count]


def _dense_inputs(detector: GraspDetector, frames: Sequence[FrameRequest]) -> Iterator[np.ndarray]:
    """The 6-channel network input of each frame, (1, 6, H, W) float32."""
    import torch

    from model.preprocess import build_input, collate, prepare_frame

    for frame in frames:
        batch = collate([prepare_frame(frame, detector.config.input)], torch.device("cpu"))
        x = build_input(batch["rgb"], batch["depth"], batch["intrinsics"], detector.config.input)
        yield np.ascontiguousarray(x.numpy(), dtype=np.float32)


def _use_bf16(detector: GraspDetector) -> GraspDetector:
    import torch

    net = detector.model
    if not hasattr(net, "dense_dtype"):  # checked first: the same answer on every CPU
        raise PrecisionError(f"bf16 runs the torch network; this detector runs {type(net).__name__}")
    if detector.device.type == "cuda":
        if not torch.cuda.is_bf16_supported():
            raise PrecisionError(f"bf16: {torch.cuda.get_device_name(detector.device)} has no bfloat16 support")
    elif not bf16_supported():
        raise PrecisionError("bf16 needs a CPU with AVX-512 BF16 or AMX (oneDNN reports no bf16 support)")
    for part in (net.encoder, net.fpn, net.global_heads):
        part.to(torch.bfloat16)
    net.dense_dtype = torch.bfloat16
    if detector.device.type == "cpu":
        net.freeze_dense()  # again, on the bf16 weights (the fp32 graph would hold the float32 ones alongside)
    return detector


def _quantise(detector: GraspDetector, folder: Path, frames: Sequence[FrameRequest]) -> Path:
    """Export the dense graph to ``folder`` and write its INT8 version; returns the INT8 graph's path."""
    try:
        from onnxruntime.quantization import (
            CalibrationDataReader,
            CalibrationMethod,
            QuantFormat,
            QuantType,
            quantize_static,
        )
        from onnxruntime.quantization.shape_inference import quant_pre_process
    except ImportError as err:
        raise PrecisionError("int8 needs onnxruntime: pip install 'e3grasp[onnx]'") from err
    from model.onnx_export import DENSE_FILE, DENSE_INPUT, OnnxExportError, export_onnx

    try:
        export_onnx(detector.model, folder, model_id=detector.model_id, regional_head=False)
    except OnnxExportError as err:
        raise PrecisionError(f"int8: the dense graph did not export: {err}") from err
    inputs = list(_dense_inputs(detector, frames))

    class _Reader(CalibrationDataReader):  # type: ignore[misc]
        def __init__(self) -> None:
            self._items = iter(inputs)

        def get_next(self) -> dict[str, np.ndarray] | None:
            x = next(self._items, None)
            return None if x is None else {DENSE_INPUT: x}

    import onnx

    prepared = folder / "e3gnet_dense_prepared.onnx"
    quant_pre_process(str(folder / DENSE_FILE), str(prepared))
    convs = [node.name for node in onnx.load(str(prepared)).graph.node if node.op_type == "Conv"]
    # onnxruntime's calibrator prints progress to stdout, which carries e3grasp detect's JSON: discard it.
    with contextlib.redirect_stdout(io.StringIO()):
        quantize_static(
            str(prepared),
            str(folder / INT8_FILE),
            _Reader(),
            quant_format=QuantFormat.QDQ,
            per_channel=True,
            activation_type=QuantType.QUInt8,
            weight_type=QuantType.QInt8,
            calibrate_method=CalibrationMethod.Percentile,  # 99.999th percentile: fewer outliers than min-max
            nodes_to_exclude=convs[:INT8_FLOAT_CONVS],
        )
    prepared.unlink(missing_ok=True)
    return folder / INT8_FILE


def _use_int8(
    detector: GraspDetector,
    cache_dir: str | Path | None,
    data_root: str | Path | None,
    threads: int | None,
) -> GraspDetector:
    from model.onnx_backend import OnnxBackendError, OnnxE3GNet

    if detector.device.type != "cpu":
        raise PrecisionError(f"int8 runs in onnxruntime on the CPU; this detector is on {detector.device}")
    if not hasattr(detector.model, "dense_dtype"):
        raise PrecisionError(f"int8 replaces the torch dense pass; this detector runs {type(detector.model).__name__}")
    folder = Path(cache_dir) if cache_dir is not None else Path(tempfile.mkdtemp(prefix="e3grasp-int8-"))
    path = folder / INT8_FILE
    net = detector.model
    try:
        model: Any = OnnxE3GNet(net, path, None, threads=threads) if path.is_file() else None
    except OnnxBackendError:
        model = None  # exported for another config or unreadable: quantise again
    if model is not None:
        recorded = model.dense_session.get_modelmeta().custom_metadata_map.get("e3grasp.model_id")
        if recorded != detector.model_id:  # the model id carries the weights' hash: other weights
            model = None
    if model is None:
        path = _quantise(detector, folder, calibration_frames(data_root))
        try:
            model = OnnxE3GNet(net, path, None, threads=threads)
        except OnnxBackendError as err:
            raise PrecisionError(f"int8: the quantised graph does not load: {err}") from err
    # (OnnxE3GNet's sessions do not spin: that would starve the torch ops after the dense pass on 2 cores.)
    detector.model = model
    detector.card = {**detector.card, "int8_graph": str(path)}
    return detector


def _use_onnxruntime(detector: GraspDetector, cache_dir: str | Path | None, threads: int | None) -> GraspDetector:
    """``auto``'s fp32 network in onnxruntime, graphs from (or exported once into) the cache; torch if that fails."""
    from model.onnx_backend import OnnxBackendError, use_onnx_backend

    cfg = detector.config.input
    folder = (
        Path(cache_dir)
        if cache_dir is not None
        else default_cache_dir() / "onnx" / f"{detector.model_id}-{cfg.width}x{cfg.height}"
    )
    try:
        detector = use_onnx_backend(detector, folder, threads=threads)
    except OnnxBackendError as err:
        # A read-only or stale cache (a container's image folder, other weights mounted): export into a
        # temporary folder instead, once per start; auto must still start, so torch runs if that fails too.
        log.warning("precision auto: no usable onnxruntime graphs in %s (%s); exporting them for this run", folder, err)
        try:
            detector = use_onnx_backend(detector, None, threads=threads)
        except OnnxBackendError as again:
            log.warning("precision auto: onnxruntime not used (%s); the network runs in torch fp32", again)
            if detector.device.type == "cpu":
                detector.model.freeze_dense()  # the service skipped the trace, expecting onnxruntime
            return detector
    detector.card = {**detector.card, "precision": "fp32"}
    return detector


def apply_precision(
    detector: GraspDetector,
    precision: str,
    *,
    cache_dir: str | Path | None = None,
    data_root: str | Path | None = None,
    threads: int | None = None,
) -> GraspDetector:
    """Switch a detector's dense pass to ``precision`` in place (and return it).

    Args:
        detector: a torch detector (``fp32`` leaves it as it is).
        precision: one of :data:`PRECISIONS` (``auto``: :func:`resolve_precision` and :func:`auto_runtime`
            for this detector).
        cache_dir: ``int8`` and ``auto`` in onnxruntime: folder for the exported (and quantised) graphs,
            reused when they fit; ``auto`` defaults to a folder under :func:`default_cache_dir`.
        data_root: ``int8``: dataset root whose train split calibrates the quantisation.
        threads: onnxruntime intra-op threads (default: torch's setting).

    Raises:
        PrecisionError: unknown precision, or it cannot run on this machine or detector.
    """
    if precision not in PRECISIONS:
        raise PrecisionError(f"precision must be one of {', '.join(PRECISIONS)}, got {precision!r}")
    if precision == "auto":
        backend = "torch" if hasattr(detector.model, "dense_dtype") else "onnx"
        precision = resolve_precision(precision, detector.device.type, backend)
        if backend == "torch" and precision == "fp32" and auto_runtime(detector.device.type) == "onnx":
            return _use_onnxruntime(detector, cache_dir, threads)
    if precision == "fp32":
        return detector
    if precision == "bf16":
        detector = _use_bf16(detector)
    else:
        detector = _use_int8(detector, cache_dir, data_root, threads)
    detector.model_id = f"{detector.model_id}+{precision}"
    detector.card = {**detector.card, "precision": precision}
    return detector


def prepare_cache(weights: str | Path | None = None, input_size: tuple[int, int] | None = None) -> str:
    """Build the detector ``serve`` builds by default and apply ``auto``, exporting its graphs if they are new.

    ``make setup`` runs it (``python -m model.precision``), so the first ``e3grasp serve`` on a CPU where
    ``auto`` runs onnxruntime finds its graphs in the cache instead of exporting them (about 7 s). Returns the
    model id ``auto`` runs.
    """
    from model.detector import GraspDetector

    detector = GraspDetector.from_weights(weights, input_size=input_size, freeze=runs_torch_fp32("auto"))
    return apply_precision(detector, "auto").model_id


if __name__ == "__main__":
    import sys

    sys.stdout.write(prepare_cache() + "\n")
