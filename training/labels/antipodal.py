"""Per-object antipodal grasp labels, computed once per object in its object frame and cached.

Method (numbers measured in ../shared/research/data-feasibility.md §4): sample surface points p with
outward normals n_p; cast rays from just inside p along −n_p (plus jittered rays in a 15° cone) to the
first exit point q with outward normal n_q. Each pair with contact distance d = |q − p| in
[``MIN_CONTACT_DISTANCE``, ``MAX_CONTACT_DISTANCE``] is a grasp axis u = (q − p)/d with the minimum
friction coefficient for force closure of a two-point frictional contact

    μ_min = tan(max(∠(u, −n_p), ∠(u, n_q)))

(0 for an exactly antipodal pair; pairs above ``MAX_FRICTION`` are dropped). Every pair gets
``APPROACH_COUNT`` approach directions spaced evenly around u and the GraspNet depths
:data:`DEPTHS`, i.e. a (pairs × approaches × depths) grid: GraspNet's (points × views × in-plane
angles × depths) with the views and angles chosen per point so that the closing axis is exactly the
antipodal axis. The grasp point t is the midpoint of the contacts, the jaw width is d + ``WIDTH_MARGIN``
(clipped to ``MAX_WIDTH``), and the gripper frame is GraspNet's (x = approach, y = closing = u, z = x × y).
Collision of each pose with the object itself uses the GraspNet box gripper (``model.gripper``).
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import trimesh
from e3grasp_client.grasps import Grasps

from model.gripper import GRASPNET_EVAL_GRIPPER, GripperGeometry, grasp_collisions

APPROACH_COUNT = 12
DEPTHS = np.array([0.01, 0.02, 0.03, 0.04], dtype=np.float32)  # GraspNet's label depths (m)
MIN_CONTACT_DISTANCE = 0.003
MAX_CONTACT_DISTANCE = 0.09
WIDTH_MARGIN = 0.01  # 5 mm clearance per finger when the jaws open
MAX_WIDTH = 0.10  # the evaluator clips widths to 0.10 m
MAX_FRICTION = 1.2  # largest μ of the GraspNet evaluation grid
CLOUD_SPACING = 0.003  # surface point spacing of the collision cloud (m)
LABEL_FORMAT = "e3grasp-antipodal-v1"


class LabelFileError(RuntimeError):
    """A label file is missing or unreadable; the message names the file."""


@dataclass
class ObjectGrasps:
    """Antipodal grasps of one object, in its object frame.

    Attributes:
        points: (P, 3) float32 grasp points t (midpoints of the two contacts), metres.
        closing_axes: (P, 3) float32 unit closing axes u (gripper y).
        approaches: (P, A, 3) float32 unit approach directions (gripper x), each ⊥ u.
        depths: (D,) float32 fingertip depths past t (m).
        widths: (P,) float32 jaw opening (m).
        friction: (P,) float32 minimum friction coefficient μ for force closure (lower is better).
        self_collision: (P, A, D) bool, the gripper collides with the object itself.
    """

    points: np.ndarray
    closing_axes: np.ndarray
    approaches: np.ndarray
    depths: np.ndarray
    widths: np.ndarray
    friction: np.ndarray
    self_collision: np.ndarray

    def __len__(self) -> int:
        return int(self.points.shape[0])

    @property
    def grid_shape(self) -> tuple[int, int, int]:
        """(P, A, D)."""
        return (len(self), int(self.approaches.shape[1]), int(self.depths.shape[0]))

    def rotations(self) -> np.ndarray:
        """(P, A, 3, 3) float64 gripper rotations; columns approach, closing, approach × closing."""
        a = self.approaches.astype(np.float64)
        u = np.broadcast_to(self.closing_axes.astype(np.float64)[:, None, :], a.shape)
        return np.stack([a, u, np.cross(a, u)], axis=-1)

    def as_grasps(self, mask: np.ndarray | None = None, object_id: int = -1) -> Grasps:
        """All (or the ``mask``-selected, shape (P, A, D)) poses as a :class:`Grasps`, score = 1.1 − μ."""
        p, a, d = self.grid_shape
        if mask is None:
            mask = np.ones((p, a, d), dtype=bool)
        ip, ia, idp = np.nonzero(mask)
        rot = self.rotations()[ip, ia]
        return Grasps(
            scores=1.1 - self.friction[ip].astype(np.float64),
            widths=self.widths[ip],
            translations=self.points[ip],
            rotations=rot,
            heights=0.02,
            depths=self.depths[idp],
            object_ids=object_id,
            frame_id="object",
        )

    def save(self, path: str | Path) -> None:
        """Write an ``.npz`` atomically (workers may race to label the same object)."""
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp = path.with_name(f".{path.name}.tmp{os.getpid()}.npz")
        np.savez_compressed(
            tmp,
            format=np.array(LABEL_FORMAT),
            points=self.points,
            closing_axes=self.closing_axes,
            approaches=self.approaches,
            depths=self.depths,
            widths=self.widths,
            friction=self.friction,
            self_collision=self.self_collision,
        )
        os.replace(tmp, path)

    @classmethod
    def load(cls, path: str | Path) -> ObjectGrasps:
        """Read a file written by :meth:`save`.

        Raises:
            LabelFileError: missing, unreadable, wrong format or inconsistent shapes (names the file).
        """
        path = Path(path)
        if not path.is_file():
            raise LabelFileError(f"grasp label file not found: {path}")
        try:
            with np.load(path, allow_pickle=False) as data:
                if str(data["format"]) != LABEL_FORMAT:
                    raise ValueError(f"format {data['format']!s}, expected {LABEL_FORMAT}")
                out = cls(**{k: data[k] for k in cls.__dataclass_fields__})
        except LabelFileError:
            raise
        except Exception as exc:
            raise LabelFileError(f"unreadable grasp label file {path}: {exc}") from None
        p, a, d = out.grid_shape
        if out.self_collision.shape != (p, a, d) or out.approaches.shape != (p, a, 3) or out.widths.shape != (p,):
            raise LabelFileError(f"inconsistent array shapes in grasp label file {path}")
        return out


def surface_cloud(mesh: trimesh.Trimesh, spacing: float = CLOUD_SPACING, seed: int = 0) -> np.ndarray:
    """(Q, 3) float64 surface samples about ``spacing`` apart (the collision cloud of an object)."""
    count = int(np.clip(mesh.area / spacing**2, 200, 30000))
    points, _ = trimesh.sample.sample_surface(mesh, count, seed=seed)
    return np.asarray(points, dtype=np.float64)


def _ray_intersector(mesh: trimesh.Trimesh):
    try:
        from trimesh.ray.ray_pyembree import RayMeshIntersector

        return RayMeshIntersector(mesh)
    except ImportError:  # exact but slower pure-python fallback (needs rtree)
        return trimesh.ray.ray_triangle.RayMeshIntersector(mesh)


def _perpendicular_basis(u: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    helper = np.where(np.abs(u[:, :1]) < 0.9, np.array([[1.0, 0, 0]]), np.array([[0, 1.0, 0]]))
    e1 = np.cross(u, helper)
    e1 /= np.linalg.norm(e1, axis=1, keepdims=True)
    return e1, np.cross(u, e1)


def collisions_by_depth(
    points: np.ndarray,
    centers: np.ndarray,
    rotations: np.ndarray,
    widths: np.ndarray,
    depths: np.ndarray,
    geometry: GripperGeometry = GRASPNET_EVAL_GRIPPER,
) -> np.ndarray:
    """Collision of N poses at each of D depths against a point cloud: (N, D) bool.

    The box gripper's fingers span (−palm_depth, depth) along the approach, so the occupied volume only
    grows with depth and the colliding depths of a pose are a suffix of ``depths`` (sorted ascending):
    a bisection finds it with about two ``model.gripper.grasp_collisions`` calls per pose instead of D.
    """
    n, d = len(centers), len(depths)
    out = np.zeros((n, d), dtype=bool)
    if n == 0 or len(points) == 0:
        return out

    def colliding(idx: np.ndarray, k: int) -> np.ndarray:
        g = Grasps(np.ones(len(idx)), widths[idx], centers[idx], rotations[idx], depths=float(depths[k]))
        return grasp_collisions(points, g, geometry=geometry).colliding

    # The colliding depths of a pose form a suffix [first, D); find ``first`` by bisection, starting with
    # the deepest (most poses are free there) and the shallowest (palm hits collide at every depth).
    lo = np.zeros(n, dtype=np.int64)  # depths < lo are known free
    hi = np.full(n, d, dtype=np.int64)  # depths >= hi are known colliding
    hit = colliding(np.arange(n), d - 1)
    hi[hit] = d - 1
    lo[~hit] = d
    todo = np.flatnonzero(hit)
    if d > 1 and len(todo):
        hit0 = colliding(todo, 0)
        hi[todo[hit0]] = 0
        lo[todo[~hit0]] = 1
    while True:
        todo = np.flatnonzero(lo < hi)
        if len(todo) == 0:
            break
        mid = (lo[todo] + hi[todo]) // 2
        for k in np.unique(mid):
            sel = todo[mid == k]
            hit = colliding(sel, int(k))
            hi[sel[hit]] = k
            lo[sel[~hit]] = k + 1
    out[:] = np.arange(d)[None, :] >= hi[:, None]
    return out


def antipodal_grasps(
    mesh: trimesh.Trimesh,
    num_points: int = 500,
    rays_per_point: int = 2,
    seed: int = 0,
    geometry: GripperGeometry = GRASPNET_EVAL_GRIPPER,
) -> ObjectGrasps:
    """Label one object (see the module docstring for the method).

    Args:
        mesh: watertight-ish object mesh in its object frame, metres.
        num_points: surface points sampled.
        rays_per_point: rays per point: the inward normal, then jittered ones within a 15° cone.
        seed: random seed (sampling, jitter, approach phase): the result is deterministic.
        geometry: the gripper used for the self-collision labels.

    Returns:
        The object's :class:`ObjectGrasps` (possibly empty, e.g. objects wider than the gripper).
    """
    rng = np.random.default_rng(seed)
    pts, face_idx = trimesh.sample.sample_surface(mesh, num_points, seed=seed)
    normals = mesh.face_normals[face_idx]
    origins = np.repeat(pts, rays_per_point, axis=0)
    n_p = np.repeat(normals, rays_per_point, axis=0)
    dirs = -n_p.copy()
    jitter = np.arange(len(dirs)) % rays_per_point != 0
    if jitter.any():
        e1, e2 = _perpendicular_basis(dirs[jitter])
        tilt = np.tan(np.deg2rad(15.0)) * np.sqrt(rng.random(jitter.sum()))[:, None]
        phi = rng.random(jitter.sum())[:, None] * 2 * np.pi
        dirs[jitter] += tilt * (np.cos(phi) * e1 + np.sin(phi) * e2)
        dirs /= np.linalg.norm(dirs, axis=1, keepdims=True)
    starts = origins + dirs * 1e-5  # start just inside so the ray does not hit its own face
    locations, ray_idx, tri_idx = _ray_intersector(mesh).intersects_location(starts, dirs, multiple_hits=False)
    p, n_p, u_dir = origins[ray_idx], n_p[ray_idx], dirs[ray_idx]
    q, n_q = locations, mesh.face_normals[tri_idx]
    dist = np.linalg.norm(q - p, axis=1)
    keep = (dist >= MIN_CONTACT_DISTANCE) & (dist <= MAX_CONTACT_DISTANCE) & (np.einsum("ij,ij->i", u_dir, n_q) > 0)
    p, q, n_p, n_q, dist = p[keep], q[keep], n_p[keep], n_q[keep], dist[keep]
    u = (q - p) / dist[:, None]
    cos_p = np.clip(np.einsum("ij,ij->i", u, -n_p), -1.0, 1.0)
    cos_q = np.clip(np.einsum("ij,ij->i", u, n_q), -1.0, 1.0)
    angle = np.maximum(np.arccos(cos_p), np.arccos(cos_q))
    friction = np.where(angle < np.pi / 2 - 1e-6, np.tan(np.minimum(angle, np.pi / 2 - 1e-6)), np.inf)
    good = friction <= MAX_FRICTION
    p, q, u, dist, friction = p[good], q[good], u[good], dist[good], friction[good]

    centers = (p + q) / 2
    widths = np.minimum(dist + WIDTH_MARGIN, MAX_WIDTH)
    e1, e2 = _perpendicular_basis(u)
    phase = rng.random(len(u))[:, None] * 2 * np.pi / APPROACH_COUNT
    phi = phase + np.arange(APPROACH_COUNT)[None, :] * 2 * np.pi / APPROACH_COUNT
    approaches = np.cos(phi)[..., None] * e1[:, None, :] + np.sin(phi)[..., None] * e2[:, None, :]

    labels = ObjectGrasps(
        points=centers.astype(np.float32),
        closing_axes=u.astype(np.float32),
        approaches=approaches.astype(np.float32),
        depths=DEPTHS.copy(),
        widths=widths.astype(np.float32),
        friction=friction.astype(np.float32),
        self_collision=np.zeros((len(u), APPROACH_COUNT, len(DEPTHS)), dtype=bool),
    )
    if len(labels):
        rot = labels.rotations().reshape(-1, 3, 3)
        pose_centers = np.repeat(labels.points.astype(np.float64), APPROACH_COUNT, axis=0)
        pose_widths = np.repeat(labels.widths.astype(np.float64), APPROACH_COUNT)
        cloud = surface_cloud(mesh, seed=seed)
        coll = collisions_by_depth(cloud, pose_centers, rot, pose_widths, labels.depths, geometry)
        labels.self_collision = coll.reshape(labels.grid_shape)
    return labels
