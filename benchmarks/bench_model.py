"""``e3grasp bench model``: per-stage detector latency and GMACs, printed as one JSON object.

Protocol (DESIGN §6): a 1280×720 frame resized to the network input (default 640×360), batch 1 and
batch N, ``--threads`` torch threads (default 2), median of ``--runs`` runs after ``--warmup`` runs.

``--device cuda`` runs the network on a GPU (the pre- and post-processing stay on the CPU, as in
``serve --device cuda``); its timings wait for the GPU (``torch.cuda.synchronize``) before they stop.
``--precision auto|fp32|bf16|int8`` selects the dense pass's precision (``model/precision.py``; auto, the
default as in ``serve``, is bf16 on CPUs with native bf16, else fp32; the JSON names the one that ran).
``--sweep`` prints the cost table of the model card in one JSON object: total p50 against the input
size and the number of regions, throughput against the batch size, peak RSS, the cold start of
``e3grasp serve`` to ``/readyz``, and, with ``--ap-data``, AP at each input size and number of regions.
``--ab`` times the replaced per-candidate post-processing and FPS loops against the batched ones,
interleaved in the same process, on the benchmark frame (issue 13's A/B).
"""

from __future__ import annotations

import argparse
import contextlib
import json
import platform
import resource
import statistics
import sys
import tempfile
import time
from typing import Any

import torch
from torch import nn

from benchmarks.frames import tabletop_frame
from model.decode import decode_grasps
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
    # Hooks need the module-by-module pass, not the frozen graph (model/frozen_dense.py).
    eager = model.eager_dense() if hasattr(model, "eager_dense") else contextlib.nullcontext()
    with torch.inference_mode(), eager:
        model.forward_dense(x)
    for h in handles:
        h.remove()
    return total


def _ran_as(detector: GraspDetector) -> str:
    """The precision the detector runs (``auto`` resolved): model.precision records it in the card."""
    return str(detector.card.get("precision", "fp32"))


def percentile(values: list[float], q: float) -> float:
    ordered = sorted(values)
    return ordered[min(len(ordered) - 1, int(round(q / 100 * (len(ordered) - 1))))]


def parse_size(text: str) -> tuple[int, int]:
    """``"640x360"`` → (640, 360)."""
    width, height = (int(v) for v in text.lower().split("x"))
    return width, height


def build_detector(args: argparse.Namespace, size: str | None = None, regions: int | None = None) -> GraspDetector:
    """The benchmarked detector: weights or random init, input size, precision and region count."""
    from model.precision import apply_precision

    width, height = parse_size(size or args.size)
    device = getattr(args, "device", "cpu")
    regions = regions or getattr(args, "regions", None)
    if args.weights:
        detector = GraspDetector.from_weights(args.weights, device, (width, height), regions=regions)
    else:
        detector = GraspDetector.random_init(args.variant, device=device, input_size=(width, height), regions=regions)
    return apply_precision(
        detector,
        getattr(args, "precision", "auto"),
        cache_dir=getattr(args, "precision_cache", None),
        data_root=getattr(args, "calibration_data", None),
    )


def run(args: argparse.Namespace, detector: GraspDetector | None = None) -> dict[str, Any]:
    torch.set_num_threads(args.threads)
    width, height = parse_size(args.size)
    detector = detector or build_detector(args)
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
    ).to(detector.device)
    # A GPU runs asynchronously: the dense pass's time is only known once it has finished.
    synchronize = torch.cuda.synchronize if detector.device.type == "cuda" else (lambda: None)
    for _ in range(args.runs):
        results = detector.detect_batch(frames)
        t = results[0].timings_ms
        for name in stages:
            stages[name].append(t[name] if name != "postprocess" else sum(r.timings_ms["postprocess"] for r in results))
        stages["total"][-1] = t["preprocess"] * len(results) + t["network"] + stages["postprocess"][-1]
        synchronize()
        t0 = time.perf_counter()
        with torch.inference_mode():
            detector.model.forward_dense(x)
        synchronize()
        dense_only.append((time.perf_counter() - t0) * 1000)
    # The torch network the graphs come from: onnxruntime's stand-in runs no torch convs for the hooks to see.
    macs = count_macs(getattr(detector.model, "net", detector.model), x[:1])
    out: dict[str, Any] = {
        "benchmark": "model",
        "backend": detector.card.get("backend", "torch"),
        "model_id": detector.model_id,
        "variant": detector.config.encoder.variant,
        "reparameterized": detector.model.is_reparameterized,
        "input_size": [width, height],
        "source_frame": [1280, 720],
        "batch": args.batch,
        "precision": _ran_as(detector),
        "regions": detector.config.region.inference_regions,
        "threads": args.threads,
        "runs": args.runs,
        "gmacs_per_frame": round(macs / 1e9, 3),
        "params_m": round(sum(p.numel() for p in detector.model.parameters()) / 1e6, 3),
        "dense_network_ms_p50": round(statistics.median(dense_only), 2),
        "torch_version": torch.__version__,
        "cpu": platform.processor() or platform.machine(),
        "device": str(detector.device),
    }
    if detector.device.type == "cuda":
        out["gpu"] = torch.cuda.get_device_name(detector.device)
    for name, values in stages.items():
        key = "network" if name == "network" else name
        out[f"{key}_ms_p50"] = round(statistics.median(values), 2)
        out[f"{key}_ms_p90"] = round(percentile(values, 90), 2)
    out["per_frame_total_ms_p50"] = round(out["total_ms_p50"] / args.batch, 2)
    out["frames_per_s"] = round(1000.0 * args.batch / out["total_ms_p50"], 1)
    out["post_share_of_total"] = round(out["postprocess_ms_p50"] / out["total_ms_p50"], 3)
    out["total_over_dense"] = round(out["total_ms_p50"] / (out["dense_network_ms_p50"] * args.batch), 2)
    out["peak_rss_mb"] = peak_rss_mb()
    return out


def peak_rss_mb() -> float:
    """This process's peak resident set size so far (MB)."""
    return round(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024, 1)


def cold_start(args: argparse.Namespace, timeout_s: float = 120.0) -> dict[str, Any]:
    """Seconds from starting ``e3grasp serve`` to ``/readyz`` answering 200, and the server's peak RSS.

    Two starts on a fresh cache folder (``E3GRASP_CACHE_DIR``): the first exports whatever the precision
    runs from a cache (``auto``'s onnxruntime graphs), the second finds it there, as every later start does.
    """
    from benchmarks.bench_service import LoopbackProcess

    argv = ["e3grasp.cli", "serve", "--host", "127.0.0.1", "--num-threads", str(args.threads)]
    argv += ["--log-level", "warning", "--precision", getattr(args, "precision", "auto")]
    argv += ["--weights", args.weights] if args.weights else ["--random-init", "--variant", args.variant]
    argv += ["--input-size", args.size, "--device", getattr(args, "device", "cpu")]
    starts = []
    with tempfile.TemporaryDirectory(prefix="e3grasp-cold-") as cache:
        for _ in range(2):
            t0 = time.perf_counter()
            server = LoopbackProcess(argv, env={"E3GRASP_CACHE_DIR": cache})
            try:
                server.wait_ready(timeout_s)
                ready_s = time.perf_counter() - t0
                status = open(f"/proc/{server.proc.pid}/status").read() if platform.system() == "Linux" else ""
                hwm = [line for line in status.splitlines() if line.startswith("VmHWM:")]
                rss = round(int(hwm[0].split()[1]) / 1024, 1) if hwm else None
            finally:
                server.stop()
            starts.append((round(ready_s, 2), rss))
    return {
        "serve_to_ready_s": starts[1][0],
        "first_start_empty_cache_s": starts[0][0],
        "server_peak_rss_mb": starts[1][1],
    }


def average_precision(args: argparse.Namespace, detector: GraspDetector) -> dict[str, Any]:
    """AP (×100) of ``detector`` on the ``--ap-split`` scenes of ``--ap-data`` (training/evaluate.py)."""
    from training.dataset import GraspNetLayout
    from training.evaluate import evaluate_method

    layout = GraspNetLayout(args.ap_data)
    scenes = layout.scene_ids(args.ap_split)[: args.ap_scenes]
    summary = evaluate_method(layout, detector, scenes, args.ap_views).to_dict()
    return {
        "AP": summary.get("AP"),
        "AP0.8": summary.get("AP0.8"),
        "AP0.4": summary.get("AP0.4"),
        "scenes": len(scenes),
        "views_per_scene": args.ap_views,
        "split": args.ap_split,
    }


def sweep(args: argparse.Namespace) -> dict[str, Any]:
    """The model card's cost table (see the module docstring)."""
    base = vars(args).copy()
    from model.precision import resolve_precision

    precision = resolve_precision(args.precision, getattr(args, "device", "cpu"))
    table: dict[str, Any] = {"benchmark": "model-sweep", "precision": precision, "threads": args.threads}

    def one(**changes: Any) -> dict[str, Any]:
        ns = argparse.Namespace(**{**base, **changes})
        detector = build_detector(ns, regions=changes.get("regions"))
        result = run(ns, detector)
        keep = ("total_ms_p50", "total_ms_p90", "dense_network_ms_p50", "network_ms_p50", "postprocess_ms_p50")
        row = {k: result[k] for k in keep} | {"frames_per_s": result["frames_per_s"], "model_id": detector.model_id}
        if changes.get("ap") and args.ap_data:
            row["ap"] = average_precision(ns, detector)
        return row

    table["by_input_size"] = {size: one(size=size, ap=True) for size in args.sweep_sizes.split(",")}
    table["by_regions"] = {str(r): one(regions=int(r), ap=True) for r in args.sweep_regions.split(",")}
    table["by_batch"] = {str(b): one(batch=int(b)) for b in args.sweep_batches.split(",")}
    table["peak_rss_mb"] = peak_rss_mb()
    table["cold_start"] = cold_start(args)
    table["torch_version"] = torch.__version__
    return table


def ab(args: argparse.Namespace) -> dict[str, Any]:
    """Replaced loops vs batched code vs compiled loops, interleaved: post-processing and FPS.

    ``post_loop``: the per-candidate collision check and loop NMS; ``post_numpy``: the batched numpy passes;
    ``post_native``: the compiled kernels of :mod:`model.native` (the collision check and NMS in one pass,
    the sensor re-check).
    """
    import functools

    import numpy as np

    from benchmarks.reference_postprocess import grasp_collisions_loop, grasp_nms_loop
    from model import native
    from model import postprocess as pp
    from model import region_feature_propagation as rfp
    from model import sensor_check as sc
    from model.gripper import grasp_collisions, ranked_collisions_nms
    from model.preprocess import collate, prepare_frame
    from model.region_feature_propagation import _farthest_point_sample_loop, farthest_point_sample
    from model.types import CameraIntrinsics, DetectOptions

    torch.set_num_threads(args.threads)
    detector = build_detector(args)
    rgb, depth, k = tabletop_frame(1280, 720)
    prep = prepare_frame(FrameRequest(rgb, depth, k, 0.001), detector.config.input)
    batch = collate([prep], detector.device)
    with torch.inference_mode():
        outputs = detector.model(batch["rgb"], batch["depth"], batch["intrinsics"])
        candidates = decode_grasps(outputs, batch["intrinsics"].cpu(), detector.config)[0]
        x = build_input(batch["rgb"], batch["depth"], batch["intrinsics"], detector.config.input)
        dense = detector.model.forward_dense(x)
    cfg = detector.config.input
    sensor = sc.SensorDepth(depth, 0.001, CameraIntrinsics.from_any(k), cfg.min_depth, cfg.max_depth)

    def post() -> None:
        pp.postprocess(candidates, prep.cloud_depth_m, prep.cloud_intrinsics, prep.source_intrinsics,
                       DetectOptions(), detector.gripper, detector.config.gripper.width_margin,
                       sensor=sensor)  # fmt: skip

    def propose() -> None:
        with torch.inference_mode():
            detector.model.propose_centers(dense, batch["depth"], batch["intrinsics"])

    def post_patches(collisions: Any, nms: Any, sensor: Any, one_pass: Any = None) -> list[tuple[Any, str, Any]]:
        """The post-processing functions one variant runs, as (module, name, function) patches; without
        ``one_pass`` (the compiled check-and-NMS pass) the check and the NMS run as two steps."""
        two_steps = one_pass or (lambda *_: None)
        return [(pp, "grasp_collisions", collisions), (pp, "grasp_nms", nms), (sc, "sensor_collisions", sensor),
                (pp, "ranked_collisions_nms", two_steps)]  # fmt: skip

    numpy_collisions = functools.partial(grasp_collisions, use_native=False)
    numpy_sensor = functools.partial(sc.sensor_collisions, use_native=False)
    variants = {
        "post_loop": (post, post_patches(grasp_collisions_loop, grasp_nms_loop, numpy_sensor)),
        "post_numpy": (post, post_patches(numpy_collisions, pp.grasp_nms, numpy_sensor)),
        "post_native": (
            post,
            post_patches(grasp_collisions, pp.grasp_nms, sc.sensor_collisions, ranked_collisions_nms),
        ),
        "propose_loop": (propose, [(rfp, "farthest_point_sample", _farthest_point_sample_loop)]),
        "propose_batched": (propose, [(rfp, "farthest_point_sample", farthest_point_sample)]),
    }
    originals = [(pp, "grasp_collisions"), (pp, "grasp_nms"), (sc, "sensor_collisions"), (rfp, "farthest_point_sample"),
                 (pp, "ranked_collisions_nms")]  # fmt: skip
    saved = {(m, name): getattr(m, name) for m, name in originals}
    times: dict[str, list[float]] = {name: [] for name in variants}
    try:
        for _ in range(args.warmup + args.runs):
            for name, (fn, patches) in variants.items():
                for module, attr, value in patches:
                    setattr(module, attr, value)
                t0 = time.perf_counter()
                fn()
                times[name].append((time.perf_counter() - t0) * 1000)
    finally:
        for (module, attr), value in saved.items():
            setattr(module, attr, value)
    p50 = {name: round(float(np.median(v[args.warmup :])), 3) for name, v in times.items()}
    return {
        "benchmark": "model-ab",
        "input_size": list(parse_size(args.size)),
        "candidates": len(candidates),
        "threads": args.threads,
        "runs": args.runs,
        "ms_p50": p50,
        "native_kernels": native.available(),
        "post_speedup": round(p50["post_loop"] / p50["post_native"], 2),
        "post_native_over_numpy": round(p50["post_numpy"] / p50["post_native"], 2),
        "propose_speedup": round(p50["propose_loop"] / p50["propose_batched"], 2),
    }


def add_common_args(p: argparse.ArgumentParser) -> None:
    """The options every model benchmark (torch, onnx) shares."""
    p.add_argument("--variant", default="s0")
    p.add_argument("--weights", default=None, help="weights file (default: random-init of --variant)")
    p.add_argument("--size", default="640x360", help="network input WxH")
    p.add_argument("--batch", type=int, default=1)
    p.add_argument("--threads", type=int, default=2)
    p.add_argument("--runs", type=int, default=30)
    p.add_argument("--warmup", type=int, default=5)


def build_parser() -> argparse.ArgumentParser:
    """The ``e3grasp bench model`` flags."""
    from model.precision import PRECISIONS

    p = argparse.ArgumentParser(prog="e3grasp bench model", description=__doc__)
    add_common_args(p)
    p.add_argument("--json", action="store_true", help="print JSON (the only output format)")
    p.add_argument("--device", type=_device, default="cpu", help="where the network runs: cpu or cuda[:N]")
    p.add_argument("--backend", choices=("torch", "onnx"), default="torch",
                   help="onnx: onnxruntime vs torch side by side (benchmarks/bench_onnx.py)")  # fmt: skip
    p.add_argument("--onnx-dir", default=None, help="with --backend onnx: reuse (or write) the exported graphs here")
    p.add_argument(
        "--precision",
        choices=PRECISIONS,
        default="auto",
        help="dense-pass precision (model/precision.py; auto: bf16 on CPUs with native bf16, else fp32)",
    )
    p.add_argument("--precision-cache", default=None, help="int8: folder that caches the quantised graph")
    p.add_argument("--calibration-data", default=None, help="int8: dataset root whose train split calibrates")
    p.add_argument("--regions", type=int, default=None, help="region centres per frame (default: the model's)")
    p.add_argument("--sweep", action="store_true", help="print the model card's cost table instead")
    p.add_argument("--sweep-sizes", default="320x180,480x270,640x360")
    p.add_argument("--sweep-regions", default="32,64,128")
    p.add_argument("--sweep-batches", default="1,2,4,8")
    p.add_argument("--ap-data", default=None, help="with --sweep: dataset root for AP by input size and regions")
    p.add_argument("--ap-split", default="seen")
    p.add_argument("--ap-scenes", type=int, default=20)
    p.add_argument("--ap-views", type=int, default=2)
    p.add_argument("--cold-start", action="store_true", help="also time e3grasp serve to /readyz")
    p.add_argument("--ab", action="store_true", help="replaced loops vs batched code, interleaved")
    return p


def _device(text: str) -> str:
    """argparse type of ``--device``: ``cpu``, ``cuda`` or ``cuda:N``."""
    if text not in ("cpu", "cuda") and not (text.startswith("cuda:") and text[5:].isdigit()):
        raise argparse.ArgumentTypeError(f"expected cpu, cuda or cuda:N, got {text!r}")
    return text


def main(argv: list[str] | None = None) -> int:
    from model.precision import PrecisionError
    from model.weights import WeightsError

    args = build_parser().parse_args(argv)
    if args.backend == "onnx":
        from benchmarks.bench_onnx import main as bench_onnx_main

        return bench_onnx_main(argv)
    try:
        if args.sweep:
            out = sweep(args)
        elif args.ab:
            out = ab(args)
        else:
            out = run(args)
            if args.cold_start:
                out["cold_start"] = cold_start(args)
    except (WeightsError, PrecisionError) as err:  # e.g. --device cuda without a GPU, bf16 without support
        print(f"e3grasp bench model: {err}", file=sys.stderr)
        return 2
    print(json.dumps(out, indent=2))
    return 0
