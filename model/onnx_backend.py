"""onnxruntime backend for :class:`model.detector.GraspDetector`: dense network (and regional head) in ORT.

:class:`OnnxE3GNet` stands in for the torch ``E3GNet`` inside a detector. It runs the exported graphs
of ``model/onnx_export.py`` with onnxruntime and keeps the data-dependent middle (peak picking,
farthest point sampling, ``grid_sample``) in torch by calling ``E3GNet``'s own ``forward``,
``propose_centers`` and ``forward_regions`` on itself: those only use ``config``, ``forward_dense`` and
``regional_head``, which this class provides. So both backends share one composition and cannot drift.

Example:
    >>> det = GraspDetector.random_init("tiny", input_size=(160, 96))
    >>> det = use_onnx_backend(det, "build/onnx")   # exports there unless the graphs already exist
    >>> det.model_id
    'random-init-tiny-seed0+onnx'
"""

from __future__ import annotations

import json
import os
import shutil
import tempfile
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import nn

from model.detector import GraspDetector
from model.e3gnet import E3GNet
from model.onnx_export import (
    DENSE_FILE,
    DENSE_INPUT,
    DENSE_OUTPUTS,
    MANIFEST_FILE,
    REGIONAL_FILE,
    REGIONAL_INPUT,
    REGIONAL_OUTPUTS,
    OnnxExportError,
    export_onnx,
)

BACKENDS = ("torch", "onnx")


class OnnxBackendError(RuntimeError):
    """The ONNX graphs are missing, unreadable or were exported from another architecture."""


def _session(path: Path, threads: int) -> Any:
    try:
        import onnxruntime as ort
    except ImportError as err:  # optional dependency: name the extra
        raise OnnxBackendError("the onnx backend needs onnxruntime: pip install 'e3grasp[onnx]'") from err
    opts = ort.SessionOptions()
    opts.intra_op_num_threads = threads
    opts.inter_op_num_threads = 1
    opts.execution_mode = ort.ExecutionMode.ORT_SEQUENTIAL
    opts.graph_optimization_level = ort.GraphOptimizationLevel.ORT_ENABLE_ALL
    # onnxruntime's worker threads spin after each run by default. On a 2-core host that starves the torch ops
    # between its two graphs (centre proposal, region sampling): 5.8 vs 6.4 ms for the 320x180 dense graph.
    opts.add_session_config_entry("session.intra_op.allow_spinning", "0")
    try:
        return ort.InferenceSession(str(path), opts, providers=["CPUExecutionProvider"])
    except Exception as err:  # ORT raises its own exception types (InvalidProtobuf, Fail, ...)
        raise OnnxBackendError(f"cannot load ONNX graph {path}: {err}") from err


# The config fields a graph is built from; the others (the region proposal's and decoding's settings, such as
# the number of regions at inference, the depth normalisation, the gripper) act outside the graphs.
_GRAPH_FIELDS = {
    "encoder": None,
    "head": None,
    "input": ("width", "height"),
    "region": ("grid_size", "num_gamma", "num_beta", "hidden"),
}


def _graph_config(config: dict[str, Any]) -> dict[str, Any]:
    return {
        section: config.get(section) if fields is None else {f: (config.get(section) or {}).get(f) for f in fields}
        for section, fields in _GRAPH_FIELDS.items()
    }


def _check_metadata(session: Any, path: Path, net: E3GNet) -> None:
    """Refuse a graph whose recorded architecture differs from the torch model's (the fields it is built from)."""
    props = session.get_modelmeta().custom_metadata_map
    recorded = props.get("e3grasp.config")
    if recorded is None:
        raise OnnxBackendError(f"{path} has no e3grasp.config metadata: export it with model/onnx_export.py")
    expected = _graph_config(net.config.to_dict())
    got = _graph_config(json.loads(recorded))
    if got != expected:
        diff = sorted(k for k in expected if got.get(k) != expected.get(k))
        raise OnnxBackendError(f"{path} was exported for another config (differs in: {', '.join(diff)})")


class _OrtRotationHeatmapHead:
    """Callable with the torch ``RotationHeatmapHead`` interface: (N, C, s, s) → rotation, refine."""

    def __init__(self, session: Any) -> None:
        self.session = session

    def __call__(self, regions: torch.Tensor) -> dict[str, torch.Tensor]:
        if regions.shape[0] == 0:
            raise OnnxBackendError("regional head called with zero regions")
        x = regions.detach().float().contiguous().cpu().numpy()
        rotation, refine = self.session.run(list(REGIONAL_OUTPUTS), {REGIONAL_INPUT: x})
        return {"rotation": torch.from_numpy(rotation), "refine": torch.from_numpy(refine)}


class OnnxE3GNet(nn.Module):
    """E3GNet with its dense network (and optionally its regional head) run by onnxruntime.

    Args:
        net: the reparameterised torch E3GNet the graphs were exported from (its parameters stay for
            introspection and for the torch parts; the dense weights are not used).
        dense_path: the dense graph (``e3gnet_dense.onnx``).
        regional_path: the regional-head graph, or None to keep the regional head in torch.
        threads: onnxruntime intra-op threads (default: torch's current setting).

    Raises:
        OnnxBackendError: a graph is missing, unreadable or exported from another config.
    """

    def __init__(self, net: E3GNet, dense_path: Path, regional_path: Path | None = None, threads: int | None = None
                 ) -> None:  # fmt: skip
        super().__init__()
        self.net = net.eval()
        self.config = net.config
        threads = threads or torch.get_num_threads()
        for path in (dense_path, regional_path):
            if path is not None and not Path(path).is_file():
                raise OnnxBackendError(f"ONNX graph {path} does not exist")
        self.dense_session = _session(Path(dense_path), threads)
        _check_metadata(self.dense_session, Path(dense_path), net)
        head: Any = net.regional_head
        if regional_path is not None:
            session = _session(Path(regional_path), threads)
            _check_metadata(session, Path(regional_path), net)
            head = _OrtRotationHeatmapHead(session)
        self.regional_head = head  # assigned once: nn.Module refuses to replace a child module by a callable

    def recorded_model_ids(self) -> set[str | None]:
        """The ``e3grasp.model_id`` each loaded graph records (its export's detector model id)."""
        sessions = [self.dense_session]
        if isinstance(self.regional_head, _OrtRotationHeatmapHead):
            sessions.append(self.regional_head.session)
        return {session.get_modelmeta().custom_metadata_map.get("e3grasp.model_id") for session in sessions}

    # E3GNet's composition, reused as is: it only touches the attributes defined on this class.
    forward = E3GNet.forward
    propose_centers = E3GNet.propose_centers
    forward_regions = E3GNet.forward_regions

    def forward_dense(self, x: torch.Tensor) -> dict[str, torch.Tensor]:
        """(B, 6, H, W) → dense head outputs + ``features``, as ``E3GNet.forward_dense`` (in ORT)."""
        cfg = self.config.input
        if tuple(x.shape[1:]) != (6, cfg.height, cfg.width):
            raise OnnxBackendError(f"dense graph input must be (B, 6, {cfg.height}, {cfg.width}), got {tuple(x.shape)}")
        feed = {DENSE_INPUT: x.detach().float().contiguous().cpu().numpy()}
        outputs = self.dense_session.run(list(DENSE_OUTPUTS), feed)
        return {name: torch.from_numpy(np.ascontiguousarray(v)) for name, v in zip(DENSE_OUTPUTS, outputs, strict=True)}

    @property
    def is_reparameterized(self) -> bool:
        return True

    def reparameterize(self) -> OnnxE3GNet:
        return self


def _export_into(detector: GraspDetector, folder: Path, regional_head: bool) -> None:
    """Export the detector's graphs into ``folder``, atomically: a concurrent start never reads half a file."""
    try:
        folder.mkdir(parents=True, exist_ok=True)
        staging = Path(tempfile.mkdtemp(prefix=".export-", dir=folder))
    except OSError as err:
        message = f"{folder} has no ONNX graphs of {detector.model_id} and is not writable for an export"
        raise OnnxBackendError(message) from err
    try:
        exported = export_onnx(detector.model, staging, model_id=detector.model_id, regional_head=regional_head)
        for path in (exported.dense, exported.regional, exported.directory / MANIFEST_FILE):
            if path is not None:
                os.replace(path, folder / path.name)  # rename within one folder: atomic
    except OnnxExportError as err:
        raise OnnxBackendError(str(err)) from err
    finally:
        shutil.rmtree(staging, ignore_errors=True)


def use_onnx_backend(
    detector: GraspDetector,
    onnx_dir: str | Path | None = None,
    *,
    regional_head: bool = True,
    threads: int | None = None,
) -> GraspDetector:
    """Switch a CPU detector to onnxruntime in place (and return it).

    Graphs are read from ``onnx_dir`` when it holds this model's (their recorded model id, which carries the
    weights' hash, is the detector's); otherwise the detector's network is exported there first (to a fresh
    temporary folder when ``onnx_dir`` is None), so ``onnx_dir`` works as a cache. Either way the graphs'
    recorded config must match the detector's. Sets torch's intra-op threads to 1 (the torch ops left are
    small; a second torch thread only spins against onnxruntime's).

    Raises:
        OnnxBackendError: not a CPU detector, export failed, or the graphs do not fit the model.
    """
    if detector.device.type != "cpu":
        raise OnnxBackendError(f"the onnx backend runs on the CPU; this detector is on {detector.device}")
    if isinstance(detector.model, OnnxE3GNet):
        return detector
    folder = Path(onnx_dir) if onnx_dir is not None else Path(tempfile.mkdtemp(prefix="e3grasp-onnx-"))
    dense, regional = folder / DENSE_FILE, folder / REGIONAL_FILE
    wanted = [dense, regional] if regional_head else [dense]
    net = detector.model
    model = None
    if all(path.is_file() for path in wanted):
        model = OnnxE3GNet(net, dense, regional if regional_head else None, threads=threads)
        # The model id carries the weights' hash: graphs of other weights with the same config are stale.
        if model.recorded_model_ids() != {detector.model_id}:
            model = None
    if model is None:
        _export_into(detector, folder, regional_head)
        model = OnnxE3GNet(net, dense, regional if regional_head else None, threads=threads)
    detector.model = model
    # The torch ops left between the graphs (centre proposal, region sampling, decoding) are small, and torch's
    # idle OpenMP workers spin on the cores onnxruntime's workers need: one torch thread took the 320x180 total
    # from 23.0 to 19.6 ms on a 2-core CPU. Process-wide, as torch's setting is.
    torch.set_num_threads(1)
    detector.model_id = f"{detector.model_id}+onnx"
    detector.card = {**detector.card, "backend": "onnxruntime", "onnx_dir": str(folder)}
    return detector
