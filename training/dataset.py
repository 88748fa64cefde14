"""Reader of the GraspNet-1Billion directory layout: our synthetic scenes and the real dataset alike.

Layout and file formats: ``training/synth/README.md``. One reader serves both sources:

* scenes, views, RGB / depth / label PNGs, ``meta/VVVV.mat``, ``camera_poses.npy``, ``cam0_wrt_table.npy``
  and ``collision_label/scene_XXXX/collision_labels.npz`` are read the same way for both;
* ``grasp_label/NNN_labels.npz`` is read in either GraspNet's dense format (``points``, ``offsets``
  (N, 300, 12, 4, 3) = in-plane angle / depth / width, ``scores`` = μ, −1 = none, views = graspnetAPI's 300
  Fibonacci views; ``training.graspnet_labels``) or ours (``format = "e3grasp-antipodal-v1"``, see
  ``training.labels.antipodal``).

Grasp scores follow graspnetAPI's ``loadGrasp``: a grasp is kept when it is force-closure at the
requested friction (0 < μ ≤ max_friction; our exactly antipodal grasps have μ = 0 and are kept too) and
collision-free in the scene, and its score is ``1.1 − μ`` (so scores lie in [−0.1, 1.1], higher is better).
"""

from __future__ import annotations

import functools
import json
import re
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
import scipy.io
from e3grasp_client.grasps import Grasps

from model.types import CameraIntrinsics
from training.graspnet_labels import DenseLabelError, DenseLabels, subset_indices
from training.labels.antipodal import LABEL_FORMAT, LabelFileError, ObjectGrasps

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


class GraspNetLayout:
    """Random access to a dataset in the GraspNet-1Billion layout.

    Args:
        root: the dataset root (holds ``scenes/``, ``grasp_label/``, ``collision_label/``, ``models/``).
        camera: camera sub-directory (``"realsense"`` or ``"kinect"``).

    Example:
        >>> ds = GraspNetLayout("data/synth")  # doctest: +SKIP
        >>> view = ds.load_view(ds.scene_ids("train")[0], 0)  # doctest: +SKIP
        >>> grasps = ds.load_grasps(0, 0, max_per_object=100)  # doctest: +SKIP
    """

    def __init__(self, root: str | Path, camera: str = "realsense") -> None:
        self.root = Path(root)
        self.camera = camera
        if not (self.root / "scenes").is_dir():
            raise DatasetError(f"not a GraspNet-layout dataset (no scenes/ directory): {self.root}")
        self._labels: dict[int, object] = {}
        self._scene_collision = functools.lru_cache(maxsize=32)(self._read_scene_collision)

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

    def object_id_list(self, scene_id: int) -> list[int]:
        """``object_id_list.txt``: the scene's objects, in collision-label order."""
        path = self.scene_dir(scene_id) / "object_id_list.txt"
        if not path.is_file():
            raise DatasetError(f"file not found: {path}")
        try:
            return [int(line) for line in path.read_text().split()]
        except ValueError as exc:
            raise DatasetError(f"unreadable object list {path}: {exc}") from None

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

    # ------------------------------------------------------------------ labels
    def _object_labels(self, object_id: int):
        if object_id not in self._labels:
            path = self.root / "grasp_label" / f"{object_id:03d}_labels.npz"
            if not path.is_file():
                raise DatasetError(f"grasp label file not found: {path}")
            try:
                with np.load(path, allow_pickle=False) as data:
                    ours = "format" in data.files and str(data["format"]) == LABEL_FORMAT
            except Exception as exc:
                raise DatasetError(f"unreadable grasp label file {path}: {exc}") from None
            if ours:
                try:
                    lab = ObjectGrasps.load(path)
                except LabelFileError as exc:
                    raise DatasetError(str(exc)) from None
                self._labels[object_id] = (lab, lab.rotations())
            else:
                try:
                    dense = DenseLabels.load(path)
                except DenseLabelError as exc:
                    raise DatasetError(str(exc)) from None
                self._labels[object_id] = dense
        return self._labels[object_id]

    def _read_scene_collision(self, scene_id: int) -> list[np.ndarray]:
        path = self.root / "collision_label" / f"scene_{scene_id:04d}" / "collision_labels.npz"
        if not path.is_file():
            raise DatasetError(f"collision label file not found: {path}")
        try:
            with np.load(path, allow_pickle=False) as data:
                return [data[f"arr_{k}"].astype(bool) for k in range(len(data.files))]
        except Exception as exc:
            raise DatasetError(f"unreadable collision label file {path}: {exc}") from None

    def load_grasps(
        self, scene_id: int, ann_id: int, max_per_object: int | None = None, max_friction: float = 1.2
    ) -> Grasps:
        """Ground-truth grasps of one view, in that view's camera frame.

        Args:
            scene_id: scene.
            ann_id: view.
            max_per_object: keep at most this many per object (a random subset, fixed per scene/view/object).
            max_friction: force-closure threshold μ; grasps with μ above it are dropped.

        Returns:
            Collision-free, force-closure grasps with ``score = 1.1 − μ`` (GraspNet's convention),
            widths, depths, heights (0.02) and ``object_ids`` set; ``frame_id = "camera"``. As graspnetAPI's
            ``loadGrasp``, grasps of every object of the scene are returned, also occluded or out-of-view
            ones: filter against the view's depth / segmentation when building image targets.
        """
        meta = self._meta(scene_id, ann_id)
        scene_objects = self.object_id_list(scene_id)
        collisions = self._scene_collision(scene_id)
        if len(collisions) != len(scene_objects):
            raise DatasetError(
                f"collision labels of scene {scene_id} hold {len(collisions)} objects, "
                f"object_id_list.txt {len(scene_objects)}"
            )
        parts = []
        for object_id, pose in zip(meta["object_ids"], meta["poses"], strict=True):
            if object_id not in scene_objects:
                raise DatasetError(f"object {object_id} of meta {scene_id}/{ann_id} is not in object_id_list.txt")
            collision = collisions[scene_objects.index(object_id)]
            rng = np.random.default_rng([scene_id, ann_id, object_id])
            rows = self._object_grasps(object_id, collision, max_friction, max_per_object, rng)
            if rows is None:
                continue
            scores, widths, depths, centers, rotations = rows
            parts.append(
                (
                    scores,
                    widths,
                    depths,
                    centers @ pose[:3, :3].T + pose[:3, 3],
                    pose[:3, :3][None] @ rotations,
                    np.full(len(scores), object_id),
                )
            )
        if not parts:
            return Grasps.empty(frame_id="camera")
        cols = [np.concatenate(c) for c in zip(*parts, strict=True)]
        return Grasps(
            scores=cols[0],
            widths=cols[1],
            depths=cols[2],
            translations=cols[3],
            rotations=cols[4],
            heights=0.02,
            object_ids=cols[5],
            frame_id="camera",
        )

    def _object_grasps(self, object_id, collision, max_friction, max_per_object, rng):
        labels = self._object_labels(object_id)
        if isinstance(labels, tuple):
            lab, rot = labels
            if collision.shape != lab.grid_shape:
                raise DatasetError(
                    f"collision labels of object {object_id} have shape {collision.shape}, labels {lab.grid_shape}"
                )
            ok = (lab.friction >= 0) & (lab.friction <= max_friction)
            mask = ok[:, None, None] & ~collision
            ip, ia, idp = np.nonzero(mask)
            keep = subset_indices(len(ip), max_per_object, rng)
            ip, ia, idp = ip[keep], ia[keep], idp[keep]
            if len(ip) == 0:
                return None
            rotations = rot[ip, ia]
            depths = lab.depths[idp].astype(np.float64)
            # Our pair labels store the jaw line (the contacts' midpoint). GraspNet's evaluator closes the
            # jaws at the fingertips, t + depth·approach, so the grasp point is the jaw line moved back by
            # depth along the approach. (The stored collision flags were computed with the gripper `depth`
            # deeper; the retracted gripper lies inside that gripper's fingers + palm + approach corridor,
            # so a pose labelled free stays free.)
            centers = lab.points[ip].astype(np.float64) - depths[:, None] * rotations[:, :, 0]
            return (
                1.1 - lab.friction[ip].astype(np.float64),
                lab.widths[ip].astype(np.float64),
                depths,
                centers,
                rotations,
            )
        dense: DenseLabels = labels
        if collision.shape != dense.friction.shape:
            raise DatasetError(
                f"collision labels of object {object_id} have shape {collision.shape}, labels {dense.friction.shape}"
            )
        return dense.grasps(collision, max_friction, max_per_object, rng)

    # ------------------------------------------------------------------ models
    @functools.lru_cache(maxsize=512)  # noqa: B019 - one layout object lives for a whole training run
    def object_model(self, object_id: int, num_points: int = 20000) -> tuple[np.ndarray, np.ndarray]:
        """Object surface points and outward normals in the object frame: (P, 3), (P, 3) float32.

        Read from ``models/NNN/nontextured.ply``: a mesh is sampled uniformly (fixed seed), a point cloud
        is returned as stored.
        """
        import trimesh

        path = self.root / "models" / f"{int(object_id):03d}" / "nontextured.ply"
        if not path.is_file():
            raise DatasetError(f"object model not found: {path}")
        try:
            geom = trimesh.load(path, process=False)
        except Exception as exc:
            raise DatasetError(f"unreadable object model {path}: {exc}") from None
        if isinstance(geom, trimesh.Trimesh) and len(geom.faces):
            points, faces = trimesh.sample.sample_surface(geom, num_points, seed=int(object_id))
            normals = geom.face_normals[faces]
        else:
            points = np.asarray(geom.vertices)
            normals = _ply_normals(geom, len(points))
        return points.astype(np.float32), normals.astype(np.float32)


def _ply_normals(geom, count: int) -> np.ndarray:
    """Per-vertex normals of a point-cloud PLY (nx, ny, nz properties), or zeros when absent."""
    raw = geom.metadata.get("_ply_raw", {}).get("vertex", {}).get("data")
    if raw is not None and all(k in raw.dtype.names for k in ("nx", "ny", "nz")):
        return np.stack([raw["nx"], raw["ny"], raw["nz"]], axis=1).astype(np.float64)
    return np.zeros((count, 3))
