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
from pathlib import Path

import numpy as np
from e3grasp_client.grasps import Grasps

from model.graspnet_views import GRASPNET_SPLITS, DatasetError, GraspNetViews, ViewSample
from training.graspnet_labels import DenseLabelError, DenseLabels, subset_indices
from training.labels.antipodal import LABEL_FORMAT, LabelFileError, ObjectGrasps

# The view reader lives in model/ (int8 calibration reads frames); these names stay importable from here.
__all__ = ["GRASPNET_SPLITS", "DatasetError", "GraspNetLayout", "ViewSample"]


class GraspNetLayout(GraspNetViews):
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
        super().__init__(root, camera)
        self._labels: dict[int, object] = {}
        self._scene_collision = functools.lru_cache(maxsize=32)(self._read_scene_collision)

    def object_id_list(self, scene_id: int) -> list[int]:
        """``object_id_list.txt``: the scene's objects, in collision-label order."""
        path = self.scene_dir(scene_id) / "object_id_list.txt"
        if not path.is_file():
            raise DatasetError(f"file not found: {path}")
        try:
            return [int(line) for line in path.read_text().split()]
        except ValueError as exc:
            raise DatasetError(f"unreadable object list {path}: {exc}") from None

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
