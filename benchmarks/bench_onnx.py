"""``e3grasp bench model --backend onnx``: onnxruntime vs torch latency side by side, one JSON object.

Same protocol as ``bench_model`` (DESIGN §6): a 1280×720 frame resized to the network input, batch 1
(or ``--batch``), ``--threads`` intra-op threads for both runtimes, median/p90 of ``--runs`` runs after
``--warmup``. Two numbers per backend: the dense network alone on a fixed 6-channel input, and the
whole detector (pre-process → network incl. regions → post-process). The two runtimes alternate run
by run so that load from other processes on a shared machine hits both alike.
"""

from __future__ import annotations

import argparse
import json
import platform
import statistics
import tempfile
import time
from typing import Any

import torch

from benchmarks.bench_model import add_common_args
from benchmarks.frames import tabletop_frame
from model.detector import GraspDetector
from model.onnx_backend import use_onnx_backend
from model.preprocess import build_input
from model.types import FrameRequest


def _p(values: list[float], q: float) -> float:
    ordered = sorted(values)
    return round(ordered[min(len(ordered) - 1, int(round(q / 100 * (len(ordered) - 1))))], 2)


def _detector(args: argparse.Namespace, size: tuple[int, int]) -> GraspDetector:
    if args.weights:
        return GraspDetector.from_weights(args.weights, input_size=size)
    return GraspDetector.random_init(args.variant, input_size=size)


def run(args: argparse.Namespace) -> dict[str, Any]:
    """Measure both backends; returns the JSON-ready result."""
    torch.set_num_threads(args.threads)
    width, height = (int(v) for v in args.size.lower().split("x"))
    detectors = {"torch": _detector(args, (width, height))}
    t0 = time.perf_counter()
    onnx_dir = args.onnx_dir or tempfile.mkdtemp(prefix="e3grasp-bench-onnx-")
    detectors["onnx"] = use_onnx_backend(_detector(args, (width, height)), onnx_dir, threads=args.threads)
    export_s = time.perf_counter() - t0
    rgb, depth, k = tabletop_frame(1280, 720)
    frames = [FrameRequest(rgb, depth, k, 0.001) for _ in range(args.batch)]
    x = build_input(
        torch.rand(args.batch, 3, height, width),
        torch.full((args.batch, 1, height, width), 0.6),
        torch.tensor([[k.fx * width / 1280, k.fy * height / 720, width / 2, height / 2]] * args.batch),
        detectors["torch"].config.input,
    )
    x_cl = x.contiguous(memory_format=torch.channels_last)  # what the torch detector feeds its net
    dense: dict[str, list[float]] = {name: [] for name in detectors}
    network: dict[str, list[float]] = {name: [] for name in detectors}
    total: dict[str, list[float]] = {name: [] for name in detectors}
    counts: dict[str, int] = {}
    for i in range(args.warmup + args.runs):
        for name, det in detectors.items():
            results = det.detect_batch(frames)
            inp = x_cl if name == "torch" else x
            ts = time.perf_counter()
            with torch.inference_mode():
                det.model.forward_dense(inp)
            dense_ms = (time.perf_counter() - ts) * 1000
            if i < args.warmup:
                continue
            t = results[0].timings_ms
            dense[name].append(dense_ms)
            network[name].append(t["network"])
            total[name].append(t["preprocess"] * len(results) + t["network"] + sum(r.timings_ms["postprocess"]
                                                                                  for r in results))  # fmt: skip
            counts[name] = len(results[0].grasps)
    out: dict[str, Any] = {
        "benchmark": "model-backends",
        "model_id": detectors["torch"].model_id,
        "variant": detectors["torch"].config.encoder.variant,
        "input_size": [width, height],
        "source_frame": [1280, 720],
        "batch": args.batch,
        "threads": args.threads,
        "runs": args.runs,
        "export_and_load_s": round(export_s, 1),
        "backends": {},
        "torch_version": torch.__version__,
        "cpu": platform.processor() or platform.machine(),
    }
    import onnxruntime

    out["onnxruntime_version"] = onnxruntime.__version__
    for name in detectors:
        out["backends"][name] = {
            "dense_network_ms_p50": round(statistics.median(dense[name]), 2),
            "dense_network_ms_p90": _p(dense[name], 90),
            "network_ms_p50": round(statistics.median(network[name]), 2),
            "network_ms_p90": _p(network[name], 90),
            "total_ms_p50": round(statistics.median(total[name]), 2),
            "total_ms_p90": _p(total[name], 90),
            "grasps_last_run": counts.get(name, 0),
        }
    b = out["backends"]
    out["onnx_speedup_dense"] = round(b["torch"]["dense_network_ms_p50"] / b["onnx"]["dense_network_ms_p50"], 2)
    out["onnx_speedup_total"] = round(b["torch"]["total_ms_p50"] / b["onnx"]["total_ms_p50"], 2)
    return out


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="e3grasp bench model --backend onnx", description=__doc__)
    add_common_args(p)
    p.add_argument("--onnx-dir", default=None, help="reuse (or write) the exported graphs here")
    return p


def main(argv: list[str] | None = None) -> int:
    args, _ = build_parser().parse_known_args(argv)  # tolerates bench_model's --backend/--json flags
    print(json.dumps(run(args), indent=2))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
