"""Read RGB-D frames from disk for the examples: the layout of the repo's ``samples/`` and of a recorded run.

A frame is a folder with ``rgb.png`` or ``color.png`` (or ``.jpg``), a 16-bit ``depth.png`` and an
``intrinsics.json`` holding fx, fy, cx, cy (or K) and ``depth_scale`` (metres per depth unit). Images
are sent to the server as the PNG/JPEG bytes on disk, so the examples need neither OpenCV nor Pillow.
"""

from __future__ import annotations

import json
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

RGB_NAMES = ("rgb.png", "color.png", "rgb.jpg", "color.jpg")


@dataclass
class DiskFrame:
    """One frame as stored: encoded images plus its calibration."""

    name: str
    rgb: bytes
    depth: bytes
    intrinsics: dict[str, float]
    depth_scale: float


def is_frame_dir(folder: Path) -> bool:
    """True when ``folder`` holds one frame."""
    return (
        (folder / "depth.png").is_file()
        and (folder / "intrinsics.json").is_file()
        and any((folder / n).is_file() for n in RGB_NAMES)
    )


def read_frame(folder: Path) -> DiskFrame:
    """Load one frame folder.

    Raises:
        ValueError: the folder is not a frame or its intrinsics.json lacks fx, fy, cx, cy.
    """
    if not is_frame_dir(folder):
        raise ValueError(f"{folder}: need rgb.png|color.png, depth.png and intrinsics.json")
    meta: dict[str, Any] = json.loads((folder / "intrinsics.json").read_text())
    if "fx" not in meta and "K" in meta:
        k = meta["K"]
        meta.update(fx=k[0][0], fy=k[1][1], cx=k[0][2], cy=k[1][2])
    try:
        intrinsics = {key: float(meta[key]) for key in ("fx", "fy", "cx", "cy")}
    except KeyError as err:
        raise ValueError(f"{folder}/intrinsics.json: missing {err.args[0]}") from None
    rgb_path = next(folder / n for n in RGB_NAMES if (folder / n).is_file())
    return DiskFrame(
        name=folder.name,
        rgb=rgb_path.read_bytes(),
        depth=(folder / "depth.png").read_bytes(),
        intrinsics=intrinsics,
        depth_scale=float(meta.get("depth_scale", 0.001)),
    )


def frame_dirs(root: Path) -> list[Path]:
    """``root`` itself when it is a frame, else its frame sub-folders in name order."""
    if is_frame_dir(root):
        return [root]
    found = [p for p in sorted(root.iterdir()) if p.is_dir() and is_frame_dir(p)] if root.is_dir() else []
    if not found:
        raise ValueError(f"{root}: no frames (folders with rgb.png|color.png, depth.png, intrinsics.json)")
    return found


def iter_frames(root: Path, limit: int = 0, loop: bool = False) -> Iterator[DiskFrame]:
    """Frames under ``root``, optionally cycling, at most ``limit`` of them (0 = no limit)."""
    dirs = frame_dirs(root)
    count = 0
    while True:
        for folder in dirs:
            if limit and count >= limit:
                return
            yield read_frame(folder)
            count += 1
        if not loop:
            return
