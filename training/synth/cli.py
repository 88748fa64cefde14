"""``e3grasp synth``: generate a synthetic dataset in the GraspNet-1Billion layout, or check one.

Examples::

    e3grasp synth --scenes 400 --views 16 --out data/synth --seed 0 --workers 2 --split train
    e3grasp synth --scenes 20 --views 16 --out data/synth --split novel
    e3grasp synth --check data/synth
"""

from __future__ import annotations

import argparse
import json
import logging
import sys
from pathlib import Path

from training.synth.objects import OBJECT_LIST


def _size(text: str) -> tuple[int, int]:
    try:
        w, h = (int(x) for x in text.lower().split("x"))
    except ValueError:
        raise argparse.ArgumentTypeError(f"--size must look like 640x360, got {text!r}") from None
    if w < 8 or h < 8:
        raise argparse.ArgumentTypeError(f"--size must be at least 8x8, got {text!r}")
    return w, h


def _range(text: str) -> tuple[int, int]:
    try:
        lo, _, hi = text.partition("-")
        return int(lo), int(hi or lo)
    except ValueError:
        raise argparse.ArgumentTypeError(f"--objects-per-scene must look like 5-10, got {text!r}") from None


def build_parser() -> argparse.ArgumentParser:
    """The argument parser of ``e3grasp synth``."""
    p = argparse.ArgumentParser(prog="e3grasp synth", description=__doc__.split("\n")[0])
    p.add_argument("--check", metavar="DIR", help="validate a dataset and print counts (JSON), then exit")
    p.add_argument("--scenes", type=int, help="number of scenes of the split (ids from the split's first id)")
    p.add_argument("--views", type=int, default=16, help="views per scene (default 16)")
    p.add_argument("--out", help="dataset root")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--workers", type=int, default=1, help="worker processes (default 1)")
    p.add_argument("--size", type=_size, default=(640, 360), help="render size WxH (default 640x360)")
    p.add_argument("--split", choices=["train", "seen", "novel"], default="train", help="object pool / scene ids")
    p.add_argument("--no-noise", action="store_true", help="store the exact rendered depth (no noise/holes)")
    p.add_argument("--objects-per-scene", type=_range, default=(5, 10), metavar="MIN-MAX")
    p.add_argument("--object-list", default=str(OBJECT_LIST), help="object list JSON (default: the committed one)")
    p.add_argument("--label-points", type=int, default=500, help="surface points sampled per object label")
    p.add_argument(
        "--world",
        choices=["cell", "tabletop"],
        default="cell",
        help="cell: robot cells, sensor families, textures (generator v2, default); tabletop: the v1 world",
    )
    p.add_argument(
        "--mix",
        default="",
        help="scene-part probabilities, e.g. 'bin=0.5,robot=0' or 'none' (parts: finite_table, bin, tray, "
        "back_wall, shelf, boxes, robot, single_object; see training/synth/environment.py)",
    )
    p.add_argument("--sensors", default="all", help="comma-separated sensor profiles or 'all' (sensors.py)")
    p.add_argument("--no-textures", action="store_true", help="flat colours (no procedural textures)")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.add_argument("--log", help="also log to this file")
    return p


def main(argv: list[str]) -> int:
    """Run ``e3grasp synth``; returns 0 on success, 1 if any scene failed, 2 on bad arguments."""
    args = build_parser().parse_args(argv)
    handlers: list[logging.Handler] = [logging.StreamHandler(sys.stderr)]
    if args.log:
        handlers.append(logging.FileHandler(args.log))
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(levelname)s %(message)s", handlers=handlers)
    if args.check:
        from training.synth.check import check_dataset

        report = check_dataset(Path(args.check))
        print(json.dumps(report, indent=1))
        return 0 if not report["errors"] else 1
    if args.scenes is None or args.out is None:
        print("e3grasp synth: --scenes and --out are required (or --check DIR)", file=sys.stderr)
        return 2
    from training.synth.generate import SynthConfig, run, split_scene_ids

    try:
        config = SynthConfig(
            out=args.out,
            split=args.split,
            views=args.views,
            width=args.size[0],
            height=args.size[1],
            seed=args.seed,
            noise=not args.no_noise,
            objects_per_scene=args.objects_per_scene,
            object_list=args.object_list,
            label_points=args.label_points,
            world=args.world,
            mix=args.mix,
            sensors=args.sensors,
            textures=not args.no_textures,
        )
        scene_ids = split_scene_ids(args.split, args.scenes)
    except ValueError as exc:
        print(f"e3grasp synth: {exc}", file=sys.stderr)
        return 2
    summary = run(config, scene_ids, workers=args.workers, progress=not args.no_progress)
    done = len(summary.done)
    result = {
        "split": args.split,
        "done": done,
        "skipped_existing": len(summary.skipped),
        "failed": len(summary.failed),
        "failed_scenes": {str(k): v for k, v in summary.failed.items()},
        "seconds": round(summary.seconds, 1),
        "seconds_per_scene": round(summary.seconds / done, 2) if done else None,
    }
    print(json.dumps(result, indent=1))
    return 1 if summary.failed else 0
