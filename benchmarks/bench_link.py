"""``e3grasp bench serve --link 100,1000``: compressed frames over slow links (issue 14, item 2).

For one 1280x720 RGB-D frame it measures, per encoding combo (``rgb+depth``: ``raw+raw``, ``raw+png``,
``png+png``, ``jpeg90+png``, ``jpeg75+png``):

* ``codecs``: each payload's bytes, the client's encode time (``e3grasp_client.codecs``) and the
  server's decode time (``service.codecs``), in this process, one part at a time;
* ``frame_encode_ms_p50``: the client's whole-frame encode (``encode_frame``, both parts and checks);
* per link (``loopback`` = no proxy, then each ``--link`` rate through ``benchmarks.link_proxy``) and per
  path (REST raw body, gRPC unary): end-to-end latency p50/p99 as the client sees it, the server's
  decode and inference p50 (from the result's timings) and, through the proxy, the bytes on the wire
  each way per request;
* ``jpeg_effect``: what lossy RGB does to the answer, on every real frame of
  ``../shared/data/real/nvlabs_6dof_graspnet`` at its own 640x480: how far the top-1 grasp moves
  against raw RGB (PNG depth is lossless, so raw depth here), and how many top-1 grasps stay the same
  grasp (within 10 mm and 30 degrees).

The frame is a 2x2 mosaic of 640x360 crops of four real MIT-licensed frames (``../shared/data/real/
nvlabs_6dof_graspnet``; camera noise and texture compress like a real 720p frame, where the synthetic
``benchmarks.frames`` tabletop's flat colours would flatter PNG 100-fold), or that tabletop with added
sensor noise when the real frames are absent (``frame.source`` says which). All cells are measured
round-robin, one call each per round, against one ``e3grasp serve`` with batching off.
"""

from __future__ import annotations

import argparse
import json
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import cv2
import numpy as np
from e3grasp_client import GraspClient, GraspGrpcClient, RetryPolicy
from e3grasp_client._frames import encode_frame
from e3grasp_client._result import DetectResult
from e3grasp_client.codecs import encode_depth_png, encode_jpeg, encode_rgb_png

from benchmarks.bench_service import TOP_K, ServeProcess, _stats
from benchmarks.frames import tabletop_frame
from benchmarks.link_proxy import LinkProxy
from service.codecs import decode_depth, decode_rgb

REAL = Path(__file__).resolve().parents[2] / "shared" / "data" / "real" / "nvlabs_6dof_graspnet"
MOSAIC = ("blue_mug", "cheezit", "mustard", "sugar")
COMBOS: dict[str, dict[str, Any]] = {
    "raw+raw": {},
    "raw+png": {"depth_encoding": "png"},
    "png+png": {"rgb_encoding": "png", "depth_encoding": "png"},
    "jpeg90+png": {"rgb_encoding": "jpeg", "jpeg_quality": 90, "depth_encoding": "png"},
    "jpeg75+png": {"rgb_encoding": "jpeg", "jpeg_quality": 75, "depth_encoding": "png"},
}
PATHS = ("rest_raw", "grpc_unary")
MAX_PIXELS = 4096 * 4096
SAME_GRASP_MM, SAME_GRASP_DEG = 10.0, 30.0

Frame = tuple[np.ndarray, np.ndarray, dict[str, float], float]


def _read(path: Path, flags: int) -> np.ndarray:
    image = cv2.imread(str(path), flags)
    if image is None:
        raise RuntimeError(f"cannot read {path}")
    return image


def link_frame() -> tuple[Frame, str]:
    """(rgb, uint16 depth, intrinsics, depth_scale) at 1280x720, and where it came from."""
    if all((REAL / name / "color.png").is_file() for name in MOSAIC):
        rgbs = [
            cv2.cvtColor(_read(REAL / n / "color.png", cv2.IMREAD_COLOR), cv2.COLOR_BGR2RGB)[60:420] for n in MOSAIC
        ]
        depths = [_read(REAL / n / "depth.png", cv2.IMREAD_UNCHANGED)[60:420] for n in MOSAIC]
        rgb = np.concatenate([np.concatenate(rgbs[:2], 1), np.concatenate(rgbs[2:], 1)], 0)
        depth = np.concatenate([np.concatenate(depths[:2], 1), np.concatenate(depths[2:], 1)], 0)
        k = json.loads((REAL / MOSAIC[0] / "intrinsics.json").read_text())
        intrinsics = {"fx": k["fx"], "fy": k["fy"], "cx": 639.5, "cy": 359.5}
        source = f"2x2 mosaic of 640x360 crops of real frames {REAL.name}/{{{','.join(MOSAIC)}}}"
        return (rgb, depth, intrinsics, float(k["depth_scale"])), source
    rng = np.random.default_rng(0)
    rgb, depth, cam = tabletop_frame(1280, 720)
    rgb = np.clip(rgb + rng.normal(0, 3, rgb.shape), 0, 255).astype(np.uint8)
    depth = np.where(depth > 0, depth + rng.normal(0, 1.5, depth.shape), 0).astype(np.uint16)
    intrinsics = {"fx": cam.fx, "fy": cam.fy, "cx": cam.cx, "cy": cam.cy}
    return (rgb, depth, intrinsics, 0.001), "synthetic tabletop + noise (real frames absent)"


def _median_ms(fn: Callable[[], object], runs: int) -> float:
    times = []
    for _ in range(runs):
        started = time.perf_counter()
        fn()
        times.append((time.perf_counter() - started) * 1000.0)
    return round(float(np.median(times)), 2)


def codec_costs(frame: Frame, runs: int) -> dict[str, Any]:
    """Bytes, client encode ms and server decode ms per payload encoding, and the whole-frame encode."""
    rgb, depth, k, scale = frame
    h, w = depth.shape
    rgb_encoders: dict[str, Callable[[], bytes]] = {
        "png": lambda: encode_rgb_png(rgb),
        "jpeg90": lambda: encode_jpeg(rgb, 90),
        "jpeg75": lambda: encode_jpeg(rgb, 75),
    }
    out: dict[str, Any] = {
        "rgb": {"raw": {"bytes": rgb.nbytes, "encode_ms_p50": 0.0}},
        "depth": {"raw": {"bytes": depth.nbytes, "encode_ms_p50": 0.0}},
    }
    out["rgb"]["raw"]["decode_ms_p50"] = _median_ms(
        lambda: decode_rgb(rgb.data.cast("B"), "raw", h, w, max_pixels=MAX_PIXELS), runs
    )
    out["depth"]["raw"]["decode_ms_p50"] = _median_ms(
        lambda: decode_depth(depth.data.cast("B"), "raw", "uint16", h, w, max_pixels=MAX_PIXELS), runs
    )
    for name, encode in rgb_encoders.items():
        data = encode()
        kind = name.rstrip("0123456789")
        out["rgb"][name] = {
            "bytes": len(data),
            "encode_ms_p50": _median_ms(encode, runs),
            "decode_ms_p50": _median_ms(lambda: decode_rgb(data, kind, h, w, max_pixels=MAX_PIXELS), runs),  # noqa: B023
        }
    data = encode_depth_png(depth)
    out["depth"]["png"] = {
        "bytes": len(data),
        "encode_ms_p50": _median_ms(lambda: encode_depth_png(depth), runs),
        "decode_ms_p50": _median_ms(lambda: decode_depth(data, "png", "", h, w, max_pixels=MAX_PIXELS), runs),
    }
    out["frame_encode_ms_p50"] = {
        combo: _median_ms(lambda: encode_frame(rgb, depth, k, scale, **kwargs), runs)  # noqa: B023
        for combo, kwargs in COMBOS.items()
    }
    return out


def _calls(
    ports: tuple[int, int], frame: Frame, closers: list[Callable[[], None]]
) -> dict[str, Callable[[dict[str, Any]], DetectResult]]:
    """One detect per path against (http_port, grpc_port); each call encodes the frame afresh."""
    rgb, depth, k, scale = frame
    # One retry, as the clients' default policy does, for a keep-alive connection the server closed
    # (uvicorn: after 5 s idle) just as a request started on it; the link blocks below keep every client
    # busier than that, so it only guards the first call of a block.
    retry = RetryPolicy(max_attempts=2)
    rest = GraspClient(f"http://127.0.0.1:{ports[0]}", transport="raw", timeout_s=300, retry=retry)
    grpc_client = GraspGrpcClient(f"127.0.0.1:{ports[1]}", timeout_s=300, retry=retry)
    closers += [rest.close, grpc_client.close]
    return {
        "rest_raw": lambda kwargs: rest.detect(rgb, depth, k, depth_scale=scale, top_k=TOP_K, **kwargs),
        "grpc_unary": lambda kwargs: grpc_client.detect(rgb, depth, k, depth_scale=scale, top_k=TOP_K, **kwargs),
    }


def link_latency(server: ServeProcess, rates: list[float], frame: Frame, args: argparse.Namespace) -> dict[str, Any]:
    """Latency per link x path x combo; bytes on the wire from the proxies' counters.

    One link after another (a client idle while the other links run would find its connection closed);
    within a link, paths and combos go round-robin, one call each per round, so load drifting over the
    run hits every encoding alike.
    """
    proxies: dict[str, tuple[LinkProxy, LinkProxy]] = {}
    closers: list[Callable[[], None]] = []
    links: dict[str, tuple[tuple[int, int], tuple[LinkProxy, LinkProxy] | None]] = {
        "loopback": ((server.http_port, server.grpc_port), None)
    }
    for rate in rates:
        opened = (LinkProxy(server.http_port, rate).start(), LinkProxy(server.grpc_port, rate).start())
        proxies[f"{rate:g}"] = opened
        links[f"{rate:g}"] = ((opened[0].port, opened[1].port), opened)
    samples: dict[tuple[str, str, str], list[tuple[float, float, float, int, int]]] = {}
    try:
        calls = {name: _calls(ports, frame, closers) for name, (ports, _) in links.items()}
        for link, (_, pair) in links.items():
            for round_ in range(args.link_warmup + args.link_runs):
                for path in PATHS:
                    proxy = None if pair is None else pair[0 if path.startswith("rest") else 1]
                    for combo, kwargs in COMBOS.items():
                        up0, down0 = (proxy.bytes_up, proxy.bytes_down) if proxy else (0, 0)
                        started = time.perf_counter()
                        result = calls[link][path](kwargs)
                        ms = (time.perf_counter() - started) * 1000.0
                        up, down = (proxy.bytes_up - up0, proxy.bytes_down - down0) if proxy else (0, 0)
                        if round_ >= args.link_warmup:
                            timings = result.timings
                            sample = (ms, timings.get("decode", 0.0), timings.get("inference", 0.0), up, down)
                            samples.setdefault((link, path, combo), []).append(sample)
    finally:
        for close in closers:
            close()
        for pair in proxies.values():
            for proxy in pair:
                proxy.close()
    report: dict[str, Any] = {}
    for (link, path, combo), values in samples.items():
        lat = _stats([v[0] for v in values])
        cell: dict[str, Any] = {
            "latency_ms_p50": lat["p50"],
            "latency_ms_p99": lat["p99"],
            "server_decode_ms_p50": round(float(np.median([v[1] for v in values])), 2),
            "inference_ms_p50": round(float(np.median([v[2] for v in values])), 2),
        }
        if link != "loopback":  # the proxy counts; the first call of a connection adds its handshake
            cell["bytes_up"] = int(np.median([v[3] for v in values]))
            cell["bytes_down"] = int(np.median([v[4] for v in values]))
        report.setdefault(link, {})[f"{path}/{combo}"] = cell
    return report


def _rotation_deg(a: np.ndarray, b: np.ndarray) -> float:
    cos = (np.trace(a.T @ b) - 1.0) / 2.0
    return float(np.degrees(np.arccos(np.clip(cos, -1.0, 1.0))))


def jpeg_effect(server: ServeProcess) -> dict[str, Any]:
    """Top-1 grasp under JPEG RGB vs raw RGB, per quality, over the real frames (loopback REST)."""
    folders = sorted(d for d in REAL.iterdir() if (d / "intrinsics.json").is_file()) if REAL.is_dir() else []
    if not folders:
        return {"frames": 0}
    moved: dict[str, list[tuple[float, float]]] = {"jpeg90": [], "jpeg75": []}
    with GraspClient(server.url, timeout_s=300) as client:
        for folder in folders:
            k = json.loads((folder / "intrinsics.json").read_text())
            rgb = cv2.cvtColor(_read(folder / "color.png", cv2.IMREAD_COLOR), cv2.COLOR_BGR2RGB)
            depth = _read(folder / "depth.png", cv2.IMREAD_UNCHANGED)
            raw = client.detect(rgb, depth, k, depth_scale=k["depth_scale"], top_k=1).grasps
            for name in moved:
                quality = int(name.removeprefix("jpeg"))
                jpeg = client.detect(
                    rgb, depth, k, depth_scale=k["depth_scale"], top_k=1, rgb_encoding="jpeg", jpeg_quality=quality
                ).grasps
                if len(raw) and len(jpeg):
                    mm = 1000.0 * float(np.linalg.norm(raw.translations[0] - jpeg.translations[0]))
                    moved[name].append((mm, _rotation_deg(raw.rotations[0], jpeg.rotations[0])))
    out: dict[str, Any] = {"frames": len(folders), "same_grasp": f"<= {SAME_GRASP_MM:g} mm and {SAME_GRASP_DEG:g} deg"}
    for name, values in moved.items():
        a = np.asarray(values).reshape(-1, 2)
        out[name] = {
            "top1_moved_mm_p50": round(float(np.median(a[:, 0])), 1) if len(a) else None,
            "top1_moved_mm_max": round(float(a[:, 0].max()), 1) if len(a) else None,
            "top1_same_grasp": int(np.sum((a[:, 0] <= SAME_GRASP_MM) & (a[:, 1] <= SAME_GRASP_DEG))),
        }
    return out


def run_link(args: argparse.Namespace) -> dict[str, Any]:
    """The ``--link`` report: frame, codec costs and the latency table per link rate."""
    rates = [float(r) for r in args.link.split(",")]
    frame, source = link_frame()
    rgb, depth = frame[0], frame[1]
    report: dict[str, Any] = {
        "frame": {"width": 1280, "height": 720, "bytes": int(rgb.nbytes + depth.nbytes), "source": source},
        "network_input": args.size,
        "threads": args.threads,
        "runs": args.link_runs,
        "rates_mbit": rates,
        "codecs": codec_costs(frame, 3 * args.link_runs),  # cheap next to the link cells; the host is noisy
    }
    server = ServeProcess(args, max_batch_size=1, max_delay_ms=0)
    try:
        server.wait_ready()
        report["latency"] = link_latency(server, rates, frame, args)
        report["jpeg_effect"] = jpeg_effect(server)
    finally:
        server.stop()
    return {"link": report}
