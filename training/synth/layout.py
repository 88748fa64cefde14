"""Writer of the GraspNet-1Billion directory layout (one scene at a time, atomically).

::

    <root>/scenes/scene_XXXX/object_id_list.txt          object ids, one per line
    <root>/scenes/scene_XXXX/e3grasp_scene.json          ours only: split, seed, size, generator version
    <root>/scenes/scene_XXXX/<camera>/rgb/VVVV.png       8-bit RGB
    <root>/scenes/scene_XXXX/<camera>/depth/VVVV.png     16-bit depth in mm (factor_depth 1000)
    <root>/scenes/scene_XXXX/<camera>/label/VVVV.png     8-bit (16-bit if an id > 254), 0 = background, id + 1
    <root>/scenes/scene_XXXX/<camera>/meta/VVVV.mat      poses (3,4,K) object→camera, intrinsic_matrix,
                                                         factor_depth, cls_indexes (object id + 1)
    <root>/scenes/scene_XXXX/<camera>/annotations/VVVV.xml  object poses (GraspNet's xml schema)
    <root>/scenes/scene_XXXX/<camera>/camK.npy           3×3 intrinsics
    <root>/scenes/scene_XXXX/<camera>/camera_poses.npy   (V,4,4) camera v → camera 0
    <root>/scenes/scene_XXXX/<camera>/cam0_wrt_table.npy (4,4) camera 0 → table (z up, top at z = 0)
    <root>/collision_label/scene_XXXX/collision_labels.npz  arr_k: collision of object k's grasps
    <root>/grasp_label/NNN_labels.npz                    per-object grasps (format in README.md)
    <root>/models/NNN/nontextured.ply                    object mesh in its object frame

A scene is first written under hidden temporary directories and renamed into place when complete, so a
reader never sees a half-written scene (collision labels are renamed first, the scene directory last).
"""

from __future__ import annotations

import json
import os
import shutil
from dataclasses import dataclass, field
from pathlib import Path
from xml.etree import ElementTree

import cv2
import numpy as np
import scipy.io
import trimesh
from e3grasp_client.grasps import matrix_to_quaternion

FACTOR_DEPTH = 1000.0  # depth png units per metre (RealSense: 1 mm)


def scene_name(scene_id: int) -> str:
    """``scene_XXXX``."""
    return f"scene_{int(scene_id):04d}"


@dataclass
class SceneRecord:
    """Everything written for one scene (arrays in the table/world frame unless noted)."""

    scene_id: int
    object_ids: list[int]
    object_poses: np.ndarray  # (K, 4, 4) object → world
    camera_poses: np.ndarray  # (V, 4, 4) camera → world (OpenCV axes)
    intrinsic_matrix: np.ndarray  # (3, 3)
    rgb: list[np.ndarray]  # V × (H, W, 3) uint8
    depth: list[np.ndarray]  # V × (H, W) uint16, mm
    label: list[np.ndarray]  # V × (H, W) integer, 0 = background, object id + 1
    collision: list[np.ndarray]  # K × (P, A, D) bool
    info: dict = field(default_factory=dict)


def write_scene(root: str | Path, record: SceneRecord, camera: str = "realsense") -> Path:
    """Write one scene atomically; returns its final directory.

    Raises:
        FileExistsError: the scene is already complete (resume logic should have skipped it).
    """
    root = Path(root)
    name = scene_name(record.scene_id)
    final_scene = root / "scenes" / name
    final_coll = root / "collision_label" / name
    if final_scene.exists():
        raise FileExistsError(f"scene already exists: {final_scene}")
    tag = f".tmp_{name}_{os.getpid()}"
    tmp_scene = root / "scenes" / tag
    tmp_coll = root / "collision_label" / tag
    for tmp in (tmp_scene, tmp_coll):
        shutil.rmtree(tmp, ignore_errors=True)
        tmp.mkdir(parents=True)
    try:
        _write_scene_files(tmp_scene, record, camera)
        np.savez_compressed(
            tmp_coll / "collision_labels.npz", **{f"arr_{k}": c for k, c in enumerate(record.collision)}
        )
        if final_coll.exists():  # left by a run that died between the two renames
            shutil.rmtree(final_coll)
        os.rename(tmp_coll, final_coll)
        os.rename(tmp_scene, final_scene)
    except BaseException:
        shutil.rmtree(tmp_scene, ignore_errors=True)
        shutil.rmtree(tmp_coll, ignore_errors=True)
        raise
    return final_scene


def _write_scene_files(scene_dir: Path, record: SceneRecord, camera: str) -> None:
    cam_dir = scene_dir / camera
    for sub in ("rgb", "depth", "label", "meta", "annotations"):
        (cam_dir / sub).mkdir(parents=True)
    (scene_dir / "object_id_list.txt").write_text("".join(f"{i}\n" for i in record.object_ids))
    (scene_dir / "e3grasp_scene.json").write_text(json.dumps(record.info, indent=1, sort_keys=True) + "\n")
    cam0 = record.camera_poses[0]
    np.save(cam_dir / "camK.npy", record.intrinsic_matrix.astype(np.float64))
    np.save(cam_dir / "cam0_wrt_table.npy", cam0.astype(np.float64))
    np.save(cam_dir / "camera_poses.npy", (np.linalg.inv(cam0)[None] @ record.camera_poses).astype(np.float64))
    cls_indexes = np.asarray(record.object_ids, dtype=np.float64).reshape(1, -1) + 1
    # GraspNet's label png is 8-bit (88 objects); object lists with ids above 254 need 16 bits, never a wrap.
    label_dtype = np.uint8 if max(record.object_ids, default=0) + 1 <= 255 else np.uint16
    for v, camera_pose in enumerate(record.camera_poses):
        stem = f"{v:04d}"
        _imwrite(cam_dir / "rgb" / f"{stem}.png", np.ascontiguousarray(record.rgb[v][..., ::-1]))
        _imwrite(cam_dir / "depth" / f"{stem}.png", record.depth[v].astype(np.uint16))
        _imwrite(cam_dir / "label" / f"{stem}.png", record.label[v].astype(label_dtype))
        obj_to_cam = np.linalg.inv(camera_pose)[None] @ record.object_poses  # (K, 4, 4)
        scipy.io.savemat(
            cam_dir / "meta" / f"{stem}.mat",
            {
                "poses": np.transpose(obj_to_cam[:, :3, :], (1, 2, 0)),
                "intrinsic_matrix": record.intrinsic_matrix,
                "factor_depth": np.array([[FACTOR_DEPTH]]),
                "cls_indexes": cls_indexes,
            },
        )
        _write_annotation(cam_dir / "annotations" / f"{stem}.xml", record.object_ids, obj_to_cam)


def _imwrite(path: Path, image: np.ndarray) -> None:
    if not cv2.imwrite(str(path), image):
        raise OSError(f"could not write {path}")


def _write_annotation(path: Path, object_ids: list[int], poses: np.ndarray) -> None:
    top = ElementTree.Element("scene")
    for object_id, pose in zip(object_ids, poses, strict=True):
        obj = ElementTree.SubElement(top, "obj")
        ElementTree.SubElement(obj, "obj_id").text = str(object_id)
        ElementTree.SubElement(obj, "obj_name").text = f"{object_id:03d}.ply"
        ElementTree.SubElement(obj, "obj_path").text = f"models/{object_id:03d}/nontextured.ply"
        ElementTree.SubElement(obj, "pos_in_world").text = " ".join(f"{x:.6f}" for x in pose[:3, 3])
        x, y, z, w = matrix_to_quaternion(pose[None, :3, :3])[0]
        ElementTree.SubElement(obj, "ori_in_world").text = f"{w:.6f} {x:.6f} {y:.6f} {z:.6f}"  # w x y z
    ElementTree.indent(top)
    ElementTree.ElementTree(top).write(path, encoding="unicode")


def write_model(root: str | Path, object_id: int, mesh: trimesh.Trimesh) -> Path:
    """Write ``models/NNN/nontextured.ply`` once (atomic; other workers may write the same file)."""
    path = Path(root) / "models" / f"{int(object_id):03d}" / "nontextured.ply"
    if not path.is_file():
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp = path.with_name(f".nontextured.tmp{os.getpid()}.ply")
        mesh.export(tmp)
        os.replace(tmp, path)
    return path
