"""Sample frames on disk for the demo page: where they are looked for and what one must hold.

Sample directories: the repo's ``samples/`` (and ``e3grasp/samples/`` in a wheel), ``settings.samples_dir``
when the service settings have one, and the ``E3GRASP_SAMPLES_DIR`` environment variable (``os.pathsep``
separated). A sample is a sub-directory with ``rgb.png`` or ``color.png`` (or ``.jpg``), a 16-bit
``depth.png`` and an ``intrinsics.json`` with fx, fy, cx, cy (or K) and depth_scale.
"""

from __future__ import annotations

import json
import os
import re
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from e3grasp_client.camera import CameraIntrinsics

from service.core import GraspService

REPO_ROOT = Path(__file__).resolve().parents[2]
DEFAULT_SAMPLE_DIRS = (REPO_ROOT / "samples", REPO_ROOT / "e3grasp" / "samples")
SAMPLES_ENV = "E3GRASP_SAMPLES_DIR"
RGB_NAMES = ("rgb.png", "color.png", "rgb.jpg", "color.jpg")
MAX_INTRINSICS_BYTES = 64 * 1024
SAMPLE_NAME = re.compile(r"^[A-Za-z0-9][A-Za-z0-9_.-]{0,127}$")


@dataclass(frozen=True)
class Sample:
    """One sample frame on disk."""

    name: str
    rgb: Path
    depth: Path
    intrinsics: dict[str, Any]


def sample_dirs(service: GraspService) -> list[Path]:
    """Directories searched for samples, in priority order (earlier wins on a name clash)."""
    dirs = [Path(p) for p in os.environ.get(SAMPLES_ENV, "").split(os.pathsep) if p]
    configured = getattr(service.settings, "samples_dir", None)
    if configured:
        dirs.insert(0, Path(configured))
    return [*dirs, *DEFAULT_SAMPLE_DIRS]


def _read_intrinsics(path: Path) -> dict[str, Any] | None:
    """The sample's intrinsics.json with fx, fy, cx, cy filled in (from K when needed); None if unusable."""
    try:
        if path.stat().st_size > MAX_INTRINSICS_BYTES:
            return None
        data = json.loads(path.read_text())
        if not isinstance(data, dict):
            return None
        return {**data, **CameraIntrinsics.from_any(data).as_dict()}
    except (OSError, ValueError):  # InputError is a ValueError
        return None


def find_samples(dirs: list[Path]) -> dict[str, Sample]:
    """Every valid sample under ``dirs`` (one level deep), by name; broken ones are skipped."""
    found: dict[str, Sample] = {}
    for root in dirs:
        if not root.is_dir():
            continue
        for folder in sorted(root.iterdir()):
            if not folder.is_dir() or folder.name in found or not SAMPLE_NAME.match(folder.name):
                continue
            rgb = next((folder / n for n in RGB_NAMES if (folder / n).is_file()), None)
            depth = folder / "depth.png"
            intrinsics = _read_intrinsics(folder / "intrinsics.json")
            if rgb is not None and depth.is_file() and intrinsics is not None:
                found[folder.name] = Sample(folder.name, rgb, depth, intrinsics)
    return found


def sample_json(sample: Sample) -> dict[str, Any]:
    """What ``GET /v1/demo/samples`` lists for one sample."""
    k = sample.intrinsics
    return {
        "name": sample.name,
        "width": k.get("width"),
        "height": k.get("height"),
        "intrinsics": {key: float(k[key]) for key in ("fx", "fy", "cx", "cy")},
        "depth_scale": float(k.get("depth_scale", 0.001)),
        "rgb_url": f"/v1/demo/samples/{sample.name}/rgb",
        "depth_url": f"/v1/demo/samples/{sample.name}/depth",
    }
