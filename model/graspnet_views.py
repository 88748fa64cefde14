"""Scenes and views of a dataset in the GraspNet-1Billion directory layout: frames, intrinsics, camera poses.

The view half of ``training.dataset.GraspNetLayout`` (which adds grasp labels and object models), here so
that the model's int8 calibration (``model/precision.py``) can read frames without importing ``training``.
Layout and file formats: ``training/synth/README.md``.
"""

from __future__ import annotations

import json
import re
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
import scipy.io

from model.types import CameraIntrinsics

# GraspNet-1Billion's official scene splits (graspnetAPI): used when a scene has no e3grasp_scene.json.
GRASPNET_SPLITS = {
    "train": range(100),
    "seen": range(100, 130),
    "similar": range(130, 160),
    "novel": range(160, 190),
}
_SCENE_DIR = re.compile(r"^scene_(\d{4})$")


class DatasetError(RuntimeError):
    """A dataset file is missing, unreadable or inconsistent; the message names the file."""


@dataclass
class ViewSample:
    """One RGB-D view with its ground truth.

    Attributes:
        rgb: (H, W, 3) uint8 RGB.
        depth: (H, W) uint16 raw depth; metres = depth * depth_scale, 0 = invalid.
        depth_scale: metres per depth unit (1 / factor_depth; 0.001 for ours and GraspNet's).
        intrinsics: pinhole intrinsics of this image.
        segmentation: (H, W) int32, 0 = table/background, else object id + 1 (GraspNet's label png).
        camera_pose: (4, 4) camera → table/world (table top z = 0, z up).
        object_ids: the objects of the scene, in meta order.
        object_poses: (K, 4, 4) object → camera.
        table_plane: (4,) plane (a, b, c, d) of the table top in the camera frame, a·x + b·y + c·z + d = 0,
            unit normal pointing up (away from the table).
    """

    rgb: np.ndarray
    depth: np.ndarray
    depth_scale: float
    intrinsics: CameraIntrinsics
    segmentation: np.ndarray
    camera_pose: np.ndarray
    object_ids: list[int]
    object_poses: np.ndarray
    table_plane: np.ndarray

    @property
    def table_height(self) -> float:
        """Signed distance of the camera centre above the table top (m)."""
        return float(self.table_plane[3])


def _read_png(path: Path, flags: int) -> np.ndarray:
    if not path.is_file():
        raise DatasetError(f"file not found: {path}")
    image = cv2.imread(str(path), flags)
    if image is None:
        raise DatasetError(f"unreadable image file: {path}")
    return image


def _read_npy(path: Path) -> np.ndarray:
    if not path.is_file():
        raise DatasetError(f"file not found: {path}")
    try:
        return np.load(path, allow_pickle=False)
    except Exception as exc:
        raise DatasetError(f"unreadable file {path}: {exc}") from None


class GraspNetViews:
    """Random access to the scenes and views of a dataset in the GraspNet-1Billion layout.

    Args:
        root: the dataset root (holds ``scenes/``).
        camera: camera sub-directory (``"realsense"`` or ``"kinect"``).
    """

    def __init__(self, root: str | Path, camera: str = "realsense") -> None:
        self.root = Path(root)
        self.camera = camera
        if not (self.root / "scenes").is_dir():
            raise DatasetError(f"not a GraspNet-layout dataset (no scenes/ directory): {self.root}")

    def __getstate__(self) -> dict:
        # Picklable for DataLoader workers started with "spawn": caches are rebuilt in each worker.
        return {"root": self.root, "camera": self.camera}

    def __setstate__(self, state: dict) -> None:
        self.__init__(state["root"], state["camera"])

    # ------------------------------------------------------------------ scenes and views
    def scene_dir(self, scene_id: int) -> Path:
        """``<root>/scenes/scene_XXXX``."""
        return self.root / "scenes" / f"scene_{int(scene_id):04d}"

    def camera_dir(self, scene_id: int) -> Path:
        """``<root>/scenes/scene_XXXX/<camera>``."""
        return self.scene_dir(scene_id) / self.camera

    def scene_info(self, scene_id: int) -> dict | None:
        """Our ``e3grasp_scene.json`` of a scene, or None for a real GraspNet scene."""
        path = self.scene_dir(scene_id) / "e3grasp_scene.json"
        if not path.is_file():
            return None
        try:
            return json.loads(path.read_text())
        except (OSError, ValueError) as exc:
            raise DatasetError(f"unreadable scene info {path}: {exc}") from None

    def scene_ids(self, split: str | None = None) -> list[int]:
        """Complete scenes present (hidden temporary directories are ignored), optionally of one split.

        A synthetic scene's split is the ``split`` in its ``e3grasp_scene.json`` (``train``, ``seen``,
        ``novel``); a real GraspNet scene's is the official range (train 0–99, seen 100–129, similar
        130–159, novel 160–189).
        """
        ids = sorted(int(m.group(1)) for p in (self.root / "scenes").iterdir() if (m := _SCENE_DIR.match(p.name)))
        if split is None:
            return ids
        out = []
        for scene_id in ids:
            info = self.scene_info(scene_id)
            if info is not None:
                if info.get("split") == split:
                    out.append(scene_id)
            elif split in GRASPNET_SPLITS and scene_id in GRASPNET_SPLITS[split]:
                out.append(scene_id)
        return out

    def view_ids(self, scene_id: int) -> list[int]:
        """Annotation ids (views) of a scene, from its ``rgb/`` directory."""
        rgb_dir = self.camera_dir(scene_id) / "rgb"
        if not rgb_dir.is_dir():
            raise DatasetError(f"scene has no {self.camera} views: {rgb_dir} not found")
        return sorted(int(p.stem) for p in rgb_dir.glob("*.png") if p.stem.isdigit())

    def _meta(self, scene_id: int, ann_id: int) -> dict:
        path = self.camera_dir(scene_id) / "meta" / f"{ann_id:04d}.mat"
        if not path.is_file():
            raise DatasetError(f"file not found: {path}")
        try:
            meta = scipy.io.loadmat(path)
            poses = np.asarray(meta["poses"], dtype=np.float64).reshape(3, 4, -1)
            k = np.asarray(meta["intrinsic_matrix"], dtype=np.float64).reshape(3, 3)
            factor = float(np.asarray(meta["factor_depth"]).reshape(-1)[0])
            ids = np.asarray(meta["cls_indexes"]).reshape(-1).astype(np.int64) - 1
        except Exception as exc:
            raise DatasetError(f"unreadable meta file {path}: {exc}") from None
        if poses.shape[2] != len(ids) or factor <= 0:
            raise DatasetError(f"inconsistent meta file {path}: {poses.shape[2]} poses for {len(ids)} objects")
        obj_poses = np.tile(np.eye(4), (len(ids), 1, 1))
        obj_poses[:, :3, :] = np.transpose(poses, (2, 0, 1))
        return {"poses": obj_poses, "K": k, "depth_scale": 1.0 / factor, "object_ids": [int(i) for i in ids]}

    def camera_pose(self, scene_id: int, ann_id: int) -> np.ndarray:
        """(4, 4) camera → table of one view: ``cam0_wrt_table @ camera_poses[ann_id]``."""
        cam_dir = self.camera_dir(scene_id)
        poses = _read_npy(cam_dir / "camera_poses.npy")
        align = _read_npy(cam_dir / "cam0_wrt_table.npy")
        if poses.ndim != 3 or poses.shape[1:] != (4, 4) or not 0 <= ann_id < len(poses) or align.shape != (4, 4):
            raise DatasetError(f"inconsistent camera poses in {cam_dir} for view {ann_id}")
        return align @ poses[ann_id]

    def load_view(self, scene_id: int, ann_id: int) -> ViewSample:
        """Load one view (images, intrinsics, poses, table plane).

        Raises:
            DatasetError: a file is missing, unreadable or inconsistent (the message names it).
        """
        cam_dir = self.camera_dir(scene_id)
        stem = f"{ann_id:04d}.png"
        bgr = _read_png(cam_dir / "rgb" / stem, cv2.IMREAD_COLOR)
        depth = _read_png(cam_dir / "depth" / stem, cv2.IMREAD_UNCHANGED)
        label = _read_png(cam_dir / "label" / stem, cv2.IMREAD_UNCHANGED)
        if depth.dtype != np.uint16 or depth.ndim != 2:
            raise DatasetError(f"depth image must be 16-bit single channel: {cam_dir / 'depth' / stem}")
        if label.ndim != 2 or label.shape != depth.shape or bgr.shape[:2] != depth.shape:
            raise DatasetError(f"image sizes differ between rgb/depth/label {stem} in {cam_dir}")
        meta = self._meta(scene_id, ann_id)
        k = meta["K"]
        pose = self.camera_pose(scene_id, ann_id)
        # Table top z = 0 in the table frame, normal +z: in the camera frame n = Rᵀ e_z, d = t_z.
        normal = pose[2, :3]
        plane = np.array([*normal, pose[2, 3]])
        return ViewSample(
            rgb=np.ascontiguousarray(bgr[..., ::-1]),
            depth=depth,
            depth_scale=meta["depth_scale"],
            intrinsics=CameraIntrinsics(k[0, 0], k[1, 1], k[0, 2], k[1, 2]),
            segmentation=label.astype(np.int32),
            camera_pose=pose,
            object_ids=meta["object_ids"],
            object_poses=meta["poses"],
            table_plane=plane,
        )
