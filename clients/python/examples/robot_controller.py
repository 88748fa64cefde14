"""Robot-controller loop over REST: frame → grasps → best reachable grasp → base-frame pose for MoveIt.

Each cycle POSTs one RGB-D frame, expresses the grasps in the robot's base frame with the camera's
extrinsics (``T_base_camera``: camera points → base points), keeps the grasps the arm can reach
(distance from the base, height above the table, approach tilt from straight down), and prints the
best one as a MoveIt-style ``geometry_msgs/PoseStamped`` dict in the tool-frame convention most TCPs
use (approach along z, closing along y), plus a pre-grasp pose backed off along the approach.

Run (against ``e3grasp serve``)::

    python robot_controller.py --url http://localhost:8000 --frames ../../../samples --cycles 3

One JSON object per cycle goes to stdout. With ROS 2, feed ``grasp_pose`` to
``rclpy_message_converter``/``geometry_msgs.msg.PoseStamped(**...)`` or MoveIt's ``set_pose_target``.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np
from e3grasp_client import E3GraspError, GraspClient, Grasps, matrix_to_quaternion
from frames_dir import iter_frames


def default_extrinsics() -> np.ndarray:
    """An example ``T_base_camera``: camera 0.7 m above the base origin, looking forward, pitched 45° down."""
    pitch = math.radians(45.0)
    forward = np.array([math.cos(pitch), 0.0, -math.sin(pitch)])  # camera z in base coordinates
    right = np.array([0.0, -1.0, 0.0])  # camera x
    down = np.cross(forward, right)  # camera y = z × x
    transform = np.eye(4)
    transform[:3, :3] = np.stack([right, down, forward], axis=1)
    transform[:3, 3] = [0.0, 0.0, 0.7]
    return transform


def reachable_mask(
    grasps: Grasps, min_reach: float, max_reach: float, table_z: float, max_tilt_deg: float
) -> np.ndarray:
    """Which base-frame grasps the arm can execute.

    Args:
        grasps: grasps in the base frame (z up).
        min_reach, max_reach: allowed distance of the grasp point from the base origin (m).
        table_z: the grasp point must be above this height (m).
        max_tilt_deg: largest angle between the approach axis and straight down (180 = any).
    """
    distance = np.linalg.norm(grasps.translations, axis=1)
    tilt = np.degrees(np.arccos(np.clip(-grasps.approaches[:, 2], -1.0, 1.0)))
    return (
        (distance >= min_reach)
        & (distance <= max_reach)
        & (grasps.translations[:, 2] > table_z)
        & (tilt <= max_tilt_deg)
    )


def pose_stamped(pose: np.ndarray, frame_id: str, stamp_s: float) -> dict[str, Any]:
    """A 4×4 pose as a ``geometry_msgs/PoseStamped``-shaped dict (ROS 2 stamp fields)."""
    qx, qy, qz, qw = matrix_to_quaternion(pose[None, :3, :3])[0]
    sec = int(stamp_s)
    return {
        "header": {"frame_id": frame_id, "stamp": {"sec": sec, "nanosec": int(round((stamp_s - sec) * 1e9))}},
        "pose": {
            "position": dict(zip("xyz", (float(v) for v in pose[:3, 3]), strict=True)),
            "orientation": {"x": float(qx), "y": float(qy), "z": float(qz), "w": float(qw)},
        },
    }


def plan_cycle(grasps_camera: Grasps, transform: np.ndarray, args: argparse.Namespace) -> dict[str, Any]:
    """Pick the best reachable grasp and build the poses a motion planner needs."""
    grasps_base = grasps_camera.transformed(transform, args.base_frame)
    ok = reachable_mask(grasps_base, args.min_reach, args.max_reach, args.table_z, args.max_tilt_deg)
    out: dict[str, Any] = {"grasps": len(grasps_base), "reachable": int(ok.sum())}
    if not ok.any():
        out["status"] = "no_reachable_grasp"
        return out
    index = int(np.flatnonzero(ok)[np.argmax(grasps_base.scores[ok])])
    best = grasps_base[index]
    stamp = time.time()
    grasp_tool = best.as_tool_matrices(tcp_offset=args.tcp_offset)[0]
    pre_grasp = grasp_tool.copy()
    pre_grasp[:3, 3] -= args.pre_grasp_distance * grasp_tool[:3, 2]  # back off along the tool's approach (z)
    out.update(
        status="ok",
        index=index,
        score=float(best.scores[0]),
        width=float(best.widths[0]),
        camera_position=grasps_camera.translations[index].tolist(),
        camera_approach=grasps_camera.approaches[index].tolist(),
        grasp_pose=pose_stamped(grasp_tool, args.base_frame, stamp),
        pre_grasp_pose=pose_stamped(pre_grasp, args.base_frame, stamp),
    )
    return out


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--url", default="http://localhost:8000", help="e3grasp REST base URL")
    p.add_argument("--frames", type=Path, required=True, help="a frame folder or a folder of frame folders")
    p.add_argument("--extrinsics", type=Path, default=None, help="JSON 4x4 T_base_camera (default: an example)")
    p.add_argument("--cycles", type=int, default=1, help="how many frames to process (0 = forever)")
    p.add_argument("--period-s", type=float, default=0.0, help="pause between cycles")
    p.add_argument("--top-k", type=int, default=50, help="grasps to ask for per frame")
    p.add_argument("--min-score", type=float, default=0.0)
    p.add_argument("--base-frame", default="base_link")
    p.add_argument("--min-reach", type=float, default=0.15, help="m from the base origin")
    p.add_argument("--max-reach", type=float, default=0.85, help="m from the base origin")
    p.add_argument("--table-z", type=float, default=-0.05, help="grasp points must be above this base z (m)")
    p.add_argument("--max-tilt-deg", type=float, default=60.0, help="approach tilt from straight down; 180 = any")
    p.add_argument("--tcp-offset", type=float, default=0.0, help="TCP distance behind the grasp point (m)")
    p.add_argument("--pre-grasp-distance", type=float, default=0.10, help="pre-grasp back-off (m)")
    p.add_argument("--timeout-s", type=float, default=30.0)
    return p


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    transform = (
        np.asarray(json.loads(args.extrinsics.read_text()), dtype=np.float64)
        if args.extrinsics
        else default_extrinsics()
    )
    try:
        frames = iter_frames(args.frames, limit=args.cycles, loop=True)
        with GraspClient(args.url, timeout_s=args.timeout_s) as client:
            for cycle, frame in enumerate(frames):
                started = time.perf_counter()
                result = client.detect(
                    frame.rgb, frame.depth, frame.intrinsics, depth_scale=frame.depth_scale,
                    frame_id="camera_color_optical_frame", top_k=args.top_k, min_score=args.min_score,
                )  # fmt: skip
                plan = plan_cycle(result.grasps, transform, args)
                latency_ms = (time.perf_counter() - started) * 1000.0
                print(json.dumps({"cycle": cycle, "frame": frame.name, "latency_ms": round(latency_ms, 1), **plan}))
                sys.stdout.flush()
                if args.period_s:
                    time.sleep(args.period_s)
    except (E3GraspError, ValueError) as err:
        print(f"robot_controller: {type(err).__name__}: {err}", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
