"""Tiny analytic tabletop scenes (boxes and cylinders) as an in-memory dataset, for tests and smoke runs.

Each scene stands a few primitives on a table (table frame: z up, top face z = 0) and renders RGB-D
views by z-buffer splatting dense surface points; it knows its exact object models, poses and
analytic good grasps. :class:`ToyLayout` offers the subset of the GraspNet dataset-reader API the
evaluator uses (``scene_ids``, ``view_ids``, ``load_view``, ``object_model``), so the evaluator and
the baseline run on it exactly as on a dataset directory.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from e3grasp_client.grasps import Grasps

from model.types import CameraIntrinsics
from training.eval.primitives import box_surface, cylinder_surface

__all__ = ["ToyLayout", "ToyObject", "ToyView", "make_toy_scene"]

SPACING = 0.0015  # surface sampling of the object models (m)


@dataclass
class ToyObject:
    """A primitive standing on the table: ``kind`` is "box" (size) or "cylinder" (radius, height)."""

    object_id: int
    kind: str
    size: tuple[float, float, float]
    pose_table: np.ndarray  # (4, 4) object -> table

    def surface(self) -> tuple[np.ndarray, np.ndarray]:
        """Model points and normals in the object frame."""
        if self.kind == "box":
            return box_surface(self.size, SPACING)
        return cylinder_surface(self.size[0], self.size[2], SPACING)


@dataclass
class ToyView:
    """One rendered view, with the attributes of the dataset reader's ``ViewSample``."""

    rgb: np.ndarray
    depth: np.ndarray
    depth_scale: float
    intrinsics: CameraIntrinsics
    segmentation: np.ndarray
    camera_pose: np.ndarray  # (4, 4) camera -> table
    object_ids: list[int]
    object_poses: np.ndarray  # (K, 4, 4) object -> camera
    table_pose: np.ndarray = field(default_factory=lambda: np.eye(4))  # table -> camera


def _look_at(eye: np.ndarray, target: np.ndarray) -> np.ndarray:
    """Camera -> table pose of an OpenCV camera at ``eye`` looking at ``target`` (image up ≈ table +y)."""
    z = target - eye
    z /= np.linalg.norm(z)
    x = np.cross(z, [0.0, 1.0, 0.0])
    if np.linalg.norm(x) < 1e-6:
        x = np.array([1.0, 0.0, 0.0])
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    pose = np.eye(4)
    pose[:3, :3] = np.stack([x, y, z], axis=1)
    pose[:3, 3] = eye
    return pose


def _rot_z(angle: float) -> np.ndarray:
    c, s = math.cos(angle), math.sin(angle)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


class ToyScene:
    """A handful of primitives on a table, with cameras on a ring above it."""

    def __init__(self, objects: list[ToyObject], n_views: int = 2, image_size: tuple[int, int] = (240, 320)):
        self.objects = objects
        self.image_size = image_size
        h, w = image_size
        self.intrinsics = CameraIntrinsics(fx=0.9 * w, fy=0.9 * w, cx=w / 2 - 0.5, cy=h / 2 - 0.5)
        self.camera_poses = []
        for k in range(n_views):
            azimuth = 2 * math.pi * k / max(n_views, 1)
            eye = np.array([0.25 * math.sin(azimuth), -0.25 * math.cos(azimuth), 0.5])
            self.camera_poses.append(_look_at(eye, np.array([0.0, 0.0, 0.03])))

    def table_grasps(self) -> Grasps:
        """Analytic good grasps (all μ = 0.2 antipodal, collision-free) in the table frame."""
        parts = [_object_grasps(o) for o in self.objects]
        return Grasps.concatenate(parts) if parts else Grasps.empty("table")

    def render(self, view: int) -> ToyView:
        """Z-buffer render of view ``view``: uint16 depth (mm), RGB, segmentation (0 table, id + 1)."""
        cam_to_table = self.camera_poses[view]
        table_to_cam = np.linalg.inv(cam_to_table)
        h, w = self.image_size
        k = self.intrinsics
        depth = _table_depth(table_to_cam, k, h, w)
        seg = np.where(depth > 0, 0, -1).astype(np.int64)
        rgb = np.full((h, w, 3), 180, dtype=np.uint8)
        poses = []
        for obj in self.objects:
            pose = table_to_cam @ obj.pose_table
            poses.append(pose)
            points, _ = obj.surface()
            cam = points @ pose[:3, :3].T + pose[:3, 3]
            u = np.round(k.fx * cam[:, 0] / cam[:, 2] + k.cx).astype(np.int64)
            v = np.round(k.fy * cam[:, 1] / cam[:, 2] + k.cy).astype(np.int64)
            inside = (u >= 0) & (u < w) & (v >= 0) & (v < h) & (cam[:, 2] > 0)
            u, v, z = u[inside], v[inside], cam[inside, 2]
            # Nearest first, so the first write per pixel wins under np.unique's first index.
            order = np.argsort(z)
            pix = v[order] * w + u[order]
            first, idx = np.unique(pix, return_index=True)
            zs = z[order][idx]
            flat = depth.reshape(-1)
            closer = (flat[first] <= 0) | (zs < flat[first])
            flat[first[closer]] = zs[closer]
            seg.reshape(-1)[first[closer]] = obj.object_id + 1
            colour = np.array([40 + 37 * obj.object_id % 200, 90, 200 - 23 * obj.object_id % 150])
            rgb.reshape(-1, 3)[first[closer]] = colour.astype(np.uint8)
        depth_mm = np.round(np.clip(depth, 0.0, 60.0) * 1000).astype(np.uint16)
        return ToyView(
            rgb=rgb,
            depth=depth_mm,
            depth_scale=0.001,
            intrinsics=self.intrinsics,
            segmentation=np.maximum(seg, 0),
            camera_pose=cam_to_table,
            object_ids=[o.object_id for o in self.objects],
            object_poses=np.stack(poses) if poses else np.zeros((0, 4, 4)),
            table_pose=table_to_cam,
        )


def _table_depth(table_to_cam: np.ndarray, k: CameraIntrinsics, h: int, w: int) -> np.ndarray:
    """Depth of the infinite table plane z = 0 per pixel (0 where the ray misses it)."""
    v, u = np.mgrid[0:h, 0:w].astype(np.float64)
    rays = np.stack([(u - k.cx) / k.fx, (v - k.cy) / k.fy, np.ones_like(u)], axis=-1)
    normal = table_to_cam[:3, 2]  # table +z in camera coordinates
    origin = table_to_cam[:3, 3]
    denom = rays @ normal
    with np.errstate(divide="ignore", invalid="ignore"):
        depth = (origin @ normal) / denom
    return np.where(np.isfinite(depth) & (depth > 0), depth, 0.0)


def _grasp_frame(approach: np.ndarray, closing: np.ndarray) -> np.ndarray:
    return np.stack([approach, closing, np.cross(approach, closing)], axis=1)


def _object_grasps(obj: ToyObject) -> Grasps:
    """Good grasps of one primitive in the table frame."""
    rot = obj.pose_table[:3, :3]
    centre = obj.pose_table[:3, 3]
    top = centre + rot[:, 2] * obj.size[2] / 2
    down = -rot[:, 2]
    rotations, translations, widths, depths = [], [], [], []
    if obj.kind == "cylinder":
        radius = obj.size[0]
        for k in range(5):  # top-down, closing through the axis, 36° apart
            closing = rot @ np.array([math.cos(k * math.pi / 5), math.sin(k * math.pi / 5), 0.0])
            rotations.append(_grasp_frame(down, closing))
            translations.append(top)
            widths.append(2 * radius + 0.02)
            depths.append(0.02)
        for k in range(6):  # side grasps at mid height from six directions
            approach = rot @ np.array([math.cos(k * math.pi / 3), math.sin(k * math.pi / 3), 0.0])
            closing = np.cross(rot[:, 2], approach)
            rotations.append(_grasp_frame(approach, closing))
            translations.append(centre - radius * approach)
            widths.append(2 * radius + 0.02)
            depths.append(radius)
    else:
        sx, sy, _ = obj.size
        narrow = 0 if sx <= sy else 1
        closing_top = rot[:, narrow]
        for depth in (0.015, 0.03):  # top-down across the narrow side
            rotations.append(_grasp_frame(down, closing_top))
            translations.append(top)
            widths.append(obj.size[narrow] + 0.02)
            depths.append(depth)
        wide = 1 - narrow
        for sign in (1.0, -1.0):  # side grasps through the wide faces, closing across the narrow side
            approach = -sign * rot[:, wide]
            rotations.append(_grasp_frame(approach, closing_top))
            translations.append(centre + sign * rot[:, wide] * obj.size[wide] / 2)
            widths.append(obj.size[narrow] + 0.02)
            depths.append(min(obj.size[wide] / 2, 0.04))
    n = len(rotations)
    return Grasps(
        np.ones(n),
        np.minimum(widths, 0.1),
        np.array(translations),
        np.array(rotations),
        depths=np.array(depths),
        object_ids=obj.object_id,
        frame_id="table",
    )


def make_toy_scene(seed: int, n_objects: int = 4, n_views: int = 2, first_id: int = 0) -> ToyScene:
    """A random scene of boxes and cylinders (ids first_id, first_id + 1, …) on a grid of table spots."""
    if not 1 <= n_objects <= 9:
        raise ValueError(f"n_objects must be in [1, 9], got {n_objects}")
    rng = np.random.default_rng(seed)
    spots = [(x, y) for x in (-0.12, 0.0, 0.12) for y in (-0.12, 0.0, 0.12)]
    chosen = rng.permutation(len(spots))[:n_objects]
    objects = []
    for k, spot in enumerate(chosen):
        object_id = first_id + k
        pose = np.eye(4)
        if k % 2 == 0:
            radius, height = rng.uniform(0.018, 0.03), rng.uniform(0.05, 0.10)
            kind, size = "cylinder", (radius, radius, height)
        else:
            kind, size = "box", (rng.uniform(0.03, 0.05), rng.uniform(0.05, 0.07), rng.uniform(0.05, 0.10))
        pose[:3, :3] = _rot_z(rng.uniform(0, math.pi))
        pose[:3, 3] = [spots[spot][0], spots[spot][1], size[2] / 2]
        objects.append(ToyObject(object_id, kind, size, pose))
    return ToyScene(objects, n_views=n_views)


class ToyLayout:
    """In-memory dataset of toy scenes with the dataset reader's API (scene ids 0 … n − 1).

    Scene s holds objects s · n_objects … (s + 1) · n_objects − 1, so object ids are global as in
    GraspNet-1Billion.
    """

    def __init__(self, n_scenes: int = 2, n_objects: int = 4, n_views: int = 2, seed: int = 0) -> None:
        self.scenes = [make_toy_scene(seed + s, n_objects, n_views, first_id=s * n_objects) for s in range(n_scenes)]
        self._models = {o.object_id: o for scene in self.scenes for o in scene.objects}
        self.camera = "toy"

    def scene_ids(self, split: str | None = None) -> list[int]:  # noqa: ARG002 - one split only
        """All scene ids (toy scenes have no split)."""
        return list(range(len(self.scenes)))

    def view_ids(self, scene_id: int) -> list[int]:
        """View (annotation) ids of a scene."""
        return list(range(len(self.scenes[scene_id].camera_poses)))

    def load_view(self, scene_id: int, ann_id: int) -> ToyView:
        """Render one view."""
        return self.scenes[scene_id].render(ann_id)

    def object_model(self, object_id: int) -> tuple[np.ndarray, np.ndarray]:
        """Surface points and normals of an object (object frame); ids are unique across scenes."""
        return self._models[object_id].surface()

    def load_grasps(
        self,
        scene_id: int,
        ann_id: int,
        max_per_object: int | None = None,
        max_friction: float = 1.2,  # noqa: ARG002 - every analytic grasp has μ = 0.2
    ) -> Grasps:
        """The analytic good grasps of the scene in this view's camera frame (score 1.1 − μ = 0.9)."""
        scene = self.scenes[scene_id]
        table_to_cam = np.linalg.inv(scene.camera_poses[ann_id])
        grasps = scene.table_grasps().transformed(table_to_cam, "camera")
        grasps.scores = np.full(len(grasps), 0.9)
        if max_per_object is not None:
            keep = np.concatenate(
                [np.flatnonzero(grasps.object_ids == i)[:max_per_object] for i in np.unique(grasps.object_ids)]
            )
            grasps = grasps[np.sort(keep)]
        return grasps
