"""Speed of the box-gripper collision check (model/gripper.py); prints one JSON object.

A synthetic tabletop (8 boxes on a 0.5 m table patch, surface points with 1 mm noise) and random
grasps whose points lie on the surfaces. Run: ``python -m benchmarks.bench_gripper [--grasps N]``.
"""

from __future__ import annotations

import argparse
import json
import time

import numpy as np
from e3grasp_client.grasps import Grasps

from model.gripper import GRASPNET_EVAL_GRIPPER, GripperGeometry, grasp_collisions
from training.eval.primitives import box_surface, table_block


def _scene(rng: np.random.Generator, n_points: int) -> np.ndarray:
    parts = [table_block(0.5, 0.0, 0.004, 0.01)]
    for _ in range(8):
        points, _ = box_surface(tuple(rng.uniform(0.03, 0.10, 3)), 0.004)
        parts.append(points + [rng.uniform(-0.15, 0.15), rng.uniform(-0.15, 0.15), 0.05])
    cloud = np.concatenate(parts)
    cloud = cloud[rng.integers(0, len(cloud), n_points)]
    return cloud + rng.normal(0.0, 1e-3, cloud.shape)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--grasps", type=int, default=500)
    parser.add_argument("--points", type=int, default=30000)
    parser.add_argument("--repeats", type=int, default=7)
    args = parser.parse_args(argv)
    rng = np.random.default_rng(0)
    cloud = _scene(rng, args.points)
    n = args.grasps
    grasps = Grasps.from_quaternions(
        np.ones(n),
        rng.uniform(0.0, 0.1, n),
        cloud[rng.integers(0, len(cloud), n)],
        rng.normal(size=(n, 4)),
        depths=rng.uniform(0.01, 0.04, n),
    )
    report: dict[str, object] = {"grasps": n, "points": args.points}
    cases = {
        "default": (GripperGeometry(), None),
        "default_voxel_5mm": (GripperGeometry(), 0.005),
        "graspnet_eval": (GRASPNET_EVAL_GRIPPER, None),
    }
    for name, (geometry, voxel) in cases.items():
        times = []
        for _ in range(args.repeats):
            start = time.perf_counter()
            result = grasp_collisions(cloud, grasps, geometry, voxel_size=voxel)
            times.append(time.perf_counter() - start)
        report[name] = {
            "median_ms": round(1e3 * float(np.median(times)), 2),
            "colliding_fraction": round(float(result.colliding.mean()), 3),
            "empty_fraction": round(float(result.empty.mean()), 3),
        }
    print(json.dumps(report))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
