"""Overlay rendering cost: ``python -m benchmarks.bench_overlay [--sizes 640x480,1280x720] [--grasps 20]``.

Prints one JSON object: per image size, the median over ``--runs`` of drawing the grasps, drawing them
with the heatmap, and PNG-encoding the result (cv2 and zlib), in milliseconds. Grasps are random poses
0.4–0.6 m in front of the camera; the heatmap is a smooth blob field like the detector's.
"""

from __future__ import annotations

import argparse
import json
import platform
import statistics
import time
from collections.abc import Callable

import numpy as np
from e3grasp_client.grasps import Grasps
from e3grasp_client.overlay import draw_grasps, encode_png


def _median_ms(fn: Callable[[], object], runs: int) -> float:
    fn()  # warm-up
    times = []
    for _ in range(runs):
        started = time.perf_counter()
        fn()
        times.append((time.perf_counter() - started) * 1000.0)
    return round(statistics.median(times), 2)


def _scene(width: int, height: int, n: int, seed: int = 0) -> tuple[np.ndarray, Grasps, dict[str, float], np.ndarray]:
    rng = np.random.default_rng(seed)
    # A smooth image with mild sensor noise compresses like a camera frame (uniform noise would not).
    ramp = np.linspace(60, 190, width)[None, :, None] * np.linspace(0.8, 1.0, height)[:, None, None]
    rgb = np.clip(ramp + rng.normal(0, 3, (height, width, 3)), 0, 255).astype(np.uint8)
    rotations = []
    for _ in range(n):
        q, _ = np.linalg.qr(rng.normal(size=(3, 3)))
        rotations.append(q * np.sign(np.linalg.det(q)))
    t = np.c_[rng.uniform(-0.15, 0.15, n), rng.uniform(-0.1, 0.1, n), rng.uniform(0.4, 0.6, n)]
    grasps = Grasps(rng.uniform(0, 1, n), rng.uniform(0.03, 0.09, n), t, rotations, depths=0.03)
    f = 0.96 * width
    k = {"fx": f, "fy": f, "cx": width / 2 - 0.5, "cy": height / 2 - 0.5}
    vv, uu = np.mgrid[0:height, 0:width] / max(width, height)
    heat = np.zeros((height, width), np.float32)
    for cu, cv in rng.uniform(0.1, 0.9, (6, 2)):
        heat = np.maximum(heat, np.exp(-((uu - cu) ** 2 + (vv - cv * height / width) ** 2) / 0.003))
    return rgb, grasps, k, heat


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="bench_overlay", description=__doc__.split("\n\n")[0])
    p.add_argument("--sizes", default="640x480,1280x720")
    p.add_argument("--grasps", type=int, default=20)
    p.add_argument("--runs", type=int, default=10)
    args = p.parse_args(argv)
    results = {}
    for size in args.sizes.split(","):
        width, height = (int(v) for v in size.split("x"))
        rgb, grasps, k, heat = _scene(width, height, args.grasps)
        drawn = draw_grasps(rgb, grasps, k, top_k=None, heatmap=heat)
        results[size] = {
            "draw_ms": _median_ms(lambda: draw_grasps(rgb, grasps, k, top_k=None), args.runs),  # noqa: B023
            "draw_with_heatmap_ms": _median_ms(lambda: draw_grasps(rgb, grasps, k, None, heat), args.runs),  # noqa: B023
            "png_cv2_ms": _median_ms(lambda: encode_png(drawn, backend="cv2"), args.runs),  # noqa: B023
            "png_zlib_ms": _median_ms(lambda: encode_png(drawn, backend="zlib"), args.runs),  # noqa: B023
            "png_kb": round(len(encode_png(drawn)) / 1024, 1),
        }
    print(json.dumps({"benchmark": "overlay", "grasps": args.grasps, "runs": args.runs,
                      "machine": platform.machine(), "results": results}, indent=2))  # fmt: skip
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
