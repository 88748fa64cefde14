"""Rendered depth against analytic geometry: the table plane and a box, within 1 mm (TinyRenderer quirk)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import trimesh

from training.synth.camera import look_at, realsense_intrinsics
from training.synth.objects import ObjectLibrary
from training.synth.scene import TabletopScene

BOX = (0.06, 0.08, 0.05)


@pytest.fixture(scope="module")
def box_library(tmp_path_factory: pytest.TempPathFactory) -> ObjectLibrary:
    root = tmp_path_factory.mktemp("render")
    trimesh.creation.box(BOX).export(root / "box.stl")
    entry = {"id": 0, "name": "box", "source": "file", "file": "box.stl", "scale": 1.0, "split": "seen"}
    (root / "objects.json").write_text(json.dumps({"objects": [entry]}))
    return ObjectLibrary(root / "cache", root / "objects.json")


def _rays(k, width: int, height: int, pose: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    u, v = np.meshgrid(np.arange(width), np.arange(height))
    rays = np.stack([(u - k.cx) / k.fx, (v - k.cy) / k.fy, np.ones(u.shape)], axis=-1)  # z = 1: t is z-depth
    return rays @ pose[:3, :3].T, pose[:3, 3]


def _box_depth(dirs: np.ndarray, origin: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
    """Analytic ray/axis-aligned-box entry distance (slab method); inf where the ray misses."""
    with np.errstate(divide="ignore", invalid="ignore"):
        t1, t2 = (lo - origin) / dirs, (hi - origin) / dirs
    t_near = np.minimum(t1, t2).max(axis=-1)
    t_far = np.maximum(t1, t2).min(axis=-1)
    return np.where((t_near <= t_far) & (t_far > 0), t_near, np.inf)


@pytest.mark.parametrize("size", [(160, 90), (320, 180)])
def test_depth_matches_plane_and_box(box_library: ObjectLibrary, size: tuple[int, int]) -> None:
    width, height = size
    k = realsense_intrinsics(width, height)
    camera = look_at([0.25, -0.2, 0.35], [0.0, 0.0, 0.02], roll=0.15)  # tilted and rolled
    pose = np.eye(4)
    pose[:3, 3] = [0.0, 0.0, BOX[2] / 2]  # resting on the table top (z = 0)
    with TabletopScene(box_library) as scene:
        scene.add_object(0, pose, (0.8, 0.2, 0.2), mass=0.0)
        view = scene.render(camera, k, width, height)
    dirs, origin = _rays(k, width, height, camera)
    plane = -origin[2] / dirs[..., 2]
    half = np.array(BOX) / 2
    box = _box_depth(dirs, origin, pose[:3, 3] - half, pose[:3, 3] + half)
    expected = np.minimum(np.where(plane > 0, plane, np.inf), box)

    # Compare away from depth edges, where one pixel of rasterisation shifts the surface.
    edges = np.zeros_like(expected, dtype=bool)
    finite = np.where(np.isfinite(expected), expected, 10.0)
    for axis in (0, 1):
        jump = np.abs(np.diff(finite, axis=axis)) > 0.015
        pad = [(0, 0), (0, 0)]
        pad[axis] = (0, 1)
        edges |= np.pad(jump, pad)
        pad[axis] = (1, 0)
        edges |= np.pad(jump, pad)
    on_box = np.isfinite(box) & (box <= plane) & ~edges
    on_table = ~np.isfinite(box) & np.isfinite(expected) & ~edges
    assert on_box.sum() > 100 and on_table.sum() > 1000
    err_box = np.abs(view.depth_m[on_box] - expected[on_box])
    err_table = np.abs(view.depth_m[on_table] - expected[on_table])
    assert err_box.max() < 1e-3, f"box depth off by {err_box.max() * 1e3:.3f} mm"
    assert err_table.max() < 1e-3, f"table depth off by {err_table.max() * 1e3:.3f} mm"
    # Per-pixel ids: the box's pixels carry object id + 1, the table 0.
    assert np.all(view.segmentation[on_box] == 1)
    assert np.all(view.segmentation[on_table] == 0)


def test_intrinsics_scale_with_size() -> None:
    full, half = realsense_intrinsics(1280, 720), realsense_intrinsics(640, 360)
    assert half.fx == pytest.approx(full.fx / 2)
    assert (half.cx + 0.5) * 2 == pytest.approx(full.cx + 0.5)
    with pytest.raises(ValueError, match="size"):
        realsense_intrinsics(0, 10)


def test_look_at_is_opencv() -> None:
    pose = look_at([0.0, -0.5, 0.5], [0.0, 0.0, 0.0])
    assert np.allclose(pose[:3, :3].T @ pose[:3, :3], np.eye(3))
    assert np.allclose(pose[:3, 2], np.array([0.0, 0.5, -0.5]) / np.sqrt(0.5))  # z looks at the target
    assert pose[2, 1] < 0  # image 'down' (y) points down in the world


def test_missing_mesh_names_file(tmp_path: Path) -> None:
    from training.synth.objects import ObjectLibraryError

    entry = {"id": 3, "name": "gone", "source": "file", "file": "nope.stl", "scale": 1.0, "split": "seen"}
    (tmp_path / "objects.json").write_text(json.dumps({"objects": [entry]}))
    lib = ObjectLibrary(tmp_path / "cache", tmp_path / "objects.json")
    with pytest.raises(ObjectLibraryError, match="nope.stl"):
        lib.mesh(3)
    (tmp_path / "bad.stl").write_bytes(b"solid x\n garbage \n")
    entry2 = {**entry, "id": 4, "file": "bad.stl"}
    (tmp_path / "objects2.json").write_text(json.dumps({"objects": [entry2]}))
    with pytest.raises(Exception, match="bad.stl"):
        ObjectLibrary(tmp_path / "cache2", tmp_path / "objects2.json").mesh(4)
    with pytest.raises(ObjectLibraryError, match="missing.json"):
        ObjectLibrary(tmp_path / "c", tmp_path / "missing.json")


def test_depth_noise_model() -> None:
    from training.synth.noise import add_depth_noise

    depth = np.full((60, 80), 0.6)
    depth[:, 40:] = 0.4  # a 20 cm step: an edge
    depth[0, 0] = 0.0  # invalid stays invalid
    noisy = add_depth_noise(depth, np.random.default_rng(0))
    assert noisy[0, 0] == 0.0
    flat = noisy[5:-5, 5:30]
    assert 0.0005 < np.std(flat - 0.6) < 0.002  # σ(0.6 m) = 1 mm + 1.9 mm · 0.04 ≈ 1.08 mm
    edge = noisy[:, 39:41]
    assert 0.2 < np.mean(edge == 0) < 0.8  # about half the edge pixels become holes
    assert np.mean(noisy[5:-5, 5:30] == 0) == 0.0
