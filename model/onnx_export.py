"""Export E3GNet to ONNX: the dense network (encoder → FPN → global heads) and the regional head.

The dense part is where the compute is (≈ 95 % of the MACs) and is a plain conv graph, so it exports
as one static-size, dynamic-batch ONNX graph. Region Feature Propagation (peak picking, farthest point
sampling, ``grid_sample``) stays in torch: it is data-dependent and cheap. The regional head (two FC
layers) exports as a second graph with a dynamic number of regions. ``model/onnx_backend.py`` runs
both with onnxruntime and the rest in torch.

Each graph carries the architecture config and model id in its ONNX metadata, so a backend refuses a
graph exported from another architecture or input size with a clear message. Exporter: torch's
``torch.export``-based ONNX exporter (``dynamo=True``, needs ``onnxscript``); the graph is saved as one
self-contained file (weights inline, no external-data side file).

Command line (``python -m model.onnx_export``; ``e3grasp export --format onnx`` delegates here)::

    python -m model.onnx_export --out build/onnx [--weights W | --random-init --variant tiny --input-size 160x96]
"""

from __future__ import annotations

import argparse
import copy
import json
import sys
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import nn

from model.e3gnet import E3GNet
from model.preprocess import build_input

DENSE_FILE = "e3gnet_dense.onnx"
REGIONAL_FILE = "e3gnet_regional_head.onnx"
MANIFEST_FILE = "manifest.json"
DENSE_INPUT = "x"
# Output order of the dense graph; names match ``E3GNet.forward_dense``'s dict keys.
DENSE_OUTPUTS = ("heatmap", "theta_logits", "theta_offset", "width", "depth_offset", "features")
REGIONAL_INPUT = "regions"
REGIONAL_OUTPUTS = ("rotation", "refine")
DEFAULT_OPSET = 18
MAX_EXPORT_BATCH = 64


class OnnxExportError(RuntimeError):
    """The network could not be exported (or the exported files are unusable)."""


class _DenseGraph(nn.Module):
    """``forward_dense`` with a tuple output in :data:`DENSE_OUTPUTS` order (ONNX needs fixed outputs)."""

    def __init__(self, net: E3GNet) -> None:
        super().__init__()
        self.net = net

    def forward(self, x: torch.Tensor) -> tuple[torch.Tensor, ...]:
        out = self.net.forward_dense(x)
        return tuple(out[name] for name in DENSE_OUTPUTS)


class _RegionalGraph(nn.Module):
    """The regional head with a tuple output in :data:`REGIONAL_OUTPUTS` order."""

    def __init__(self, net: E3GNet) -> None:
        super().__init__()
        self.head = net.regional_head

    def forward(self, regions: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        out = self.head(regions)
        return out["rotation"], out["refine"]


@dataclass(frozen=True)
class ExportedModel:
    """Paths and metadata of one export (what :func:`export_onnx` wrote).

    Attributes:
        directory: the output folder.
        dense: the dense graph file.
        regional: the regional-head graph file (None when not exported).
        metadata: the manifest (model id, config, input size, opset, outputs).
    """

    directory: Path
    dense: Path
    regional: Path | None
    metadata: dict[str, Any]


def graph_metadata(net: E3GNet, model_id: str) -> dict[str, str]:
    """The ONNX ``metadata_props`` written into both graphs (strings only, as ONNX requires)."""
    cfg = net.config
    return {
        "e3grasp.model_id": model_id,
        "e3grasp.config": json.dumps(cfg.to_dict(), sort_keys=True),
        "e3grasp.input_size": f"{cfg.input.width}x{cfg.input.height}",
    }


def _prepare(net: E3GNet) -> E3GNet:
    if not net.is_reparameterized:
        raise OnnxExportError("export needs the reparameterised network: call net.reparameterize() first")
    # Eval mode so BatchNorm (FPN/heads) exports as inference arithmetic; contiguous weights so the
    # graph does not carry channels_last transposes the runtime would have to undo. The export traces the
    # eager dense pass, not a frozen TorchScript graph of it (model/frozen_dense.py).
    return net.eval().to(memory_format=torch.contiguous_format).thaw_dense()


def _export(module: nn.Module, example: torch.Tensor, dim_name: str, input_name: str,
            output_names: Sequence[str], path: Path, opset: int, metadata: dict[str, str]) -> None:  # fmt: skip
    import onnx

    # An example batch of 2: torch.export specialises a size-1 dimension to a constant.
    dims = ({0: torch.export.Dim(dim_name, min=1, max=1 << 16)},)
    try:
        program = torch.onnx.export(
            module.eval(),
            (example,),
            dynamo=True,
            opset_version=opset,
            input_names=[input_name],
            output_names=list(output_names),
            dynamic_shapes=dims,
            optimize=True,
            verbose=False,
        )
    except Exception as err:  # the exporter raises many types; one clear error for callers
        raise OnnxExportError(f"torch.onnx.export failed for {type(module).__name__}: {err}") from err
    if program is None:
        raise OnnxExportError("torch.onnx.export returned no program")
    proto = program.model_proto
    for key, value in metadata.items():
        entry = proto.metadata_props.add()
        entry.key, entry.value = key, value
    onnx.checker.check_model(proto)
    path.parent.mkdir(parents=True, exist_ok=True)
    onnx.save_model(proto, str(path))


def export_onnx(
    net: E3GNet,
    out_dir: str | Path,
    *,
    model_id: str = "e3gnet",
    opset: int = DEFAULT_OPSET,
    regional_head: bool = True,
) -> ExportedModel:
    """Export the dense network (and the regional head) of a reparameterised E3GNet.

    The dense graph takes ``x`` (B, 6, H, W) float32 — the 6-channel input of
    ``model.preprocess.build_input`` at the config's input size — and returns :data:`DENSE_OUTPUTS`.
    The regional graph takes ``regions`` (N, D + 2, s, s) and returns ``rotation`` (N, A) and
    ``refine`` (N, A, 5).

    Args:
        net: reparameterised E3GNet (left untouched: a CPU copy is exported).
        out_dir: folder to write ``e3gnet_dense.onnx``, ``e3gnet_regional_head.onnx`` and ``manifest.json``.
        model_id: recorded in the metadata (the detector's ``model_id``).
        opset: ONNX opset.
        regional_head: also export the regional head.

    Returns:
        :class:`ExportedModel` with the written paths.

    Raises:
        OnnxExportError: the network is not reparameterised or the exporter failed.
    """
    out = Path(out_dir)
    net = _prepare(copy.deepcopy(net).cpu())  # a copy: the caller's net keeps its device and memory format
    cfg = net.config
    meta = graph_metadata(net, model_id)
    h, w = cfg.input.height, cfg.input.width
    with torch.no_grad():
        _export(_DenseGraph(net), torch.rand(2, 6, h, w), "batch", DENSE_INPUT, DENSE_OUTPUTS,
                out / DENSE_FILE, opset, meta)  # fmt: skip
        regional = None
        if regional_head:
            s = cfg.region.grid_size
            example = torch.rand(2, cfg.head.fpn_channels + 2, s, s)
            regional = out / REGIONAL_FILE
            _export(_RegionalGraph(net), example, "regions", REGIONAL_INPUT, REGIONAL_OUTPUTS, regional, opset, meta)
    manifest = {
        "model_id": model_id,
        "opset": opset,
        "input_size": [w, h],
        "dense": {"file": DENSE_FILE, "input": DENSE_INPUT, "outputs": list(DENSE_OUTPUTS)},
        "regional_head": {"file": REGIONAL_FILE, "input": REGIONAL_INPUT, "outputs": list(REGIONAL_OUTPUTS)}
        if regional_head
        else None,
        "torch_version": torch.__version__,
        "config": cfg.to_dict(),
    }
    (out / MANIFEST_FILE).write_text(json.dumps(manifest, indent=2) + "\n")
    return ExportedModel(out, out / DENSE_FILE, regional, manifest)


def _example_input(batch: int, cfg: Any, gen: torch.Generator) -> torch.Tensor:
    """A 6-channel input as the detector builds it: random RGB, depth 0.4-0.8 m with a band of holes.

    Realistic ranges matter: on uniform noise in [-1, 1] a random-init net's activations grow to ~100,
    where float32 itself (torch vs a float64 reference) already differs by ~5e-4.
    """
    h, w = cfg.input.height, cfg.input.width
    rgb = torch.rand(batch, 3, h, w, generator=gen)
    depth = 0.4 + 0.4 * torch.rand(batch, 1, h, w, generator=gen)
    depth[..., : max(1, h // 10), :] = 0.0
    k = torch.tensor([[0.9 * w, 0.9 * w, w / 2, h / 2]] * batch)
    return build_input(rgb, depth, k, cfg.input)


def compare_with_torch(net: E3GNet, exported: ExportedModel, batch_sizes: Sequence[int] = (1, 2), seed: int = 0
                       ) -> dict[str, dict[str, float]]:  # fmt: skip
    """onnxruntime vs torch per output, over random detector-like frames of each batch size.

    Returns:
        ``{output_name: {"max_abs_diff": ..., "max_abs_value": ...}}`` for every dense (and regional)
        output; ``max_abs_value`` is the torch output's scale, to judge float32 noise on large maps.
    """
    import onnxruntime as ort

    gen = torch.Generator().manual_seed(seed)
    cfg = net.config
    stats: dict[str, dict[str, float]] = {}
    sessions = [(exported.dense, DENSE_INPUT, DENSE_OUTPUTS)]
    if exported.regional is not None:
        sessions.append((exported.regional, REGIONAL_INPUT, REGIONAL_OUTPUTS))
    for path, input_name, names in sessions:
        session = ort.InferenceSession(str(path), providers=["CPUExecutionProvider"])
        for b in batch_sizes:
            if input_name == DENSE_INPUT:
                x = _example_input(b, cfg, gen)
                with torch.inference_mode():
                    ref = net.forward_dense(x)
            else:
                s = cfg.region.grid_size
                x = torch.randn(b * cfg.region.num_regions, cfg.head.fpn_channels + 2, s, s, generator=gen)
                with torch.inference_mode():
                    ref = net.regional_head(x)
            got = session.run(list(names), {input_name: x.numpy()})
            for name, value in zip(names, got, strict=True):
                entry = stats.setdefault(name, {"max_abs_diff": 0.0, "max_abs_value": 0.0})
                entry["max_abs_diff"] = max(entry["max_abs_diff"], float(np.abs(value - ref[name].numpy()).max()))
                entry["max_abs_value"] = max(entry["max_abs_value"], float(ref[name].abs().max()))
    return stats


def main(argv: Sequence[str] | None = None) -> int:
    """``python -m model.onnx_export`` / ``e3grasp export --format onnx``; prints the manifest as JSON."""
    p = argparse.ArgumentParser(prog="e3grasp export --format onnx", description="Export E3GNet to ONNX.")
    p.add_argument("--out", required=True, help="output folder")
    p.add_argument("--weights", default=None, help="safetensors weights (default: the bundled ones)")
    p.add_argument("--random-init", action="store_true", help="export an untrained seeded network")
    p.add_argument("--variant", default="s0", help="variant for --random-init")
    p.add_argument("--input-size", default=None, help="network input WIDTHxHEIGHT (default: the model's)")
    p.add_argument("--opset", type=int, default=DEFAULT_OPSET)
    p.add_argument("--no-regional-head", action="store_true", help="export only the dense network")
    p.add_argument("--check", action="store_true", help="compare onnxruntime with torch and print the diffs")
    args = p.parse_args(list(argv or []))

    from model.detector import GraspDetector
    from model.weights import WeightsError

    size = None
    if args.input_size:
        try:
            w, h = (int(v) for v in args.input_size.lower().split("x"))
        except ValueError:
            p.error(f"--input-size must look like 640x360, got {args.input_size!r}")
        size = (w, h)
    try:
        if args.random_init:
            det = GraspDetector.random_init(args.variant, input_size=size or (640, 360))
        else:
            det = GraspDetector.from_weights(args.weights, input_size=size)
    except (WeightsError, OSError, ValueError) as err:
        sys.stderr.write(f"e3grasp export: cannot load weights: {err}\n")
        return 3
    try:
        exported = export_onnx(
            det.model, args.out, model_id=det.model_id, opset=args.opset, regional_head=not args.no_regional_head
        )
    except OnnxExportError as err:
        sys.stderr.write(f"e3grasp export: {err}\n")
        return 1
    report: dict[str, Any] = {k: v for k, v in exported.metadata.items() if k != "config"}
    report["directory"] = str(exported.directory)
    if args.check:
        report["onnxruntime_vs_torch"] = compare_with_torch(det.model, exported)
    sys.stdout.write(json.dumps(report, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
