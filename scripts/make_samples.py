"""Copy a few views of generated *test* scenes into samples/ as the project's own bundled frames.

The frames come from `e3grasp synth` (our renderer, our object split), never from ../shared.
Usage: python scripts/make_samples.py --data data/synth --scene 5003 --views 0 8 --out samples
"""

from __future__ import annotations

import argparse
import json
import shutil
from pathlib import Path

import numpy as np


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__)
    p.add_argument("--data", type=Path, default=Path("data/synth"))
    p.add_argument("--scene", type=int, default=5003)
    p.add_argument("--views", type=int, nargs="+", default=[0])
    p.add_argument("--camera", default="realsense")
    p.add_argument("--out", type=Path, default=Path("samples"))
    args = p.parse_args()
    cam = args.data / "scenes" / f"scene_{args.scene:04d}" / args.camera
    k = np.load(cam / "camK.npy", allow_pickle=False)
    for i, view in enumerate(args.views):
        dest = args.out / f"scene_{i:04d}"
        dest.mkdir(parents=True, exist_ok=True)
        shutil.copyfile(cam / "rgb" / f"{view:04d}.png", dest / "rgb.png")
        shutil.copyfile(cam / "depth" / f"{view:04d}.png", dest / "depth.png")
        meta = {
            "fx": float(k[0, 0]),
            "fy": float(k[1, 1]),
            "cx": float(k[0, 2]),
            "cy": float(k[1, 2]),
            "width": 640,
            "height": 360,
            "depth_scale": 0.001,
            "source": f"e3grasp synth test scene {args.scene}, view {view} (rendered by this project)",
        }
        (dest / "intrinsics.json").write_text(json.dumps(meta, indent=2) + "\n")
        print(f"wrote {dest}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
