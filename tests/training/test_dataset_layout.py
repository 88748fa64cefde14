"""GraspNet-layout writer → reader round trip, and clear errors for missing / corrupt files."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh

from training.dataset import DatasetError, GraspNetLayout
from training.labels.antipodal import antipodal_grasps
from training.synth.camera import intrinsic_matrix, look_at, realsense_intrinsics
from training.synth.layout import SceneRecord, write_model, write_scene

W, H = 48, 32


def _pose(rng: np.random.Generator, z: float) -> np.ndarray:
    q, _ = np.linalg.qr(rng.standard_normal((3, 3)))
    pose = np.eye(4)
    pose[:3, :3] = q * np.sign(np.linalg.det(q))
    pose[:3, 3] = [*rng.uniform(-0.05, 0.05, 2), z]
    return pose


@pytest.fixture(scope="module")
def written(tmp_path_factory: pytest.TempPathFactory):
    root = tmp_path_factory.mktemp("layout")
    rng = np.random.default_rng(0)
    mesh = trimesh.creation.box((0.03, 0.05, 0.07))
    labels = antipodal_grasps(mesh, num_points=60, seed=0)
    object_ids = [4, 11]
    for object_id in object_ids:
        labels.save(root / "grasp_label" / f"{object_id:03d}_labels.npz")
        write_model(root, object_id, mesh)
    cams = np.stack([look_at([0.3, 0.1, 0.4], [0, 0, 0]), look_at([-0.2, 0.3, 0.5], [0.01, 0, 0], roll=0.1)])
    collision = [rng.random(labels.grid_shape) < 0.5 for _ in object_ids]
    record = SceneRecord(
        scene_id=7,
        object_ids=object_ids,
        object_poses=np.stack([_pose(rng, 0.035), _pose(rng, 0.04)]),
        camera_poses=cams,
        intrinsic_matrix=intrinsic_matrix(realsense_intrinsics(W, H)),
        rgb=[rng.integers(0, 256, (H, W, 3), dtype=np.uint8) for _ in cams],
        depth=[rng.integers(0, 65535, (H, W), dtype=np.uint16) for _ in cams],
        label=[rng.integers(0, 13, (H, W), dtype=np.uint8) for _ in cams],
        collision=collision,
        info={"split": "seen", "scene_id": 7},
    )
    write_scene(root, record)
    return root, record, labels


def test_round_trip_identical_arrays(written) -> None:
    root, record, _ = written
    ds = GraspNetLayout(root)
    assert ds.scene_ids() == [7] and ds.scene_ids("seen") == [7] and ds.scene_ids("train") == []
    assert ds.view_ids(7) == [0, 1]
    assert ds.object_id_list(7) == record.object_ids
    for v in (0, 1):
        view = ds.load_view(7, v)
        assert np.array_equal(view.rgb, record.rgb[v])
        assert np.array_equal(view.depth, record.depth[v]) and view.depth.dtype == np.uint16
        assert np.array_equal(view.segmentation, record.label[v].astype(np.int32))
        assert view.depth_scale == pytest.approx(0.001)
        assert view.object_ids == record.object_ids
        assert np.allclose(view.camera_pose, record.camera_poses[v], atol=1e-12)
        expected = np.linalg.inv(record.camera_poses[v])[None] @ record.object_poses
        assert np.allclose(view.object_poses, expected, atol=1e-12)
        k = realsense_intrinsics(W, H)
        assert (view.intrinsics.fx, view.intrinsics.cy) == pytest.approx((k.fx, k.cy))
        # The table plane holds the table-frame origin and faces the camera.
        origin_cam = np.linalg.inv(view.camera_pose) @ np.array([0, 0, 0, 1.0])
        assert view.table_plane[:3] @ origin_cam[:3] + view.table_plane[3] == pytest.approx(0, abs=1e-12)
        assert view.table_height == pytest.approx(record.camera_poses[v][2, 3])


def test_load_grasps_matches_labels(written) -> None:
    root, record, labels = written
    ds = GraspNetLayout(root)
    grasps = ds.load_grasps(7, 1)
    assert grasps.frame_id == "camera"
    obj_to_cam = np.linalg.inv(record.camera_poses[1])[None] @ record.object_poses
    rot = labels.rotations()
    expected_total = 0
    for k, object_id in enumerate(record.object_ids):
        mask = ~record.collision[k] & (labels.friction <= 1.2)[:, None, None]
        ip, ia, idp = np.nonzero(mask)
        sel = grasps.object_ids == object_id
        assert sel.sum() == len(ip)
        expected_total += len(ip)
        pose = obj_to_cam[k]
        # GraspNet's grasp point: the stored jaw line moved back by depth along the approach.
        t_obj = labels.points[ip] - labels.depths[idp][:, None] * rot[ip, ia][:, :, 0]
        assert np.allclose(grasps.translations[sel], t_obj @ pose[:3, :3].T + pose[:3, 3], atol=1e-6)
        assert np.allclose(grasps.rotations[sel], pose[:3, :3] @ rot[ip, ia], atol=1e-6)
        assert np.allclose(grasps.scores[sel], 1.1 - labels.friction[ip], atol=1e-6)
        assert np.allclose(grasps.widths[sel], labels.widths[ip], atol=1e-7)
        assert np.allclose(grasps.depths[sel], labels.depths[idp], atol=1e-7)
    assert len(grasps) == expected_total
    strict = ds.load_grasps(7, 1, max_friction=0.1)
    assert 0 < len(strict) < len(grasps) and np.all(strict.scores >= 1.0 - 1e-6)
    capped = ds.load_grasps(7, 1, max_per_object=5)
    assert len(capped) == 10
    assert np.array_equal(capped.translations, ds.load_grasps(7, 1, max_per_object=5).translations)  # fixed subset
    points, normals = ds.object_model(4)
    assert points.shape == normals.shape and points.shape[1] == 3
    assert np.allclose(np.linalg.norm(normals, axis=1), 1, atol=1e-4)
    assert np.abs(points).max(axis=0) == pytest.approx([0.015, 0.025, 0.035], abs=1e-6)


def test_layout_pickles_for_loader_workers(written) -> None:
    import pickle

    root, _, _ = written
    ds = GraspNetLayout(root)
    ds.load_grasps(7, 0)
    clone = pickle.loads(pickle.dumps(ds))
    assert np.array_equal(clone.load_grasps(7, 0).translations, ds.load_grasps(7, 0).translations)


def test_write_refuses_existing_scene(written) -> None:
    root, record, _ = written
    with pytest.raises(FileExistsError, match="scene_0007"):
        write_scene(root, record)


def test_errors_name_the_file(written, tmp_path) -> None:
    import shutil

    root, _, _ = written
    copy = tmp_path / "copy"
    shutil.copytree(root, copy)
    ds = GraspNetLayout(copy)
    cam = copy / "scenes" / "scene_0007" / "realsense"
    (cam / "depth" / "0001.png").write_bytes(b"\x89PNG broken")
    with pytest.raises(DatasetError, match="depth/0001.png"):
        ds.load_view(7, 1)
    (cam / "meta" / "0000.mat").unlink()
    with pytest.raises(DatasetError, match="meta/0000.mat"):
        ds.load_view(7, 0)
    (copy / "collision_label" / "scene_0007" / "collision_labels.npz").write_bytes(b"garbage")
    with pytest.raises(DatasetError, match="collision_labels.npz"):
        ds.load_grasps(7, 1)
    coll = "collision_label/scene_0007/collision_labels.npz"
    shutil.copy(root / coll, copy / coll)
    (copy / "grasp_label" / "011_labels.npz").unlink()
    with pytest.raises(DatasetError, match="011_labels.npz"):
        GraspNetLayout(copy).load_grasps(7, 1)
    with pytest.raises(DatasetError, match="models/099/nontextured.ply"):
        ds.object_model(99)
    with pytest.raises(DatasetError, match="scenes"):
        GraspNetLayout(tmp_path / "nothing")
    # A hidden temporary (unfinished) scene directory is not a scene.
    (copy / "scenes" / ".tmp_scene_0008_123").mkdir()
    assert ds.scene_ids() == [7]


def test_large_object_ids_keep_16_bit_labels(tmp_path) -> None:
    rng = np.random.default_rng(1)
    labels = [rng.integers(0, 302, (H, W)).astype(np.int32)]
    record = SceneRecord(
        scene_id=3,
        object_ids=[300],
        object_poses=_pose(rng, 0.03)[None],
        camera_poses=look_at([0.3, 0.1, 0.4], [0, 0, 0])[None],
        intrinsic_matrix=intrinsic_matrix(realsense_intrinsics(W, H)),
        rgb=[np.zeros((H, W, 3), np.uint8)],
        depth=[np.zeros((H, W), np.uint16)],
        label=labels,
        collision=[np.zeros((0, 12, 4), bool)],
    )
    write_scene(tmp_path, record)
    view = GraspNetLayout(tmp_path).load_view(3, 0)
    assert np.array_equal(view.segmentation, labels[0])  # no uint8 wrap-around
