"""``e3grasp bench model``: per-stage detector latency and GMACs, printed as one JSON object.

Protocol (DESIGN §6): a 1280×720 frame resized to the network input (default 640×360), batch 1 and
batch N, ``--threads`` torch threads (default 2), median of ``--runs`` runs after ``--warmup`` runs.
"""

from __future__ import annotations

import argparse
import json
import platform
import statistics
import time
from typing import Any

import torch
from torch import nn

from benchmarks.frames import tabletop_frame
from model.detector import GraspDetector
from model.preprocess import build_input
from model.types import FrameRequest


def count_macs(model: nn.Module, x: torch.Tensor) -> int:
    """Multiply-accumulates of the dense network (convs and linears) for input ``x``."""
    total = 0

    def conv_hook(m: nn.Conv2d, _inp: Any, out: torch.Tensor) -> None:
        nonlocal total
        k = m.kernel_size[0] * m.kernel_size[1] * (m.in_channels // m.groups)
        total += out.numel() * k

    def linear_hook(m: nn.Linear, _inp: Any, out: torch.Tensor) -> None:
        nonlocal total
        total += out.numel() * m.in_features

    handles = []
    for m in model.modules():
        if isinstance(m, nn.Conv2d):
            handles.append(m.register_forward_hook(conv_hook))
        elif isinstance(m, nn.Linear):
            handles.append(m.register_forward_hook(linear_hook))
    with torch.inference_mode():
        model.forward_dense(x)
    for h in handles:
        h.remove()
    return total


def percentile(values: list[float], q: float) -> float:
    ordered = sorted(values)
    return ordered[min(len(ordered) - 1, int(round(q / 100 * (len(ordered) - 1))))]


def run(args: argparse.Namespace) -> dict[str, Any]:
    torch.set_num_threads(args.threads)
    width, height = (int(v) for v in args.size.lower().split("x"))
    if args.weights:
        detector = GraspDetector.from_weights(args.weights, input_size=(width, height))
    else:
        detector = GraspDetector.random_init(args.variant, input_size=(width, height))
    rgb, depth, k = tabletop_frame(1280, 720)
    frames = [FrameRequest(rgb, depth, k, 0.001) for _ in range(args.batch)]
    for _ in range(args.warmup):
        detector.detect_batch(frames)
    stages: dict[str, list[float]] = {"preprocess": [], "network": [], "postprocess": [], "total": []}
    dense_only: list[float] = []
    x = build_input(
        torch.rand(args.batch, 3, height, width),
        torch.full((args.batch, 1, height, width), 0.6),
        torch.tensor([[k.fx / 2, k.fy / 2, k.cx / 2, k.cy / 2]] * args.batch),
        detector.config.input,
    )
    for _ in range(args.runs):
        results = detector.detect_batch(frames)
        t = results[0].timings_ms
        for name in stages:
            stages[name].append(t[name] if name != "postprocess" else sum(r.timings_ms["postprocess"] for r in results))
        stages["total"][-1] = t["preprocess"] * len(results) + t["network"] + stages["postprocess"][-1]
        t0 = time.perf_counter()
        with torch.inference_mode():
            detector.model.forward_dense(x)
        dense_only.append((time.perf_counter() - t0) * 1000)
    macs = count_macs(detector.model, x[:1])
    out: dict[str, Any] = {
        "benchmark": "model",
        "backend": "torch",
        "model_id": detector.model_id,
        "variant": detector.config.encoder.variant,
        "reparameterized": detector.model.is_reparameterized,
        "input_size": [width, height],
        "source_frame": [1280, 720],
        "batch": args.batch,
        "threads": args.threads,
        "runs": args.runs,
        "gmacs_per_frame": round(macs / 1e9, 3),
        "params_m": round(sum(p.numel() for p in detector.model.parameters()) / 1e6, 3),
        "dense_network_ms_p50": round(statistics.median(dense_only), 2),
        "torch_version": torch.__version__,
        "cpu": platform.processor() or platform.machine(),
    }
    for name, values in stages.items():
        key = "network" if name == "network" else name
        out[f"{key}_ms_p50"] = round(statistics.median(values), 2)
        out[f"{key}_ms_p90"] = round(percentile(values, 90), 2)
    out["per_frame_total_ms_p50"] = round(out["total_ms_p50"] / args.batch, 2)
    return out


def add_common_args(p: argparse.ArgumentParser) -> None:
    """The options every model benchmark (torch, onnx) shares."""
    p.add_argument("--variant", default="s0")
    p.add_argument("--weights", default=None, help="weights file (default: random-init of --variant)")
    p.add_argument("--size", default="640x360", help="network input WxH")
    p.add_argument("--batch", type=int, default=1)
    p.add_argument("--threads", type=int, default=2)
    p.add_argument("--runs", type=int, default=30)
    p.add_argument("--warmup", type=int, default=5)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="e3grasp bench model", description=__doc__)
    add_common_args(p)
    p.add_argument("--json", action="store_true", help="print JSON (the only output format)")
    p.add_argument("--backend", choices=("torch", "onnx"), default="torch",
                   help="onnx: onnxruntime vs torch side by side (benchmarks/bench_onnx.py)")  # fmt: skip
    p.add_argument("--onnx-dir", default=None, help="with --backend onnx: reuse (or write) the exported graphs here")
    args = p.parse_args(argv)
    if args.backend == "onnx":
        from benchmarks.bench_onnx import main as bench_onnx_main

        return bench_onnx_main(argv)
    print(json.dumps(run(args), indent=2))
    return 0
