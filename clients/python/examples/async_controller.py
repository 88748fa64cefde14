"""Multi-camera controller on asyncio: each cycle detects grasps in every camera's frame at once, then picks one.

A cell with several cameras (or one controller serving several cells) wants one answer per cycle from
all of them, in the time of the slowest rather than of their sum. ``asyncio.gather`` sends every
camera's frame concurrently over one ``AsyncGraspClient`` (REST) or ``AsyncGraspGrpcClient`` (gRPC,
``--grpc``); the server batches what arrives together. A camera whose request fails is reported and
left out of that cycle; the others still count.

Cameras are frame folders (``frames_dir.py``): each sub-folder of ``--frames`` plays one camera, and
every cycle sends its frame again (a recorded rig; replace ``capture`` with your camera reads).

Run (against ``e3grasp serve``)::

    python async_controller.py --url http://localhost:8000 --frames ../../../samples --cycles 3
    python async_controller.py --grpc localhost:50051 --frames ../../../samples --cameras 4 --cycles 3

One JSON object per cycle goes to stdout: every camera's status, grasp count, best score and position
(m, camera frame) and server time, the camera with the best grasp overall, and the cycle's wall time.
"""

from __future__ import annotations

import argparse
import asyncio
import json
import sys
import time
from pathlib import Path
from typing import Any

from e3grasp_client import AsyncGraspClient, AsyncGraspGrpcClient, DetectResult, E3GraspError
from frames_dir import DiskFrame, frame_dirs, read_frame


def capture(camera: Path) -> DiskFrame:
    """The camera's current frame (here: its folder on disk, read again each cycle)."""
    return read_frame(camera)


def camera_report(name: str, outcome: DetectResult | BaseException) -> dict[str, Any]:
    """One camera's line in a cycle: its best grasp, or why it has none."""
    if isinstance(outcome, BaseException):
        return {"camera": name, "status": "error", "error": f"{type(outcome).__name__}: {outcome}"}
    report: dict[str, Any] = {
        "camera": name,
        "status": "ok",
        "grasps": len(outcome.grasps),
        "server_ms": round(outcome.timings.get("total", 0.0), 1),
    }
    if len(outcome.grasps):
        best = outcome.grasps.top(1)
        report["best_score"] = float(best.scores[0])
        report["best_position"] = [round(float(v), 4) for v in best.translations[0]]
    return report


async def cycle(
    client: AsyncGraspClient | AsyncGraspGrpcClient, cameras: list[Path], number: int, top_k: int
) -> dict[str, Any]:
    """Detect in every camera's frame concurrently and report the cycle."""
    frames = [capture(camera) for camera in cameras]
    started = time.perf_counter()
    outcomes = await asyncio.gather(
        *(
            client.detect(
                f.rgb,
                f.depth,
                f.intrinsics,
                depth_scale=f.depth_scale,
                top_k=top_k,
                frame_id=f.name,
                request_id=f"{number}-{f.name}",
            )
            for f in frames
        ),
        return_exceptions=True,
    )
    wall_ms = (time.perf_counter() - started) * 1000.0
    for outcome in outcomes:
        if isinstance(outcome, BaseException) and not isinstance(outcome, E3GraspError):
            raise outcome  # a bug, not a failed camera
    reports = [camera_report(f.name, outcome) for f, outcome in zip(frames, outcomes, strict=True)]
    scored = [r for r in reports if "best_score" in r]
    best = max(scored, key=lambda r: r["best_score"]) if scored else None
    return {
        "cycle": number,
        "wall_ms": round(wall_ms, 1),
        "cameras": reports,
        "best_camera": None if best is None else best["camera"],
    }


async def run(args: argparse.Namespace) -> int:
    """Open one client and run ``--cycles`` cycles over the cameras."""
    cameras = frame_dirs(args.frames)[: args.cameras or None]
    client: AsyncGraspClient | AsyncGraspGrpcClient
    if args.grpc:
        client = AsyncGraspGrpcClient(args.grpc, timeout_s=args.timeout_s)
    else:
        client = AsyncGraspClient(args.url, timeout_s=args.timeout_s)
    async with client:
        if not await client.is_ready():
            print(f"async_controller: server at {args.grpc or args.url} is not ready", file=sys.stderr)
            return 1
        for number in range(args.cycles):
            print(json.dumps(await cycle(client, cameras, number, args.top_k)), flush=True)
            if args.period_s:
                await asyncio.sleep(args.period_s)
    return 0


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    where = p.add_mutually_exclusive_group()
    where.add_argument("--url", default="http://localhost:8000", help="e3grasp REST base URL")
    where.add_argument("--grpc", default=None, help="e3grasp gRPC host:port (instead of REST)")
    p.add_argument("--frames", type=Path, required=True, help="a folder of frame folders, one per camera")
    p.add_argument("--cameras", type=int, default=0, help="use the first N frame folders (0 = all)")
    p.add_argument("--cycles", type=int, default=1, help="how many cycles to run")
    p.add_argument("--period-s", type=float, default=0.0, help="pause between cycles")
    p.add_argument("--top-k", type=int, default=10, help="grasps to ask for per camera")
    p.add_argument("--timeout-s", type=float, default=30.0, help="per-request timeout")
    return p


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    return asyncio.run(run(args))


if __name__ == "__main__":
    sys.exit(main())
