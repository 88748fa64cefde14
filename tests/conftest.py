"""Shared fixtures: paths to the real sample frames in ../shared (never copied into the repo)."""

from __future__ import annotations

import atexit
import json
import os
import shutil
import tempfile
from pathlib import Path

import cv2
import numpy as np
import pytest

REPO = Path(__file__).resolve().parents[1]

# Every server a test starts (and every ServiceSettings it parses) runs fp32, whatever the CPU: the default
# precision "auto" is bf16 on CPUs with native bf16 and would make results depend on the CI host.
# tests/model/test_precision.py tests "auto" itself; the image test runs the container's own default.
os.environ.setdefault("E3GRASP_PRECISION", "fp32")
# What a test exports into the cache (auto's onnxruntime graphs) stays out of the user's ~/.cache.
if "E3GRASP_CACHE_DIR" not in os.environ:
    os.environ["E3GRASP_CACHE_DIR"] = tempfile.mkdtemp(prefix="e3grasp-test-cache-")
    atexit.register(shutil.rmtree, os.environ["E3GRASP_CACHE_DIR"], True)
REAL_DATA = REPO.parent / "shared" / "data" / "real"


def real_frame_dirs() -> list[Path]:
    """The real sample frames listed in ../shared/data/real/manifest.json (empty if absent)."""
    manifest = REAL_DATA / "manifest.json"
    if not manifest.is_file():
        return []
    samples = json.loads(manifest.read_text())["samples"]
    return [REAL_DATA / s["id"] for s in samples if not s.get("restricted", False)]


def load_real_frame(folder: Path) -> tuple[np.ndarray, np.ndarray, dict, float]:
    """(rgb uint8 RGB, depth uint16, intrinsics dict, depth_scale) of one real sample."""
    k = json.loads((folder / "intrinsics.json").read_text())
    rgb = cv2.cvtColor(cv2.imread(str(folder / k.get("color_file", "color.png"))), cv2.COLOR_BGR2RGB)
    depth = cv2.imread(str(folder / k.get("depth_file", "depth.png")), cv2.IMREAD_UNCHANGED)
    return rgb, depth, k, float(k["depth_scale"])


@pytest.fixture(scope="session")
def real_frames() -> list[Path]:
    dirs = real_frame_dirs()
    if not dirs:
        pytest.fail(f"real sample frames not found at {REAL_DATA}")
    return dirs


@pytest.fixture(autouse=True)
def _restore_flush_denormal():
    """Undo ``torch.set_flush_denormal(True)`` (the detector sets it for speed) after each test.

    Left on, it leaks into later tests in the same process: hypothesis then refuses to draw subnormal
    floats ("we can't represent subnormal floats") in the fuzz tests.
    """
    yield
    import sys

    torch = sys.modules.get("torch")
    if torch is not None:
        torch.set_flush_denormal(False)


@pytest.fixture(autouse=True)
def _restore_torch_threads():
    """Undo a test's change of torch's intra-op threads (``use_onnx_backend`` sets them to 1)."""
    import sys

    torch = sys.modules.get("torch")
    threads = torch.get_num_threads() if torch is not None else None
    yield
    if torch is not None and threads is not None and torch.get_num_threads() != threads:
        torch.set_num_threads(threads)
