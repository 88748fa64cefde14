"""``e3grasp synth`` end to end on tiny scenes: layout, resume, determinism, --check, one bad scene."""

from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np
import pytest
import trimesh

from e3grasp.cli import main as e3grasp_main
from training.dataset import GraspNetLayout

SIZES = {0: (0.04, 0.05, 0.06), 1: (0.03, 0.07, 0.05), 2: (0.05, 0.05, 0.03)}


def _object_list(root: Path, missing: bool = False) -> Path:
    root.mkdir(parents=True, exist_ok=True)
    entries = []
    for object_id, size in SIZES.items():
        trimesh.creation.box(size).export(root / f"box{object_id}.stl")
        entries.append(
            {
                "id": object_id,
                "name": f"box{object_id}",
                "source": "file",
                "file": f"box{object_id}.stl",
                "scale": 1.0,
                "split": "seen",
            }
        )
    if missing:
        entries = entries[:1] + [{**entries[0], "id": 9, "name": "gone", "file": "gone.stl"}]
    path = root / "objects.json"
    path.write_text(json.dumps({"objects": entries}))
    return path


def _synth(out: Path, objects: Path, *extra: str) -> int:
    return e3grasp_main(
        [
            "synth",
            "--scenes",
            "2",
            "--views",
            "2",
            "--out",
            str(out),
            "--seed",
            "5",
            "--size",
            "96x64",
            "--object-list",
            str(objects),
            "--objects-per-scene",
            "2-3",
            "--label-points",
            "60",
            "--no-progress",
            *extra,
        ]
    )


@pytest.fixture(scope="module")
def dataset(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path]:
    base = tmp_path_factory.mktemp("cli")
    objects = _object_list(base / "objects")
    assert _synth(base / "a", objects) == 0
    return base, objects


def test_writes_graspnet_layout(dataset: tuple[Path, Path]) -> None:
    base, _ = dataset
    ds = GraspNetLayout(base / "a")
    assert ds.scene_ids("train") == [0, 1]
    assert ds.view_ids(0) == [0, 1]
    view = ds.load_view(1, 1)
    info1 = json.loads((base / "a" / "scenes" / "scene_0001" / "e3grasp_scene.json").read_text())
    # Robot-cell world: --size gives the width; the height follows the scene's sensor aspect ratio.
    height = info1["height"]
    assert view.rgb.shape == (height, 96, 3) and view.depth.shape == (height, 96)
    assert info1["world"] == "cell" and info1["sensor"] and info1["generator_version"] == 2
    assert set(np.unique(view.segmentation)) - {0} <= {i + 1 for i in view.object_ids}
    assert len(set(np.unique(view.segmentation)) - {0}) >= 1  # objects are in view
    grasps = ds.load_grasps(0, 0)
    assert len(grasps) > 0 and set(np.unique(grasps.object_ids)) <= set(SIZES)
    # The jaw lines (grasp point + depth along the approach, GraspNet's convention) sit inside the boxes:
    # within half the box diagonal of the object centre.
    jaw_lines = grasps.translations + grasps.depths[:, None] * grasps.approaches
    for k, object_id in enumerate(ds.load_view(0, 0).object_ids):
        sel = grasps.object_ids == object_id
        centre = ds.load_view(0, 0).object_poses[k][:3, 3]
        assert np.all(np.linalg.norm(jaw_lines[sel] - centre, axis=1) <= np.linalg.norm(SIZES[object_id]) / 2)
    info = json.loads((base / "a" / "scenes" / "scene_0000" / "e3grasp_scene.json").read_text())
    assert info["split"] == "train" and info["config"]["views"] == 2


def test_resume_skips_and_seed_is_deterministic(dataset: tuple[Path, Path], capsys: pytest.CaptureFixture) -> None:
    base, objects = dataset
    capsys.readouterr()
    assert _synth(base / "a", objects) == 0
    report = json.loads(capsys.readouterr().out)
    assert report["done"] == 0 and report["skipped_existing"] == 2
    assert _synth(base / "b", objects, "--workers", "2") == 0  # other process layout, same content
    for sub in ("depth/0001.png", "label/0000.png", "rgb/0001.png"):
        a = cv2.imread(str(base / "a" / "scenes" / "scene_0001" / "realsense" / sub), cv2.IMREAD_UNCHANGED)
        b = cv2.imread(str(base / "b" / "scenes" / "scene_0001" / "realsense" / sub), cv2.IMREAD_UNCHANGED)
        assert np.array_equal(a, b), sub


def test_check_counts(dataset: tuple[Path, Path], capsys: pytest.CaptureFixture) -> None:
    base, _ = dataset
    capsys.readouterr()
    assert e3grasp_main(["synth", "--check", str(base / "a")]) == 0
    report = json.loads(capsys.readouterr().out)
    assert report["scenes"] == 2 and report["views"] == 4 and report["splits"] == {"train": 2}
    assert report["errors"] == [] and report["grasps_first_views"] > 0
    (base / "a" / "scenes" / "scene_0001" / "realsense" / "meta" / "0001.mat").write_bytes(b"corrupt")
    assert e3grasp_main(["synth", "--check", str(base / "a")]) == 1
    report = json.loads(capsys.readouterr().out)
    assert report["scenes"] == 1 and any("meta/0001.mat" in e for e in report["errors"])


def test_one_bad_scene_is_skipped_and_counted(tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    objects = _object_list(tmp_path / "objects", missing=True)
    capsys.readouterr()
    code = e3grasp_main(
        [
            "synth",
            "--scenes",
            "4",
            "--views",
            "1",
            "--out",
            str(tmp_path / "out"),
            "--seed",
            "1",
            "--size",
            "64x48",
            "--object-list",
            str(objects),
            "--objects-per-scene",
            "1-1",
            "--label-points",
            "40",
            "--no-progress",
        ]
    )
    report = json.loads(capsys.readouterr().out)
    assert code == 1  # the run finished but reports its failures
    assert report["failed"] >= 1 and report["done"] >= 1 and report["done"] + report["failed"] == 4
    assert all("gone.stl" in msg for msg in report["failed_scenes"].values())
    done = GraspNetLayout(tmp_path / "out").scene_ids()
    assert len(done) == report["done"] and not set(map(int, report["failed_scenes"])) & set(done)


def test_bad_arguments() -> None:
    assert e3grasp_main(["synth", "--scenes", "1"]) == 2
    with pytest.raises(SystemExit):
        e3grasp_main(["synth", "--scenes", "1", "--out", "x", "--size", "640by360"])
