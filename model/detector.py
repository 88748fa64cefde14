"""The in-process grasp detector: what ``service/__main__`` builds and the service core drives.

``service/`` imports ``model.types`` (requests, results, errors: numpy only) everywhere and this module
only where the process starts. ``GraspDetector`` owns a reparameterised E3GNet and runs the whole
pipeline with stage timings: validate (once: :meth:`GraspDetector.validate` returns the
:class:`~model.types.CheckedFrame` the rest trusts) → resize (intrinsics scaled) → 6-channel input →
network (one batched call) → decode → post-process (masks, width range, collision, NMS, top-k) →
optional transform to the robot base.

Example:
    >>> det = GraspDetector.random_init("tiny", input_size=(160, 96))
    >>> rgb = np.zeros((96, 160, 3), np.uint8); depth = np.full((96, 160), 500, np.uint16)
    >>> res = det.detect(rgb, depth, {"fx": 150, "fy": 150, "cx": 80, "cy": 48}, depth_scale=0.001)
    >>> res.model_id
    'random-init-tiny-seed0'
"""

from __future__ import annotations

import threading
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
import torch
import torch.nn.functional as F

from model import native
from model.config import E3GNetConfig
from model.decode import decode_grasps
from model.e3gnet import E3GNet
from model.gripper import GripperGeometry
from model.postprocess import postprocess
from model.preprocess import PreparedFrame, collate, prepare_frame, validate_frame
from model.sensor_check import SensorDepth
from model.types import CameraIntrinsics, CheckedFrame, DetectionResult, DetectOptions, FrameRequest
from model.weights import DEFAULT_WEIGHTS, WeightsError, load_weights


def _calibrate_batchnorm(model: E3GNet, seed: int, steps: int = 3) -> None:
    """Give an untrained network sane BN statistics (random weights otherwise blow activations up)."""
    gen = torch.Generator().manual_seed(seed)
    h, w = 64, 96
    for m in model.modules():
        if isinstance(m, torch.nn.BatchNorm2d):
            m.momentum = None  # cumulative average over the calibration batches
    model.train()
    with torch.no_grad():
        for _ in range(steps):
            model.forward_dense(torch.rand(2, 6, h, w, generator=gen) * 2 - 1)
    model.eval()


class GraspDetector:
    """E3GNet grasp detection on RGB-D frames of any size.

    Use :meth:`from_weights` for shipped/trained weights or :meth:`random_init` for an untrained, seeded
    model (tests, benchmarks). Thread-safe: one network call runs at a time.

    The detector owns the network it is given: it reparameterises it and, on the CPU, freezes its dense
    pass into a graph holding a copy of the weights (``E3GNet.freeze_dense``); whoever changes the weights
    afterwards calls ``model.freeze_dense()`` again.
    """

    def __init__(
        self, model: E3GNet, model_id: str, card: dict[str, Any], device: str = "cpu", freeze: bool = True
    ) -> None:
        self.model = model.eval()
        if not self.model.is_reparameterized:
            self.model.reparameterize()
        self.config: E3GNetConfig = model.config
        self.model_id = model_id
        self.card = card
        self.device = torch.device(device)
        # Denormal weights/activations (fp16-stored weights decay towards them) are slow on x86: flush them.
        torch.set_flush_denormal(True)
        # channels_last lets oneDNN pick its fast NHWC kernels: ~1.7x on the dense pass on a 2-core CPU.
        self.model.to(self.device, memory_format=torch.channels_last)
        if self.device.type == "cpu" and freeze:
            # fp32 CPU inference runs the dense pass as a frozen graph: ~15 % faster (model/frozen_dense.py).
            # freeze=False skips the 0.4 s trace where another dense pass will replace it (bf16, onnxruntime).
            self.model.freeze_dense()
        self.gripper = GripperGeometry(height=self.config.gripper.finger_height)
        self._lock = threading.Lock()

    # ------------------------------------------------------------------ construction
    @classmethod
    def from_weights(
        cls,
        path: str | Path | None = None,
        device: str = "cpu",
        input_size: tuple[int, int] | None = None,
        freeze: bool = True,
        regions: int | None = None,
    ) -> GraspDetector:
        """Load a weights file (default: the bundled ``model/weights/e3gnet-s0.safetensors``).

        ``freeze``: trace the fp32 dense pass into a frozen graph on the CPU (see the class docstring).
        ``regions``: region centres per frame at inference (default: the weights' config, 64).

        Raises:
            WeightsError: missing, corrupt or mismatched file (the message names it).
            ValueError: ``regions`` out of range.
        """
        weights = Path(path) if path is not None else DEFAULT_WEIGHTS
        _check_device(device)
        model, card = load_weights(weights, device="cpu", input_size=input_size)
        if regions is not None:
            model.config = model.config.with_regions(regions)
        variant = model.config.encoder.variant
        return cls(model, f"e3gnet-{variant}@{card['sha256'][:12]}", card, device, freeze)

    @classmethod
    def random_init(
        cls,
        variant: str = "s0",
        seed: int = 0,
        device: str = "cpu",
        input_size: tuple[int, int] = (640, 360),
        freeze: bool = True,
        regions: int | None = None,
    ) -> GraspDetector:
        """An untrained model with seeded weights and calibrated BN statistics (grasps are meaningless)."""
        _check_device(device)
        config = E3GNetConfig().with_variant(variant).with_input_size(*input_size)
        if regions is not None:
            config = config.with_regions(regions)
        torch.manual_seed(seed)
        model = E3GNet(config)
        _calibrate_batchnorm(model, seed)
        card = {"architecture": "E3GNet", "config": config.to_dict(), "weights": "random-init", "seed": seed}
        return cls(model.reparameterize(), f"random-init-{variant}-seed{seed}", card, device, freeze)

    # ------------------------------------------------------------------ introspection
    def info(self) -> dict[str, Any]:
        """Model id, variant, network input size, regions per frame, post-processing kernels, config and card
        (JSON-friendly)."""
        return {
            "model_id": self.model_id,
            "variant": self.config.encoder.variant,
            "input_size": [self.config.input.width, self.config.input.height],
            "regions": self.config.region.inference_regions,
            "device": str(self.device),
            # "native" where the compiled post-processing loops are built (model/native.py), else "numpy".
            "postprocess_kernels": "native" if native.available() else "numpy",
            "config": self.config.to_dict(),
            "card": {k: v for k, v in self.card.items() if k != "config"},
        }

    def validate(self, frame: FrameRequest) -> CheckedFrame:
        """Cheap input checks (no torch), run once per frame.

        Returns:
            the :class:`CheckedFrame` that :meth:`detect_batch` runs without checking it again.

        Raises:
            InputError: naming the field at fault.
        """
        return validate_frame(frame)

    # ------------------------------------------------------------------ inference
    def detect(
        self,
        rgb: np.ndarray,
        depth: np.ndarray,
        intrinsics: Any,
        depth_scale: float = 0.001,
        options: DetectOptions | None = None,
    ) -> DetectionResult:
        """Detect grasps in one frame.

        Args:
            rgb: (H, W, 3) uint8 RGB.
            depth: (H, W) depth in sensor units (0 / NaN = invalid).
            intrinsics: mapping with fx, fy, cx, cy, a 3×3 K, or ``CameraIntrinsics``.
            depth_scale: metres per depth unit.
            options: :class:`DetectOptions` (defaults if None).

        Returns:
            :class:`DetectionResult` with grasps sorted by descending score.

        Raises:
            InputError: invalid input (``.field`` names it).
        """
        frame = FrameRequest(rgb, depth, intrinsics, depth_scale, options or DetectOptions())
        return self.detect_batch([frame])[0]

    def detect_batch(self, frames: Sequence[CheckedFrame | FrameRequest]) -> list[DetectionResult]:
        """Detect grasps in several frames (any sizes and options) with one network call.

        All frames are resized to the network input size, so they always share one batch. A
        ``FrameRequest`` is validated here and an invalid one raises :class:`InputError` before any
        compute; callers that must isolate failures call :meth:`validate` per frame first and pass the
        ``CheckedFrame`` (as the service does), which is not checked again.
        """
        if not frames:
            return []
        t0 = time.perf_counter()
        checked = [f if isinstance(f, CheckedFrame) else self.validate(f) for f in frames]
        prepared: list[PreparedFrame] = [prepare_frame(frame, self.config.input) for frame in checked]
        batch = collate(prepared, self.device, rgb_bytes=True)
        t1 = time.perf_counter()
        with self._lock, torch.inference_mode():
            rgb = batch["rgb"].contiguous(memory_format=torch.channels_last)
            outputs = self.model(rgb, batch["depth"], batch["intrinsics"])
            candidates = decode_grasps(outputs, batch["intrinsics"].cpu(), self.config)
            heat = torch.sigmoid(outputs["heatmap"]).cpu() if any(f.options.return_heatmap for f in frames) else None
        t2 = time.perf_counter()
        results = []
        network_ms = (t2 - t1) * 1000.0
        preprocess_ms = (t1 - t0) * 1000.0 / len(frames)
        cfg = self.config.input
        for i, (frame, prep) in enumerate(zip(checked, prepared, strict=True)):
            tp = time.perf_counter()
            opts = frame.options
            frame_warnings = list(prep.warnings)
            grasps = postprocess(
                candidates[i],
                prep.cloud_depth_m if prep.cloud_depth_m is not None else prep.depth_m,
                prep.cloud_intrinsics or prep.intrinsics,
                prep.source_intrinsics,
                opts,
                self.gripper,
                self.config.gripper.width_margin,
                frame_warnings,
                SensorDepth(frame.depth, frame.depth_scale, frame.intrinsics, cfg.min_depth, cfg.max_depth),
            )
            grasps.frame_id = opts.frame_id
            grasps_base = None
            if opts.extrinsics is not None:
                grasps_base = grasps.transformed(opts.extrinsics, opts.base_frame_id)
            heatmap = None
            if heat is not None and opts.return_heatmap:
                h, w = prep.source_size
                heatmap = F.interpolate(heat[i : i + 1], size=(h, w), mode="bilinear", align_corners=False)[0, 0]
                heatmap = heatmap.numpy().astype(np.float32)
            post_ms = (time.perf_counter() - tp) * 1000.0
            timings = {
                "preprocess": preprocess_ms,
                "network": network_ms,
                "postprocess": post_ms,
                "total": preprocess_ms + network_ms + post_ms,
                "batch_size": float(len(frames)),
            }
            results.append(
                DetectionResult(
                    grasps=grasps,
                    options=opts,
                    model_id=self.model_id,
                    timings_ms=timings,
                    warnings=frame_warnings,
                    grasps_base=grasps_base,
                    heatmap=heatmap,
                )
            )
        return results

    def warmup(self, batch_sizes: Sequence[int] = (1,)) -> None:
        """Run the full pipeline once per batch size on a synthetic frame (first calls are slow)."""
        cfg = self.config.input
        h, w = cfg.height, cfg.width
        rgb = np.full((h, w, 3), 128, np.uint8)
        yy, xx = np.mgrid[0:h, 0:w]
        depth = (600 + 50 * np.sin(xx / 17.0) * np.cos(yy / 13.0)).astype(np.uint16)
        k = CameraIntrinsics(0.9 * w, 0.9 * w, w / 2, h / 2)
        for b in batch_sizes:
            self.detect_batch([FrameRequest(rgb, depth, k, 0.001) for _ in range(max(1, int(b)))])


def _check_device(device: str) -> None:
    if device not in ("cpu", "cuda") and not device.startswith("cuda:"):
        raise ValueError(f"device must be 'cpu' or 'cuda[:N]', got {device!r}")
    if device.startswith("cuda") and not torch.cuda.is_available():
        raise WeightsError(f"device {device!r} requested but CUDA is not available on this machine")
