"""The reader on a hand-made miniature of the real GraspNet-1Billion layout (its documented file formats)."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pytest
import scipy.io
import trimesh

from training.dataset import GraspNetLayout
from training.graspnet_labels import graspnet_views

W, H = 64, 36
OBJ_POSE = np.array([[0.0, -1.0, 0.0, 0.05], [1.0, 0.0, 0.0, -0.02], [0.0, 0.0, 1.0, 0.6], [0, 0, 0, 1]])


def _make_real_miniature(root: Path) -> None:
    """Scene 100 (a 'seen' test scene), one RealSense view, object 0, GraspNet's dense labels."""
    scene = root / "scenes" / "scene_0100"
    cam = scene / "realsense"
    for sub in ("rgb", "depth", "label", "meta", "annotations"):
        (cam / sub).mkdir(parents=True)
    (scene / "object_id_list.txt").write_text("0\n")
    rgb = np.zeros((H, W, 3), np.uint8)
    rgb[..., 0] = 200  # red in RGB
    cv2.imwrite(str(cam / "rgb" / "0000.png"), rgb[..., ::-1])
    cv2.imwrite(str(cam / "depth" / "0000.png"), np.full((H, W), 600, np.uint16))  # mm
    label = np.zeros((H, W), np.uint8)
    label[10:20, 20:40] = 1  # object 0 → 1
    cv2.imwrite(str(cam / "label" / "0000.png"), label)
    k = np.array([[50.0, 0, 31.5], [0, 50.0, 17.5], [0, 0, 1]])
    scipy.io.savemat(
        cam / "meta" / "0000.mat",
        {
            "poses": OBJ_POSE[:3, :, None],
            "intrinsic_matrix": k,
            "factor_depth": np.array([[1000.0]]),
            "cls_indexes": np.array([[1.0]]),
        },
    )
    (cam / "annotations" / "0000.xml").write_text("<scene><obj><obj_id>0</obj_id></obj></scene>")
    np.save(cam / "camK.npy", k)
    np.save(cam / "camera_poses.npy", np.eye(4)[None])
    table = np.eye(4)
    table[:3, :3] = np.diag([1.0, -1.0, -1.0])  # camera looking straight down from 0.65 m
    table[2, 3] = 0.65
    np.save(cam / "cam0_wrt_table.npy", table)

    n, v, a, d = 2, 300, 12, 4
    offsets = np.zeros((n, v, a, d, 3), np.float32)
    offsets[..., 0] = np.arange(a)[None, None, :, None] * np.pi / a
    offsets[..., 1] = np.array([0.01, 0.02, 0.03, 0.04])
    offsets[..., 2] = 0.05
    scores = np.full((n, v, a, d), -1.0, np.float32)
    scores[0, 17, 3, 1] = 0.2  # kept
    offsets[0, 17, 3, 1, 2] = 0.045
    scores[1, 250, 0, 3] = 0.8  # kept at μ ≤ 1.2, dropped at μ ≤ 0.4
    scores[0, 5, 2, 0] = 0.3  # dropped: collides in the scene
    collision = np.zeros((n, v, a, d), bool)
    collision[0, 5, 2, 0] = True
    (root / "grasp_label").mkdir()
    np.savez_compressed(
        root / "grasp_label" / "000_labels.npz",
        points=np.array([[0.01, 0.0, 0.02], [-0.01, 0.01, 0.0]], np.float32),
        offsets=offsets,
        collision=np.zeros_like(collision),
        scores=scores,
    )
    (root / "collision_label" / "scene_0100").mkdir(parents=True)
    np.savez_compressed(root / "collision_label" / "scene_0100" / "collision_labels.npz", collision)
    (root / "models" / "000").mkdir(parents=True)
    trimesh.creation.box((0.04, 0.04, 0.04)).export(root / "models" / "000" / "nontextured.ply")


def _expected_rotation(view: np.ndarray, angle: float) -> np.ndarray:
    """GraspNet's documented parameterisation, spelled out: x = −view, y ⊥ x horizontal, spun by angle."""
    x = -view / np.linalg.norm(view)
    y0 = np.array([-x[1], x[0], 0.0])
    y0 /= np.linalg.norm(y0)
    z0 = np.cross(x, y0)
    y = np.cos(angle) * y0 + np.sin(angle) * z0
    return np.stack([x, y, np.cross(x, y)], axis=1)


@pytest.fixture(scope="module")
def real_root(tmp_path_factory: pytest.TempPathFactory) -> Path:
    root = tmp_path_factory.mktemp("graspnet")
    _make_real_miniature(root)
    return root


def test_reads_real_layout_views(real_root: Path) -> None:
    ds = GraspNetLayout(real_root)
    assert ds.scene_ids() == [100]
    assert ds.scene_ids("seen") == [100] and ds.scene_ids("novel") == [] and ds.scene_ids("train") == []
    assert ds.view_ids(100) == [0]
    view = ds.load_view(100, 0)
    assert view.rgb.shape == (H, W, 3) and view.rgb[0, 0].tolist() == [200, 0, 0]
    assert view.depth.dtype == np.uint16 and view.depth[0, 0] * view.depth_scale == pytest.approx(0.6)
    assert view.segmentation[15, 30] == 1 and view.segmentation[0, 0] == 0
    assert view.object_ids == [0]
    assert np.allclose(view.object_poses[0], OBJ_POSE)
    assert view.intrinsics.fx == 50.0 and view.intrinsics.cx == 31.5
    assert view.table_height == pytest.approx(0.65)
    assert np.allclose(view.table_plane[:3], [0, 0, -1])  # table normal points back at the camera


def test_reads_real_dense_grasp_labels(real_root: Path) -> None:
    ds = GraspNetLayout(real_root)
    views = graspnet_views(300)
    assert np.allclose(np.linalg.norm(views, axis=1), 1.0)
    assert views[0, 2] == pytest.approx(1 / 300 - 1)
    grasps = ds.load_grasps(100, 0)
    assert len(grasps) == 2
    order = np.argsort(-grasps.scores)
    g = grasps[order]
    assert np.allclose(g.scores, [0.9, 0.3])  # 1.1 − μ
    assert np.allclose(g.widths, [0.045, 0.05]) and np.allclose(g.depths, [0.02, 0.04])
    assert np.all(g.object_ids == 0) and g.frame_id == "camera"
    r, t = OBJ_POSE[:3, :3], OBJ_POSE[:3, 3]
    assert np.allclose(g.translations[0], r @ [0.01, 0.0, 0.02] + t, atol=1e-6)
    assert np.allclose(g.rotations[0], r @ _expected_rotation(views[17], 3 * np.pi / 12), atol=1e-6)
    assert np.allclose(g.rotations[1], r @ _expected_rotation(views[250], 0.0), atol=1e-6)
    assert len(ds.load_grasps(100, 0, max_friction=0.4)) == 1
    points, normals = ds.object_model(0)
    assert points.shape[1] == 3 and np.abs(points).max() == pytest.approx(0.02, abs=1e-6)
