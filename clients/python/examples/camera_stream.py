"""Camera process: stream RGB-D frames to e3grasp over gRPC and print per-frame latency.

Frames come from a directory (a recorded run or the repo's ``samples/``) or, with ``--realsense``, from
an Intel RealSense camera (needs ``pyrealsense2``; depth aligned to colour, the device's own depth
scale and colour intrinsics). The bidirectional ``DetectStream`` keeps one call open; when the
server is slower than the camera it skips to the newest frame, and the skipped ids arrive in the
next result's ``dropped_request_ids``, so a slow consumer never builds a queue.

With ``--track`` the server tracks grasps across the stream (``options.track``): each line then also
carries the top grasp's ``track_id`` (0 until its track is confirmed), ``age`` (frames seen) and smoothed
pose (``position`` in metres, ``quaternion`` x, y, z, w); the top grasp (``grasps[0]``) changes only when
another one wins by a margin, so a controller can keep planning towards the same id. Give
``--extrinsics`` (a JSON 4x4 camera-to-base matrix) and the poses and the tracking are in the base frame.

Run (against ``e3grasp serve``)::

    python camera_stream.py --target localhost:50051 --frames ../../../samples --fps 5 --max-frames 20
    python camera_stream.py --target localhost:50051 --frames ../../../samples/scene_0000 --loop --track
    python camera_stream.py --target localhost:50051 --realsense --fps 15 --track

One JSON object per result goes to stdout (latency = send → result on this machine), then a summary.
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
import threading
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

from e3grasp_client import DetectResult, E3GraspError, Frame, GraspGrpcClient
from frames_dir import iter_frames


def directory_frames(root: Path, limit: int, loop: bool, options: dict[str, Any]) -> Iterator[Frame]:
    """Frames from disk, sent as the PNG bytes stored there."""
    for frame in iter_frames(root, limit=limit, loop=loop):
        yield Frame(
            frame.rgb, frame.depth, frame.intrinsics, depth_scale=frame.depth_scale, frame_id=frame.name,
            stamp=time.time(), options=options,
        )  # fmt: skip


def realsense_frames(width: int, height: int, fps: int, limit: int, options: dict[str, Any]) -> Iterator[Frame]:
    """Frames from a RealSense camera: RGB8 colour, Z16 depth aligned to colour."""
    try:
        import numpy as np
        import pyrealsense2 as rs
    except ImportError:
        raise SystemExit("camera_stream: --realsense needs pyrealsense2 (pip install pyrealsense2)") from None
    pipeline, config = rs.pipeline(), rs.config()
    config.enable_stream(rs.stream.color, width, height, rs.format.rgb8, fps)
    config.enable_stream(rs.stream.depth, width, height, rs.format.z16, fps)
    profile = pipeline.start(config)
    try:
        depth_scale = profile.get_device().first_depth_sensor().get_depth_scale()
        k = profile.get_stream(rs.stream.color).as_video_stream_profile().get_intrinsics()
        intrinsics = {"fx": k.fx, "fy": k.fy, "cx": k.ppx, "cy": k.ppy}
        align = rs.align(rs.stream.color)
        count = 0
        while not limit or count < limit:
            frames = align.process(pipeline.wait_for_frames())
            color, depth = frames.get_color_frame(), frames.get_depth_frame()
            if not color or not depth:
                continue
            yield Frame(
                np.asanyarray(color.get_data()).copy(), np.asanyarray(depth.get_data()).copy(), intrinsics,
                depth_scale=depth_scale, frame_id="camera_color_optical_frame", stamp=time.time(), options=options,
            )  # fmt: skip
            count += 1
    finally:
        pipeline.stop()


class LatencyClock:
    """Send times by request id, recorded as the stream pulls each frame (thread-safe)."""

    def __init__(self) -> None:
        self._sent: dict[str, float] = {}
        self._lock = threading.Lock()
        self.count = 0

    def paced(self, frames: Iterator[Frame], fps: float) -> Iterator[Frame]:
        """Number the frames, hold them to ``fps`` (0 = as fast as the stream takes them), note send times."""
        period = 1.0 / fps if fps > 0 else 0.0
        next_at = time.perf_counter()
        for frame in frames:
            if period:
                time.sleep(max(0.0, next_at - time.perf_counter()))
                next_at += period
            frame.request_id = str(self.count)
            with self._lock:
                self._sent[frame.request_id] = time.perf_counter()
            self.count += 1
            yield frame

    def latency_ms(self, request_id: str) -> float | None:
        with self._lock:
            sent = self._sent.pop(request_id, None)
        return None if sent is None else (time.perf_counter() - sent) * 1000.0


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--target", default="localhost:50051", help="e3grasp gRPC host:port")
    source = p.add_mutually_exclusive_group(required=True)
    source.add_argument("--frames", type=Path, help="a frame folder or a folder of frame folders")
    source.add_argument("--realsense", action="store_true", help="stream from a RealSense (pyrealsense2)")
    p.add_argument("--fps", type=float, default=5.0, help="send rate; 0 = as fast as the stream accepts")
    p.add_argument("--max-frames", type=int, default=0, help="stop after this many frames (0 = all / forever)")
    p.add_argument("--loop", action="store_true", help="cycle through the directory")
    p.add_argument("--size", default="640x480", help="RealSense stream size WxH")
    p.add_argument("--top-k", type=int, default=10)
    p.add_argument("--min-score", type=float, default=0.0)
    p.add_argument("--track", action="store_true", help="track grasps across frames; print the top grasp's id")
    p.add_argument("--extrinsics", type=Path, help="JSON 4x4 camera-to-base matrix: poses (and tracking) in base")
    return p


def top_grasp(result: DetectResult) -> dict[str, Any]:
    """Id, age and pose of the result's top grasp (base frame when extrinsics were given)."""
    grasps = result.grasps_base if result.grasps_base is not None else result.grasps
    if not len(grasps):
        return {"track_id": None}
    return {
        "track_id": int(grasps.track_ids[0]),
        "age": int(grasps.ages[0]),
        "frame": grasps.frame_id,
        "position": [round(v, 4) for v in grasps.translations[0].tolist()],
        "quaternion": [round(v, 4) for v in grasps.as_quaternions()[0].tolist()],
        "score": round(float(grasps.scores[0]), 4),
    }


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    options: dict[str, Any] = {"max_grasps": args.top_k, "min_score": args.min_score}
    if args.track:
        options["track"] = True
    if args.extrinsics:
        options["extrinsics"] = json.loads(args.extrinsics.read_text())
    if args.realsense:
        width, height = (int(v) for v in args.size.lower().split("x"))
        source = realsense_frames(width, height, int(args.fps or 30), args.max_frames, options)
    else:
        source = directory_frames(args.frames, args.max_frames, args.loop, options)
    clock, latencies, dropped, failed = LatencyClock(), [], 0, 0
    try:
        with GraspGrpcClient(args.target) as client:
            for result in client.stream(clock.paced(source, args.fps)):
                latency = clock.latency_ms(result.request_id)
                for old in result.dropped_request_ids:
                    clock.latency_ms(old)  # forget skipped frames
                dropped += len(result.dropped_request_ids)
                line: dict[str, Any] = {"request_id": result.request_id, "latency_ms": round(latency or 0.0, 1)}
                if result.ok:
                    latencies.append(latency or 0.0)
                    best = result.grasps.scores[0] if len(result.grasps) else None
                    line.update(
                        grasps=len(result.grasps), best_score=best, server_ms=result.timings.get("total"),
                        dropped=list(result.dropped_request_ids),
                    )  # fmt: skip
                    if args.track:
                        line["top"] = top_grasp(result)
                else:
                    failed += 1
                    line["error"] = f"{type(result.error).__name__}: {result.error}"
                print(json.dumps(line))
                sys.stdout.flush()
    except (E3GraspError, ValueError) as err:
        print(f"camera_stream: {type(err).__name__}: {err}", file=sys.stderr)
        return 1
    summary = {"sent": clock.count, "results": len(latencies), "failed": failed, "dropped": dropped}
    if latencies:
        summary.update(p50_ms=round(statistics.median(latencies), 1), max_ms=round(max(latencies), 1))
    print(json.dumps({"summary": summary}))
    return 0


if __name__ == "__main__":
    sys.exit(main())
