"""Cluttered tabletop scenes with pybullet (DIRECT): drop objects into a pen, settle, render views.

Settling follows data-feasibility.md §2: objects fall from 15–45 cm at random orientations into a
temporary 36 × 36 cm pen of four static walls (without it balls and cans roll away), 1/240 s steps, a
stillness check every 60 steps after 1 s (max |v| + 0.1 |ω| < 5 mm/s) capped at 10 s; then the pen is
removed and the scene steps 0.5 s more. Collision shapes are the objects' convex hulls (see
:func:`collision_hull_path` for why not VHACD), cached on disk.
Rendering is pybullet's TinyRenderer: RGB, z-depth and body ids in one call.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pybullet

from model.types import CameraIntrinsics
from training.synth.camera import gl_projection, gl_view
from training.synth.objects import ObjectLibrary

NEAR, FAR = 0.1, 2.0
PEN_HALF = 0.18
TIME_STEP = 1.0 / 240.0


@dataclass
class RenderedView:
    """One rendered camera view (before noise and quantisation)."""

    rgb: np.ndarray  # (H, W, 3) uint8
    depth_m: np.ndarray  # (H, W) float64 z-depth, 0 = nothing hit
    segmentation: np.ndarray  # (H, W) int32: 0 = table/background/environment, object id + 1 else
    body_ids: np.ndarray | None = None  # (H, W) int32 pybullet body per pixel, -1 = nothing hit


def collision_hull_path(library: ObjectLibrary, object_id: int) -> Path:
    """Convex hull of an object's mesh for pybullet's collision shape (computed once, cached).

    VHACD decompositions (data-feasibility.md §2) cost 8–11 s per YCB object on the shared 2-core machine,
    which would dominate the run; the hull is exact for every object/table contact and only differs when
    one object settles *into* another's concavity (a bowl, a mug), where it rests on the hull instead.
    """
    path = library.cache_dir / "hulls" / f"{int(object_id):03d}.obj"
    if not path.is_file():
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp = path.with_name(f".{path.stem}.tmp{os.getpid()}.obj")
        library.mesh(object_id).convex_hull.export(tmp)
        os.replace(tmp, path)
    return path


class TabletopScene:
    """A pybullet DIRECT world with a table top at z = 0 and some objects.

    Args:
        library: where meshes come from.
        table_rgb: table colour (0–1).
    """

    def __init__(
        self,
        library: ObjectLibrary,
        table_rgb: tuple[float, float, float] = (0.6, 0.5, 0.4),
        table_half: tuple[float, float] = (1.0, 1.0),
        table_center: tuple[float, float] = (0.0, 0.0),
        floor_rgb: tuple[float, float, float] | None = None,
        floor_z: float = -0.75,
    ) -> None:
        self.library = library
        self.client = pybullet.connect(pybullet.DIRECT)
        pybullet.setGravity(0, 0, -9.81, physicsClientId=self.client)
        pybullet.setTimeStep(TIME_STEP, physicsClientId=self.client)
        self.bodies: list[int] = []
        self.object_ids: list[int] = []
        self.env_bodies: list[int] = []
        self.env_clouds: list[np.ndarray] = []  # world-frame surface points of the environment, for collisions
        self.colours: dict[int, tuple[float, float, float]] = {}
        half = [table_half[0], table_half[1], 0.02]
        self.table = self.add_box(half, [table_center[0], table_center[1], -half[2]], table_rgb, cloud=False)
        if floor_rgb is not None:  # a finite table stands on a floor, so its edges are visible
            self.add_box([3.0, 3.0, 0.01], [0.0, 0.0, floor_z - 0.01], floor_rgb, cloud=False)

    def add_box(
        self,
        half_extents: list[float],
        position: list[float],
        rgb: tuple[float, float, float],
        rotation: np.ndarray | None = None,
        cloud: bool = True,
        collide: bool = True,
    ) -> int:
        """Add a static environment box (no grasp labels, label 0); returns its body id.

        With ``cloud`` its surface is sampled (4 mm) into :attr:`env_clouds` so that the scene's grasp
        labels treat it as an obstacle.
        """
        quat = _matrix_to_xyzw(rotation) if rotation is not None else [0.0, 0.0, 0.0, 1.0]
        col = (
            pybullet.createCollisionShape(pybullet.GEOM_BOX, halfExtents=half_extents, physicsClientId=self.client)
            if collide
            else -1
        )
        vis = pybullet.createVisualShape(
            pybullet.GEOM_BOX, halfExtents=half_extents, rgbaColor=[*rgb, 1], physicsClientId=self.client
        )
        body = pybullet.createMultiBody(
            0, col, vis, basePosition=list(position), baseOrientation=quat, physicsClientId=self.client
        )
        self.env_bodies.append(body)
        self.colours[body] = tuple(float(c) for c in rgb)
        if cloud:
            r = rotation if rotation is not None else np.eye(3)
            self.env_clouds.append(box_surface_points(np.asarray(half_extents)) @ r.T + np.asarray(position))
        return body

    def add_static_object(self, object_id: int, pose: np.ndarray, rgb: tuple[float, float, float]) -> int:
        """Add an object mesh as unlabelled environment (a distractor on a shelf or a box)."""
        vis = pybullet.createVisualShape(
            pybullet.GEOM_MESH,
            fileName=str(self.library.mesh_path(object_id)),
            rgbaColor=[*rgb, 1],
            physicsClientId=self.client,
        )
        body = pybullet.createMultiBody(
            0,
            -1,
            vis,
            basePosition=pose[:3, 3].tolist(),
            baseOrientation=_matrix_to_xyzw(pose[:3, :3]),
            physicsClientId=self.client,
        )
        self.env_bodies.append(body)
        self.colours[body] = tuple(float(c) for c in rgb)
        return body

    def move_body(self, body: int, pose: np.ndarray) -> None:
        """Place a static body at a 4×4 pose (robot parts follow each view's camera)."""
        pybullet.resetBasePositionAndOrientation(
            body, pose[:3, 3].tolist(), _matrix_to_xyzw(pose[:3, :3]), physicsClientId=self.client
        )

    def close(self) -> None:
        """Disconnect the physics client."""
        if self.client >= 0:
            pybullet.disconnect(self.client)
            self.client = -1

    def __enter__(self) -> TabletopScene:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def add_object(self, object_id: int, pose: np.ndarray, rgb: tuple[float, float, float], mass: float = 0.1) -> int:
        """Add an object at a 4×4 object→world pose; returns the body id."""
        mesh_file = str(self.library.mesh_path(object_id))
        col = pybullet.createCollisionShape(
            pybullet.GEOM_MESH, fileName=str(collision_hull_path(self.library, object_id)), physicsClientId=self.client
        )
        vis = pybullet.createVisualShape(
            pybullet.GEOM_MESH, fileName=mesh_file, rgbaColor=[*rgb, 1], physicsClientId=self.client
        )
        quat = _matrix_to_xyzw(pose[:3, :3])
        body = pybullet.createMultiBody(
            mass, col, vis, basePosition=pose[:3, 3].tolist(), baseOrientation=quat, physicsClientId=self.client
        )
        pybullet.changeDynamics(
            body,
            -1,
            lateralFriction=0.8,
            rollingFriction=1e-3,
            spinningFriction=1e-3,
            linearDamping=0.1,
            angularDamping=0.1,
            physicsClientId=self.client,
        )
        self.bodies.append(body)
        self.object_ids.append(int(object_id))
        self.colours[body] = tuple(float(c) for c in rgb)
        return body

    def drop_objects(
        self, object_ids: list[int], rng: np.random.Generator, colours: np.ndarray, spread: float = 0.1
    ) -> None:
        """Drop objects from 15–45 cm at random orientations into a pen and settle them (see module doc)."""
        walls = self._add_pen()
        for k, object_id in enumerate(object_ids):
            pose = np.eye(4)
            pose[:3, :3] = _random_rotation(rng)
            z = 0.15 + 0.3 * k / max(len(object_ids), 1)
            pose[:3, 3] = [rng.uniform(-spread, spread), rng.uniform(-spread, spread), z]
            self.add_object(object_id, pose, tuple(colours[k]))
        self._settle(max_steps=2400, min_steps=240)
        for wall in walls:
            pybullet.removeBody(wall, physicsClientId=self.client)
        for _ in range(120):
            pybullet.stepSimulation(physicsClientId=self.client)

    def object_poses(self) -> np.ndarray:
        """(K, 4, 4) object→world poses of the objects, in insertion order."""
        poses = []
        for body in self.bodies:
            pos, quat = pybullet.getBasePositionAndOrientation(body, physicsClientId=self.client)
            pose = np.eye(4)
            pose[:3, :3] = np.array(pybullet.getMatrixFromQuaternion(quat)).reshape(3, 3)
            pose[:3, 3] = pos
            poses.append(pose)
        return np.stack(poses) if poses else np.zeros((0, 4, 4))

    def render(
        self,
        camera_pose: np.ndarray,
        intrinsics: CameraIntrinsics,
        width: int,
        height: int,
        light_dir=None,
        light: dict | None = None,
    ) -> RenderedView:
        """Render RGB, metric z-depth and object ids from an OpenCV camera→world pose.

        ``light`` passes TinyRenderer's light settings (``lightColor``, ``lightAmbientCoeff``, …).
        """
        view = gl_view(camera_pose)
        proj = gl_projection(intrinsics, width, height, NEAR, FAR)
        kwargs: dict = dict(light or {})
        if light_dir is not None:
            kwargs.update({"lightDirection": list(map(float, light_dir)), "shadow": 1})
        _, _, rgba, depth_buf, seg = pybullet.getCameraImage(
            width,
            height,
            viewMatrix=view.T.flatten().tolist(),
            projectionMatrix=proj.T.flatten().tolist(),
            renderer=pybullet.ER_TINY_RENDERER,
            physicsClientId=self.client,
            **kwargs,
        )
        rgba = np.asarray(rgba, dtype=np.uint8).reshape(height, width, 4)
        d = np.asarray(depth_buf, dtype=np.float64).reshape(height, width)
        depth = FAR * NEAR / (FAR - (FAR - NEAR) * d)
        depth[d >= 1.0 - 1e-7] = 0.0  # nothing hit
        seg = np.asarray(seg, dtype=np.int64).reshape(height, width)
        labels = np.zeros((height, width), dtype=np.int32)
        for body, object_id in zip(self.bodies, self.object_ids, strict=True):
            labels[seg == body] = object_id + 1
        body_ids = np.where(seg >= 0, seg & ((1 << 24) - 1), -1).astype(np.int32)
        return RenderedView(
            rgb=np.ascontiguousarray(rgba[..., :3]), depth_m=depth, segmentation=labels, body_ids=body_ids
        )

    def _add_pen(self) -> list[int]:
        walls = []
        for axis in range(2):
            for sign in (-1, 1):
                half = [0.01, PEN_HALF, 0.15] if axis == 0 else [PEN_HALF, 0.01, 0.15]
                pos = [0.0, 0.0, 0.15]
                pos[axis] = sign * (PEN_HALF + 0.01)
                shape = pybullet.createCollisionShape(pybullet.GEOM_BOX, halfExtents=half, physicsClientId=self.client)
                walls.append(pybullet.createMultiBody(0, shape, basePosition=pos, physicsClientId=self.client))
        return walls

    def _settle(self, max_steps: int, min_steps: int) -> None:
        for step in range(1, max_steps + 1):
            pybullet.stepSimulation(physicsClientId=self.client)
            if step >= min_steps and step % 60 == 0:
                speeds = []
                for body in self.bodies:
                    v, w = pybullet.getBaseVelocity(body, physicsClientId=self.client)
                    speeds.append(np.linalg.norm(v) + 0.1 * np.linalg.norm(w))
                if max(speeds, default=0.0) < 0.005:
                    return


def box_surface_points(half_extents: np.ndarray, spacing: float = 0.004) -> np.ndarray:
    """(N, 3) points on the faces of an axis-aligned box centred at 0, about ``spacing`` apart."""
    faces = []
    for axis in range(3):
        a, b = [i for i in range(3) if i != axis]
        ua = np.linspace(-half_extents[a], half_extents[a], max(2, int(2 * half_extents[a] / spacing) + 1))
        ub = np.linspace(-half_extents[b], half_extents[b], max(2, int(2 * half_extents[b] / spacing) + 1))
        ga, gb = np.meshgrid(ua, ub, indexing="ij")
        for sign in (-1.0, 1.0):
            face = np.empty((ga.size, 3))
            face[:, a], face[:, b], face[:, axis] = ga.ravel(), gb.ravel(), sign * half_extents[axis]
            faces.append(face)
    return np.concatenate(faces)


def _random_rotation(rng: np.random.Generator) -> np.ndarray:
    q = rng.standard_normal(4)
    q /= np.linalg.norm(q)
    x, y, z, w = q
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
            [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
            [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
        ]
    )


def _matrix_to_xyzw(r: np.ndarray) -> list[float]:
    from e3grasp_client.grasps import matrix_to_quaternion

    return matrix_to_quaternion(r[None])[0].tolist()
